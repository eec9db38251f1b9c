"""The verbs over batches of runs: ``ehs reproduce``, ``study``, ``montecarlo``, ``sweep`` and
``tune``.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from ehs_control.core.errors import ConfigError, EhsError
from ehs_control.core.params import LAW_NAMES, Config, load_config
from ehs_sim.cli.args import (
    Progress,
    add_config_args,
    add_max_runs_arg,
    config_from_args,
    fraction,
    jobs,
    num,
    positive,
    positive_or_zero,
    study_seed,
    whole,
)
from ehs_sim.cli.limits import check_plan, check_run_size, plan_limit


def cmd_reproduce(args: argparse.Namespace) -> int:
    """``ehs reproduce``: the paper's tables and figures (exit 4 on a failed check if strict)."""
    from ehs_sim.studies.reproduce import reproduce

    cfg = config_from_args(args)
    check_run_size(cfg)
    modes = ("noise-off", "noise-on") if args.noise == "both" else (f"noise-{args.noise}",)
    with Progress("reproducing", "run", 1.0, not args.quiet) as bar:
        summary = reproduce(
            cfg,
            Path(args.out),
            jobs=args.jobs,
            noise_modes=modes,
            figures=not args.no_plots,
            progress=bar,
        )
    failed = [c for c in summary["checks"] if not c["passed"]]
    if not args.quiet:
        for c in summary["checks"]:
            print(
                f"{'PASS' if c['passed'] else 'FAIL'}  [{c['noise']}] {c['check']}: {c['detail']}"
            )
        print(f"report: {Path(args.out) / 'report.md'} ({summary['elapsed_s']:.1f} s)")
    for run, reasons in summary["invalid_runs"].items():
        print(f"warning: run {run} is INVALID: {'; '.join(reasons)}", file=sys.stderr)
    if summary["did_not_run"]:  # a diverged run is a result; a run that did not run is not
        from ehs_sim.core.verdict import EXIT_INVALID_RUN

        return EXIT_INVALID_RUN
    return 4 if failed and args.strict else 0


def cmd_study(args: argparse.Namespace) -> int:
    """``ehs study``: every law over one grid (noise, mismatch or rate)."""
    from ehs_sim.studies.grids import grid, run_grid

    cfg = _study_config(args)
    laws = args.law or list(LAW_NAMES)
    total = len(grid(args.study, cfg)) * len(laws) * 2
    with Progress(f"study {args.study}", "run", 1.0, not args.quiet) as bar:
        rows = run_grid(
            args.study, cfg, Path(args.out), laws=laws, jobs=args.jobs,
            plots=not args.no_plots, progress=bar,
        )  # fmt: skip
    if not args.quiet:
        for r in rows:
            verdict = "stable" if r["stable"] else "UNSTABLE"
            valid = "valid" if r["valid"] else f"INVALID ({r['verdict_reasons']})"
            print(
                f"{r['cell']:>14} {r['trajectory']:>4} {r['law']:>14}: RMSE "
                f"{num(r['rmse_deg'])} deg, max |u| {num(r['max_abs_u_v'])} V, {verdict}, {valid}"
            )
        print(f"{len(rows)} of {total} runs -> {args.out}/study.json, study.csv, study.png")
    return _study_status(rows)


def _study_status(rows: Sequence[Mapping[str, Any]]) -> int:
    """A study's exit status: a run that diverged is a result (0); a run that did not run
    (invalid for another reason, :func:`ehs_sim.core.verdict.ran`) makes it
    :data:`~ehs_sim.core.verdict.EXIT_INVALID_RUN`, each such run named on stderr."""
    from ehs_sim.core.verdict import EXIT_INVALID_RUN, ran

    bad = [r for r in rows if not ran(r)]
    for r in bad:
        print(
            f"warning: run {r.get('run_id', r.get('cell', '?'))} {r['law']} did not run: "
            f"{r.get('verdict_reasons') or 'no verdict'}",
            file=sys.stderr,
        )
    return EXIT_INVALID_RUN if bad else 0


def _batch_report(kind: str, args: argparse.Namespace, summary: dict) -> None:
    if args.quiet:
        return
    for law, s in summary["laws"].items():
        q = s["rmse_deg"]
        spread = (
            f"RMSE p5/p50/p95 {num(q.get('p5'))} / {num(q.get('p50'))} / {num(q.get('p95'))} deg"
        )
        print(f"{law:>14}: {s['stable']} of {s['runs']} stable, {s['valid']} valid; {spread}")
    order = summary.get("paper_order")
    if order and order["draws"]:
        print(f"C4 < C3 < C2 < C1 held in {order['held']} of {order['draws']} draws")
    print(f"{kind} -> {args.out}/runs.parquet, summary.json, plots")


def _batch_status(summary: Mapping[str, Any]) -> int:
    """A Monte Carlo's or sweep's exit status, as :func:`_study_status`: runs that did not run
    (``did_not_run`` per law in ``summary.json``) make it ``EXIT_INVALID_RUN``."""
    from ehs_sim.core.verdict import EXIT_INVALID_RUN

    bad = {law: s["did_not_run"] for law, s in summary["laws"].items() if s.get("did_not_run")}
    if bad:
        print(f"warning: runs that did not run, per law: {bad}", file=sys.stderr)
    return EXIT_INVALID_RUN if bad else 0


def _study_config(args: argparse.Namespace, base: Config | None = None) -> Config:
    """The parameters of a study (``base``: the study's own defaults, then ``--params``,
    ``--set``, ``--duration`` over run.duration), its size checked."""
    extra = [] if args.duration is None else [f"run.duration={args.duration}"]
    cfg = load_config(args.params, [*args.overrides, *extra], base=base)
    check_run_size(cfg)
    return cfg


def _study_laws(args: argparse.Namespace) -> list[str]:
    return args.law or ["pid", "eso-bsmc", "dual-eso-bsmc", "ofnbsmc"]


def cmd_montecarlo(args: argparse.Namespace) -> int:
    """``ehs montecarlo``: runs on random draws of the plant."""
    from ehs_sim.studies.montecarlo import (
        check_draws,
        default_draws_path,
        load_draws,
        load_settings,
        run_montecarlo,
    )

    only = _run_ids(args.only) if args.only else None
    path = Path(args.draws) if args.draws else default_draws_path()
    cfg = _study_config(args, load_settings(path))
    draws = load_draws(path)
    try:
        check_draws(cfg, draws)
    except ConfigError as err:
        raise ConfigError(f"{path}: {err}") from None
    laws = _study_laws(args)
    n = len(only) if only is not None else args.runs
    check_plan("ehs montecarlo", n, len(laws), cfg, args.max_runs)
    with Progress("montecarlo", "run", 1.0, not args.quiet) as bar:
        _, summary = run_montecarlo(
            cfg, Path(args.out), draws=draws, runs=args.runs, seed=args.seed, laws=laws,
            jobs=args.jobs, scheduler=args.scheduler, only=only, plots=not args.no_plots,
            progress=bar, traces=args.traces,
        )  # fmt: skip
    _batch_report(f"{n} runs x {len(laws)} laws", args, summary)
    return _batch_status(summary)


def cmd_sweep(args: argparse.Namespace) -> int:
    """``ehs sweep``: runs on a grid of one or two parameters."""
    from ehs_sim.studies.montecarlo import default_draws_path, load_settings
    from ehs_sim.studies.sweep import parse_sweep, run_sweep

    laws = _study_laws(args)
    grids = [parse_sweep(p, plan_limit(args.max_runs)[0]) for p in args.param]
    keys = [k for k, _ in grids]
    if not 1 <= len(grids) <= 2 or len(set(keys)) < len(keys):
        raise ConfigError(f"--param: one or two grids of different keys, got {', '.join(keys)}")
    cfg = _study_config(args, load_settings(default_draws_path()))  # the studies' defaults
    check_plan("ehs sweep", math.prod(len(v) for _, v in grids), len(laws), cfg, args.max_runs)
    with Progress("sweep", "cell", 1.0, not args.quiet) as bar:
        _, summary = run_sweep(
            cfg, Path(args.out), grids=grids, laws=laws, jobs=args.jobs,
            scheduler=args.scheduler, plots=not args.no_plots, progress=bar,
            traces=args.traces,
        )  # fmt: skip
    _batch_report(f"sweep of {' x '.join(k for k, _ in grids)}", args, summary)
    return _batch_status(summary)


def cmd_tune(args: argparse.Namespace) -> int:
    """``ehs tune``: the gains of C2-C4 tuned two ways."""
    from ehs_sim.studies.montecarlo import default_draws_path, load_settings
    from ehs_sim.studies.tune import planned_runs, tune

    period = [] if args.period is None else [
        f"plant.period={args.period}", f"controller.period={args.period}"
    ]  # fmt: skip
    cfg = load_config(
        args.params,
        [*args.overrides, *period, f"run.duration={args.duration}"],
        base=load_settings(default_draws_path()),  # its draws' file: the study's defaults
    )
    check_run_size(cfg)
    nyquist = 0.5 / float(cfg["controller"]["period"])
    if args.chatter_hz is not None and not args.chatter_hz < nyquist:
        raise ConfigError(
            f"--chatter-hz {args.chatter_hz:g}: at or above the controller's Nyquist frequency "
            f"{nyquist:g} Hz (controller.period): no power can be found there"
        )
    runs = planned_runs(args.method, args.trials, args.draws, args.held_out)
    check_plan("ehs tune", runs, 1, cfg, args.max_runs)
    note = (lambda _: None) if args.quiet else (lambda text: print(f"  {text}", flush=True))
    report = tune(
        cfg, Path(args.out), law=args.law, methods=args.method, trials=args.trials,
        draws=args.draws, held_out=args.held_out, seed=args.seed, quantile=args.quantile,
        chatter_hz=args.chatter_hz, jobs=args.jobs, note=note,
    )  # fmt: skip
    if not args.quiet:
        held = report["held_out"]
        for name in ("paper", *args.method):
            r = held[name]
            gains = report["paper_gains"] if name == "paper" else report[name]["gains"]
            text = ", ".join(f"{k} {v:.4g}" for k, v in gains.items())
            print(f"{name:>8}: held-out RMSE q{args.quantile:g} {num(r.get('rmse'))} deg, chatter "
                  f"{num(r.get('chatter'))}, stable {r.get('stable')} ({text})")  # fmt: skip
        print(f"{report['runs']} runs, {report['pruned']} candidates pruned -> {args.out}/")
    return 0


def _run_ids(text: str) -> list[int]:
    """``--only``: run ids, comma-separated, each 0 ... 2**32 - 1; duplicates dropped."""
    from ehs_sim.studies.montecarlo import SEED_LIMIT

    try:
        ids = [int(x) for x in text.split(",")]
    except ValueError:
        ids = [-1]
    if not all(0 <= i < SEED_LIMIT for i in ids):
        raise EhsError(f"--only {text!r}: run ids, comma-separated, each 0 ... 2**32 - 1")
    return list(dict.fromkeys(ids))


def add_reproduce(sub: Any) -> None:
    """The subparser of ``ehs reproduce``."""
    p = sub.add_parser(
        "reproduce",
        help="the paper's Tables 4-5 and Figures 3-10",
        description="Run C0-C4 on both trajectories with noise off and on; write "
        "report.md, tables.json, per-run metrics and figures.",
    )
    p.add_argument("--out", required=True, metavar="DIR", help="output directory")
    p.add_argument(
        "--noise",
        choices=("both", "off", "on"),
        default="both",
        help="which noise settings to run (default both)",
    )
    p.add_argument("--jobs", type=jobs, default=None, help="worker processes (default: cores)")
    p.add_argument("--no-plots", action="store_true", help="skip the figures")
    p.add_argument("--strict", action="store_true", help="exit 4 if an expected outcome fails")
    p.add_argument("--quiet", action="store_true", help="no progress bar or summary")
    add_config_args(p)
    p.set_defaults(func=cmd_reproduce)


def add_study(sub: Any) -> None:
    """The subparser of ``ehs study``."""
    p = sub.add_parser(
        "study",
        help="every law over measurement noise, plant mismatch or control rate, both trajectories",
        description="noise: noise power 1e-16 ... 1e-11 rad^2 s, noise off, and an absolute "
        "encoder's quantisation alone (12, 14, 16, 18, 20 bits, noise off); mismatch: the "
        "plant's beta -30 %%, J +50 %%, leakage x2, friction x2, each alone and all together "
        "(the controller keeps its nominal model); rate: the control period at 10, 5, 2, 1 "
        "and 0.5 kHz, noise on and off (combine with --set for a mismatched plant at a rate). "
        "One 20 s run per cell, law and trajectory, in parallel; writes study.json, study.csv "
        "and study.png into --out.",
    )
    p.add_argument("study", choices=("noise", "mismatch", "rate"))
    p.add_argument("--out", required=True, metavar="DIR", help="output directory")
    p.add_argument("--law", nargs="+", choices=LAW_NAMES, help="laws (default: all five)")
    p.add_argument("--duration", type=float, help="simulated seconds per run (default 20)")
    p.add_argument("--jobs", type=jobs, default=None, help="worker processes (default: cores)")
    p.add_argument("--no-plots", action="store_true", help="skip study.png")
    p.add_argument("--quiet", action="store_true", help="no progress bar or table")
    add_config_args(p)
    p.set_defaults(func=cmd_study)


def add_montecarlo_and_sweep(sub: Any) -> None:
    """The subparsers of ``montecarlo`` and ``sweep``: batches of runs with the same options."""
    for name in ("montecarlo", "sweep"):
        if name == "montecarlo":
            p = sub.add_parser(
                name,
                help="N runs with plant parameters drawn at random (robustness)",
                description="Run each law on --runs draws of the plant (config/montecarlo.yaml, "
                "or --draws FILE: uniform / normal / log_uniform per key, absolute or relative), "
                "seeded per run: run ID of seed S is the same run whatever --runs says. Writes "
                "runs.parquet, summary.json (stability rate, RMSE quantiles, worst ids, the "
                "paper's ordering C4 < C3 < C2 < C1 per draw), rmse_hist.png, "
                "rmse_vs_params.png and params.yaml (the settings every run starts from: the "
                "draws file's settings: block, e.g. the integrator tolerance of studies, under "
                "--params and --set). Killed, it resumes: the same command skips finished runs.",
            )
            p.add_argument("--runs", type=whole(1), default=100,
                           help="number of draws (default 100)")  # fmt: skip
            p.add_argument("--seed", type=study_seed, default=0,
                           help="the study's seed, 0 ... 2**32 - 1 (default 0)")  # fmt: skip
            p.add_argument("--draws", metavar="FILE", help="the distributions (YAML)")
            p.add_argument("--only", metavar="IDS", help="just these run ids (comma-separated)")
        else:
            p = sub.add_parser(
                name,
                help="a grid over one or two parameters (gains or plant), with a heat map",
                description="Run each law on the grid of one or two --param KEY=LO:HI:N[:log] "
                "(or KEY=v1,v2,...). Writes runs.parquet, summary.json, sweep.png (lines for "
                "one parameter, heat maps for two) and params.yaml; resumes like montecarlo. "
                "Starts from the studies' settings in config/montecarlo.yaml (integrator "
                "tolerance 1e-7), under --params and --set.",
            )
            p.add_argument("--param", action="append", required=True, metavar="KEY=GRID",
                           help="a grid: controller.bsmc.k=100:500:5, plant.noise.power="
                           "1e-15:1e-11:5:log, controller.law values are --law")  # fmt: skip
        p.add_argument("--out", required=True, metavar="DIR", help="output directory")
        p.add_argument(
            "--law", nargs="+", choices=LAW_NAMES,
            help="laws (default: the paper's four, pid eso-bsmc dual-eso-bsmc ofnbsmc)",
        )  # fmt: skip
        p.add_argument("--duration", type=float, help="simulated seconds per run (default 20)")
        p.add_argument("--jobs", type=jobs, help="worker processes here (default: cores)")
        add_max_runs_arg(p)
        p.add_argument(
            "--scheduler", metavar="tcp://HOST:8786",
            help="run on this Dask distributed cluster instead (ehs_stack installed on its "
            "workers); results stream back as runs finish",
        )  # fmt: skip
        p.add_argument(
            "--traces", type=positive_or_zero, default=0, metavar="EVERY",
            help="also keep every EVERY-th tick of each run (timeseries.csv's columns) in "
            "traces/run-ID.parquet; 0 = metrics only (default)",
        )  # fmt: skip
        p.add_argument("--no-plots", action="store_true", help="skip the PNGs")
        p.add_argument("--quiet", action="store_true", help="no progress bar or summary")
        add_config_args(p)
        p.set_defaults(func=cmd_montecarlo if name == "montecarlo" else cmd_sweep)


def add_tune(sub: Any) -> None:
    """The subparser of ``ehs tune``."""
    p = sub.add_parser(
        "tune",
        help="tune the gains of C2-C4: Remark 2's procedure and Optuna, side by side",
        description="Judge candidates on the nominal plant plus --draws Monte Carlo draws "
        "(robust RMSE = the --quantile over them; chatter = the command's power share above "
        "--chatter-hz), prune those that break Remark 2's checkable conditions, run the "
        "paper's staged procedure (K and eta, alpha, omega/zeta/gamma, back off) and a "
        "multi-objective Optuna TPE search; compare tuned and paper gains on --held-out draws. "
        "Writes tune.json, pareto.png and tuned_<method>.yaml (ehs simulate --params).",
    )
    p.add_argument("--law", required=True, choices=("eso-bsmc", "dual-eso-bsmc", "ofnbsmc"))
    p.add_argument("--out", required=True, metavar="DIR", help="output directory")
    p.add_argument("--method", nargs="+", choices=("remark2", "optuna"),
                   default=["remark2", "optuna"], help="which (default both)")  # fmt: skip
    p.add_argument("--trials", type=whole(1), default=40, help="Optuna trials (default 40)")
    p.add_argument("--draws", type=whole(0), default=3,
                   help="evaluation draws, besides the nominal plant (default 3)")  # fmt: skip
    p.add_argument("--held-out", type=whole(0), default=10, help="held-out draws (default 10)")
    p.add_argument("--duration", type=float, default=14.0,
                   help="seconds per run (default 14: leakage and load on)")  # fmt: skip
    p.add_argument("--seed", type=study_seed, default=0,
                   help="seed of draws and sampler, 0 ... 2**32 - 1 (default 0)")  # fmt: skip
    p.add_argument("--quantile", type=fraction, default=0.75,
                   help="robust RMSE quantile, 0 ... 1 (0.75)")  # fmt: skip
    p.add_argument("--chatter-hz", type=positive, default=None,
                   help="chatter cut-off, below the Nyquist frequency (default 500 Hz or a "
                   "quarter of the control rate, whichever is lower)")  # fmt: skip
    p.add_argument("--period", type=float, default=None, metavar="S",
                   help="control period = plant step to tune at [s] (default: controller.period;"
                   " 0.001 for a 1 kHz bus)")  # fmt: skip
    p.add_argument("--jobs", type=jobs, help="worker processes (default: cores)")
    add_max_runs_arg(p)
    p.add_argument("--quiet", action="store_true", help="no progress lines or summary")
    add_config_args(p)
    p.set_defaults(func=cmd_tune)
