"""The ``ehs`` parser for sphinx-argparse, found through the ``ehs`` console-script entry point.

The entry point names the module whose ``main`` runs the CLI; that module's ``build_parser``
builds the parser. Following the entry point keeps the CLI reference right when the module
moves (setup.py's entry point moves with it).
"""

from __future__ import annotations

import argparse
import importlib
from importlib.metadata import entry_points


def parser() -> argparse.ArgumentParser:
    """``build_parser()`` of the module behind the installed ``ehs`` command."""
    (ep,) = entry_points(group="console_scripts", name="ehs")
    return importlib.import_module(ep.module).build_parser()
