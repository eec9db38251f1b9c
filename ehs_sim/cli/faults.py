"""``ehs faults``: the fault-injection suite on the real node stack."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from ehs_sim.cli.args import Progress


def cmd_faults(args: argparse.Namespace) -> int:
    """``ehs faults``: run the suite, write ``faults.md``; exit 1 unless it passed."""
    from ehs_sim.faults.cases import CASES
    from ehs_sim.faults.runner import RETRIES, run_suite, suite_verdict, table

    cases = [c for c in CASES if args.mode == "all" or c.mode in (args.mode, "-")]
    if args.only:
        cases = [c for c in cases if any(word in c.name for word in args.only)]
    if not cases:
        print("ehs: error: no fault case matches", file=sys.stderr)
        return 2
    retries = RETRIES if args.retries is None else args.retries
    with Progress("fault cases", "case", 1.0, not args.quiet) as bar:
        rows = run_suite(Path(args.out), cases, progress=bar, retries=retries)
    text = table(rows)
    (Path(args.out) / "faults.md").write_text(text + "\n")
    print(text)
    return 0 if suite_verdict(rows)[0] else 1


def add_faults(sub: Any) -> None:
    """The subparser of ``ehs faults``."""
    p = sub.add_parser(
        "faults",
        help="inject every fault into the real node stack; table of reactions",
        description="Run trajectory, controller and plant as processes (lockstep and wall "
        "clock), inject each fault (bad angles, killed/frozen/restarted nodes, e-stop, a second "
        "command publisher, limits, bad parameters) and check the reaction time and that no "
        "unsafe command reached the plant. Writes faults.json and faults.md; exit 1 if a case "
        "fails.",
    )
    p.add_argument("--out", required=True, metavar="DIR", help="output directory")
    p.add_argument("--mode", choices=("all", "sim", "wall"), default="all")
    p.add_argument("--only", nargs="+", metavar="WORD", help="cases whose name contains a WORD")
    p.add_argument(
        "--retries",
        type=int,
        metavar="N",
        help="run a case judged inconclusive (a wall-clock case the machine was too loaded to "
        "judge) again, up to N times (default: ehs_sim.faults.runner.RETRIES = 1); every "
        "attempt is reported",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_faults)
