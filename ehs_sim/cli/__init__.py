"""The `ehs` command line: a parser registry and one module per verb group."""
