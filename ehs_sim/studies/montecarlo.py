"""``ehs montecarlo``: many runs of one or several laws, with plant parameters drawn at random
(the sweep over a grid, which shares the outputs: :mod:`ehs_sim.studies.sweep`).

**Draws** come from a YAML file (``config/montecarlo.yaml`` by default)::

    draws:
      plant.beta:         {uniform: [0.7, 1.3], relative: true}   # x the default
      plant.noise.power:  {log_uniform: [1.0e-15, 1.0e-12]}
      plant.load_torque:  {normal: [20.0, 3.0]}                    # mean, standard deviation

``uniform: [low, high]``, ``normal: [mean, std]``, ``log_uniform: [low, high]``; with
``relative: true`` the draw multiplies the parameter's value in the base configuration. Every
key is a schema key, and a distribution must stay inside the key's schema range before anything
runs (:meth:`Draw.check`): a uniform or log-uniform draw's whole interval (after ``relative``),
a normal draw's mean +- :data:`NORMAL_SIGMAS` standard deviations (a draw beyond the range, at
most 5.7e-7 of them, is drawn again: a normal truncated to the range). A distribution that
would leave the range is refused, naming the key, never clipped. An integer key's uniform draw
is an exact integer of [low, high]. Run ``i`` of a study with seed ``s`` draws from
``numpy.random.default_rng([s, i])``, its noise seed included: the same (seed, id) is the same
run whatever ``--runs`` says, so ``--only ID`` runs it again alone, and a larger ``--runs``
extends a study. Seeds and ids are below 2**32 (:data:`SEED_LIMIT`): each is one 32-bit word of
the seed sequence, so no two (seed, id) pairs share a generator.

**Settings**: the file's optional ``settings:`` block (``section.key: value``) is the study's
own defaults, applied before ``--params`` files and ``--set`` (which win). The default file
sets ``plant.integrator.error_tol: 1.0e-7`` (the method stays the default, rodas3): the plant
stays within 1e-8 rad of scipy Radau on ``bench/plant_accuracy.py``'s profiles, and over 40
default draws of C4 the metrics move from the single run's 3e-9 by 2.6e-6 relative (median;
docs/benchmarks.md).

Outputs in ``--out``: ``runs.parquet`` (one row per run and law: ``param:<key>`` columns, the
seeds, every metric, ``stable``, ``t_end_s`` = where an unstable run stopped), ``summary.json``
(per law: stability rate, RMSE quantiles, the worst runs by id; Monte Carlo with C1-C4: how
often C4 < C3 < C2 < C1 held per draw, the paper's ordering), and plots.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from ehs_control.core.errors import ConfigError
from ehs_control.core.params import SCHEMA, Config, defaults, validate_value, yaml_load
from ehs_sim.core.verdict import ran
from ehs_sim.output.writers import write_json
from ehs_sim.studies.runner import Task, run_batch, trace_path, write_parquet

__all__ = [
    "DEFAULT_DRAWS",
    "Draw",
    "SEED_LIMIT",
    "check_draws",
    "check_seed",
    "load_draws",
    "load_settings",
    "montecarlo_tasks",
    "run_montecarlo",
    "summarize",
]

DEFAULT_DRAWS = Path(__file__).resolve().parents[2] / "config" / "montecarlo.yaml"

#: The paper's ordering of its laws, best first (C4 < C3 < C2 < C1 in RMSE).
PAPER_ORDER = ("ofnbsmc", "dual-eso-bsmc", "eso-bsmc", "pid")

KINDS = ("uniform", "normal", "log_uniform")

#: A normal draw's mean +- this many standard deviations must lie inside the key's range.
NORMAL_SIGMAS = 5.0

#: Study seeds and run ids are below this: one 32-bit word each of ``default_rng([seed, id])``
#: (numpy reads a longer int as several words, and [a, b, 0] as [a, b]: two pairs would collide).
SEED_LIMIT = 2**32


def default_draws_path() -> Path:
    """``config/montecarlo.yaml``, as installed or in a checkout."""
    import sys

    installed = Path(sys.prefix) / "share" / "ehs_stack" / "config" / "montecarlo.yaml"
    return installed if installed.is_file() else DEFAULT_DRAWS


class Draw:
    """One parameter's distribution."""

    def __init__(self, key: str, spec: Mapping[str, Any]) -> None:
        section, _, name = key.partition(".")
        if section not in SCHEMA or name not in SCHEMA[section]:
            raise ConfigError(f"draws: unknown parameter {key!r}")
        if SCHEMA[section][name].kind not in ("float", "int"):
            raise ConfigError(f"draws: {key} is not a number")
        kinds = [k for k in KINDS if k in spec]
        unknown = set(spec) - {*KINDS, "relative"}
        if len(kinds) != 1 or unknown:
            raise ConfigError(
                f"draws: {key} needs exactly one of {', '.join(KINDS)} (and relative)"
            )
        self.key, self.kind = key, kinds[0]
        args = spec[self.kind]
        if not (isinstance(args, list) and len(args) == 2 and all(_is_num(a) for a in args)):
            raise ConfigError(f"draws: {key}.{self.kind} must be a list of two numbers")
        self.spec = SCHEMA[section][name]
        self.integer = self.spec.kind == "int"
        exact = self.integer and all(isinstance(v, int) for v in args)  # (2**63 - 1 stays exact)
        self.a, self.b = (args[0], args[1]) if exact else (float(args[0]), float(args[1]))
        if self.kind != "normal" and not self.a <= self.b:
            raise ConfigError(f"draws: {key}.{self.kind}: low > high")
        if self.kind == "log_uniform" and self.a <= 0:
            raise ConfigError(f"draws: {key}.log_uniform needs positive bounds")
        if self.kind == "normal" and self.b < 0:
            raise ConfigError(f"draws: {key}.normal: negative standard deviation")
        self.relative = bool(spec.get("relative", False))

    def support(self, base: float) -> tuple[float, float]:
        """The interval the draws fall in (a normal's mean +- :data:`NORMAL_SIGMAS` std),
        ``base`` the key's value in force (``relative``: the draw multiplies it)."""
        a, b = self.a, self.b
        if self.kind == "normal":
            a, b = a - NORMAL_SIGMAS * b, a + NORMAL_SIGMAS * b
        if self.relative:
            a, b = sorted((a * base, b * base))
        if self.integer:
            a, b = (math.ceil(a), math.floor(b)) if self._exact_int else (round(a), round(b))
        return a, b

    def check(self, base: float) -> None:
        """ConfigError, naming the key, unless every draw stays inside the schema range."""
        lo, hi = self.support(base)
        if lo <= hi and self._allowed(lo) and self._allowed(hi):
            return
        what = f"{self.kind} {[self.a, self.b]}" + (f" x {base:g}" if self.relative else "")
        within = f" within {NORMAL_SIGMAS:g} standard deviations" if self.kind == "normal" else ""
        raise ConfigError(
            f"draws: {self.key}: {what} gives values in [{lo:g}, {hi:g}]{within}, outside its "
            f"range {self.spec.range_text()}: narrow the distribution (draws are not clipped)"
        )

    def _allowed(self, x: float) -> bool:
        try:
            validate_value(*self.key.split(".", 1), x)
        except ConfigError:
            return False
        return True

    @property
    def _exact_int(self) -> bool:
        return self.integer and self.kind == "uniform" and not self.relative

    def sample(self, rng: np.random.Generator, base: float) -> float:
        """One draw (call :meth:`check` first); a normal beyond the range is drawn again."""
        if self._exact_int:
            return int(rng.integers(math.ceil(self.a), math.floor(self.b), endpoint=True))
        for _ in range(1000):  # a normal checked by ``check``: outside with p < 5.7e-7
            if self.kind == "uniform":
                x = rng.uniform(self.a, self.b)
            elif self.kind == "normal":
                x = rng.normal(self.a, self.b)
            else:
                x = math.exp(rng.uniform(math.log(self.a), math.log(self.b)))
            x = x * base if self.relative else x
            x = int(round(x)) if self.integer else float(x)
            if self._allowed(x):
                return x
        raise ConfigError(f"draws: {self.key}: no draw inside its range in 1000 tries")


def _is_num(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _read_yaml(path: Path) -> Any:
    """A draws file's YAML document; ConfigError naming the file if it cannot be read as text
    YAML (missing, binary, malformed)."""
    try:
        raw = Path(path).read_bytes()
        if b"\0" in raw:
            raise UnicodeDecodeError("utf-8", raw[:1], 0, 1, "NUL byte")
        return yaml_load(raw.decode("utf-8"))
    except OSError as err:
        raise ConfigError(f"--draws {path}: {err.strerror or err}") from err
    except UnicodeDecodeError:
        raise ConfigError(f"--draws {path}: not a text YAML file (binary content)") from None
    except yaml.YAMLError as err:
        raise ConfigError(f"--draws {path}: {' '.join(str(err).split())}") from err


def load_settings(path: Path) -> Config:
    """The schema's defaults with the ``settings:`` of a draws file (``section.key: value``)
    applied: the study's own defaults, which ``--params`` files and ``--set`` then override.
    A bad key or value is named with the file."""
    doc = _read_yaml(path)
    settings = doc.get("settings") if isinstance(doc, Mapping) else None
    if settings is None:
        return defaults()
    if not isinstance(settings, Mapping):
        raise ConfigError(f"{path}: 'settings:' must map section.key to a value")
    try:
        return defaults().replace({str(k): v for k, v in settings.items()})
    except ConfigError as err:
        raise ConfigError(f"{path}: settings: {err}") from None


def load_draws(path: Path) -> list[Draw]:
    """The ``draws:`` of a YAML file; the first bad entry is named."""
    doc = _read_yaml(path)
    if not isinstance(doc, Mapping) or not isinstance(doc.get("draws"), Mapping):
        raise ConfigError(f"{path}: needs a 'draws:' mapping of parameter -> distribution")
    return [Draw(str(k), v if isinstance(v, Mapping) else {}) for k, v in doc["draws"].items()]


def montecarlo_tasks(
    base: Config, draws: Sequence[Draw], runs: int, seed: int, laws: Sequence[str],
    only: Sequence[int] | None = None,
) -> list[Task]:  # fmt: skip
    """Runs ``0 .. runs-1`` (or just ``only``): each draw from ``default_rng([seed, id])``
    (:func:`check_draws` first: ConfigError before any draw)."""
    check_draws(base, draws)
    check_seed("seed", seed)
    tasks = []
    for run_id in only if only is not None else range(runs):
        check_seed("run id", run_id)
        rng = np.random.default_rng([seed, run_id])
        values: dict[str, Any] = {}
        for d in draws:
            x = d.sample(rng, float(base.get(d.key)))
            values[d.key] = validate_value(*d.key.split(".", 1), x)
        noise_seed = int(rng.integers(0, 2**62))
        values.setdefault("plant.noise.seed", noise_seed)
        extra = {"seed": seed, "noise_seed": values["plant.noise.seed"]}
        tasks.append(Task(run_id, values, tuple(laws), extra))
    return tasks


def check_draws(base: Config, draws: Sequence[Draw]) -> None:
    """ConfigError, naming the key, unless each draw stays inside its schema range on ``base``."""
    for d in draws:
        d.check(float(base.get(d.key)))


def check_seed(what: str, value: int) -> None:
    """ConfigError unless ``value`` is an integer in [0, :data:`SEED_LIMIT`)."""
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value < SEED_LIMIT:
        raise ConfigError(f"{what} {value!r}: a whole number in [0, 2**32 - 1]")


def summarize(rows: Sequence[dict[str, Any]], laws: Sequence[str], worst: int = 5) -> dict:
    """Per law: runs, stability rate, RMSE quantiles over the stable runs, the worst ids; with
    the paper's four laws, the share of draws where C4 < C3 < C2 < C1 held."""
    out: dict[str, Any] = {"laws": {}}
    for law in laws:
        mine = [r for r in rows if r["law"] == law]
        stable = [r for r in mine if r["stable"] and math.isfinite(r["rmse_deg"])]
        rmse = np.array([r["rmse_deg"] for r in stable])
        q = (
            {f"p{p}": float(np.percentile(rmse, p)) for p in (5, 25, 50, 75, 95)}
            if rmse.size
            else {}
        )
        ranked = _worst_first(mine)
        out["laws"][law] = {
            "runs": len(mine),
            "stable": len(stable),
            "valid": sum(1 for r in mine if r.get("valid", r["stable"])),
            "did_not_run": sum(1 for r in mine if not ran(r)),
            "stability_rate": len(stable) / len(mine) if mine else None,
            "rmse_deg": q | ({"max": float(rmse.max())} if rmse.size else {}),
            "worst": [
                {
                    "run_id": r["run_id"],
                    "stable": r["stable"],
                    "rmse_deg": r["rmse_deg"],
                    "t_end_s": r["t_end_s"],
                }
                for r in ranked[:worst]
            ],  # fmt: skip
        }
    if set(PAPER_ORDER) <= set(laws):
        by_run: dict[int, dict[str, float]] = {}
        for r in rows:
            rmse = r["rmse_deg"] if r["stable"] else math.inf
            by_run.setdefault(r["run_id"], {})[r["law"]] = rmse
        held = [
            all(v[a] < v[b] for a, b in itertools.pairwise(PAPER_ORDER))
            for v in by_run.values()
            if set(PAPER_ORDER) <= set(v)
        ]
        out["paper_order"] = {
            "claim": "RMSE C4 < C3 < C2 < C1 (ofnbsmc < dual-eso-bsmc < eso-bsmc < pid)",
            "draws": len(held),
            "held": int(sum(held)),
            "share": sum(held) / len(held) if held else None,
        }
    return out


def _worst_first(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """``rows`` from the worst: unstable ones first, then by falling RMSE."""
    return sorted(rows, key=lambda r: (r["stable"], -_finite(r["rmse_deg"])))


def _finite(x: float) -> float:
    return x if math.isfinite(x) else math.inf


def run_montecarlo(
    base: Config, out_dir: Path, *, draws: Sequence[Draw], runs: int, seed: int,
    laws: Sequence[str], jobs: int | None = None, scheduler: str | None = None,
    only: Sequence[int] | None = None, plots: bool = True,
    progress: Callable[[int, int], None] | None = None, traces: int = 0,
) -> tuple[list[dict[str, Any]], dict[str, Any]]:  # fmt: skip
    """The Monte Carlo study; writes runs.parquet, summary.json and plots into ``out_dir``
    (``traces``: see :func:`~ehs_sim.studies.runner.run_batch`)."""
    tasks = montecarlo_tasks(base, draws, runs, seed, laws, only)
    rows = run_batch(
        base, tasks, out_dir, jobs=jobs, scheduler=scheduler, progress=progress, traces=traces
    )
    summary = summarize(rows, laws)
    summary |= {"study": "montecarlo", "runs": len(tasks), "seed": seed, "traces_every": traces,
                "draws": {d.key: {d.kind: [d.a, d.b], "relative": d.relative} for d in draws},
                "duration_s": float(base["run"]["duration"])}  # fmt: skip
    write_parquet(rows, out_dir / "runs.parquet")
    write_json(out_dir / "summary.json", summary)
    if plots:
        _plot_montecarlo(rows, laws, [d.key for d in draws], out_dir)
        if traces > 0:
            _plot_worst(rows, laws, out_dir)
    return rows, summary


def pyplot() -> Any:
    """``matplotlib.pyplot`` on the Agg backend, imported when a study plots."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _plot_montecarlo(rows: list[dict], laws: Sequence[str], keys: list[str], out: Path) -> None:
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(8, 4.5))
    finite = [r["rmse_deg"] for r in rows if r["stable"] and r["rmse_deg"] > 0]
    bins = np.geomspace(min(finite), max(finite), 40) if finite else 10
    for law in laws:
        x = [r["rmse_deg"] for r in rows if r["law"] == law and r["stable"] and r["rmse_deg"] > 0]
        n_bad = sum(1 for r in rows if r["law"] == law and not r["stable"])
        ax.hist(x, bins=bins, histtype="step", lw=1.5, label=f"{law} ({n_bad} unstable)")
    ax.set_xscale("log")
    ax.set_xlabel("RMSE of e1 [deg]")
    ax.set_ylabel("runs")
    ax.legend(fontsize=8)
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / "rmse_hist.png", dpi=110)
    plt.close(fig)
    if not keys:
        return
    cols = min(3, len(keys))
    nrows = math.ceil(len(keys) / cols)
    fig, axes = plt.subplots(nrows, cols, figsize=(4.2 * cols, 3.4 * nrows), squeeze=False)
    for ax, key in zip(axes.flat, keys, strict=False):
        for law in laws:
            pts = [r for r in rows if r["law"] == law]
            ok = [(r[f"param:{key}"], r["rmse_deg"]) for r in pts if r["stable"]]
            bad = [r[f"param:{key}"] for r in pts if not r["stable"]]
            (h,) = ax.plot(*zip(*ok, strict=True), ".", ms=3, label=law) if ok else ax.plot([], [])
            if bad:
                top = max((v for _, v in ok), default=1.0)
                ax.plot(bad, [top * 2] * len(bad), "x", color=h.get_color())
        ax.set_yscale("log")
        ax.set_xlabel(key, fontsize=8)
        ax.grid(True, alpha=0.3)
    for ax in list(axes.flat)[len(keys) :]:
        ax.axis("off")
    axes[0][0].set_ylabel("RMSE [deg] (x = unstable)")
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "rmse_vs_params.png", dpi=110)
    plt.close(fig)


def _plot_worst(rows: list[dict], laws: Sequence[str], out: Path) -> None:
    """``worst.png``: per law, e1 over time of its worst run (an unstable one first) and of
    its median stable run, from the study's traces."""
    import pandas as pd

    plt = pyplot()
    fig, axes = plt.subplots(len(laws), 1, figsize=(10, 2.4 * len(laws) + 0.6), sharex=True,
                             squeeze=False)  # fmt: skip
    for ax, law in zip(axes[:, 0], laws, strict=True):
        mine = [r for r in rows if r["law"] == law]
        ranked = _worst_first(mine)
        stable = sorted((r for r in mine if r["stable"]), key=lambda r: r["rmse_deg"])
        picks = [("worst", ranked[0])] if ranked else []
        if stable and stable[len(stable) // 2] is not ranked[0]:
            picks.append(("median", stable[len(stable) // 2]))
        for label, r in picks:
            path = trace_path(out, r["run_id"])
            if not path.exists():
                continue
            trace = pd.read_parquet(path)
            trace = trace[trace["law"] == law]
            how = f"RMSE {r['rmse_deg']:.3g} deg"
            if not r["stable"]:
                how = f"unstable at {r['t_end_s']:g} s"
            ax.plot(trace["t"], np.degrees(trace["phi"] - trace["yd"]), lw=0.8,
                    label=f"{label}: run {r['run_id']}, {how}")  # fmt: skip
        ax.set_ylabel(f"{law}\ne1 [deg]", fontsize=8)
        ax.legend(fontsize=7, loc="upper right")
        ax.grid(True, alpha=0.3)
    axes[-1, 0].set_xlabel("time [s]")
    fig.tight_layout()
    fig.savefig(out / "worst.png", dpi=110)
    plt.close(fig)
