"""The ``ehs`` parser for sphinx-argparse, found through the ``ehs`` console-script entry point.

The entry point names the module whose ``main`` runs the CLI; the parser comes from the
``build_parser`` of that module, or of its package's ``parser`` module. Following the entry
point keeps the CLI reference right when the module moves (setup.py's entry point moves with
it).
"""

from __future__ import annotations

import argparse
import importlib
from importlib.metadata import entry_points


def parser() -> argparse.ArgumentParser:
    """``build_parser()`` next to the installed ``ehs`` command's ``main``."""
    (ep,) = entry_points(group="console_scripts", name="ehs")
    package = ep.module.rpartition(".")[0]
    for name in (ep.module, f"{ep.module}.parser", f"{package}.parser"):
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError:
            continue
        if hasattr(module, "build_parser"):
            return module.build_parser()
    raise RuntimeError(f"no build_parser() beside {ep.value}: see docs/_ext/ehs_cli_parser.py")
