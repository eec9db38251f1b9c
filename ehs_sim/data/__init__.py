"""Data shipped with the package: the paper's Tables 4-5 (paper_tables.json)."""
