"""``ehs tune``: gains of C2-C4 tuned two ways, side by side.

Both judge a candidate on the same **evaluation set**: the nominal plant plus ``draws`` plant
draws of ``config/montecarlo.yaml`` (seeded), each a ``duration`` run of the low trajectory. The
figures of a candidate (:class:`Evaluator`):

- ``rmse``: the robust tracking error, the ``quantile`` of the set's RMSE [deg] (an unstable run
  counts as :data:`UNSTABLE_RMSE`);
- ``chatter``: the share of the command's power above ``chatter_hz`` (after the 1 s transient,
  nominal plant): 0 = smooth, 1 = all chatter;
- ``fluctuation``: the same share for the observers' estimates (x3h; xe1h and f2h for C4),
  Remark 2's "a small fluctuation appears".

Candidates must first meet Remark 2's conditions as far as they can be checked here
(:func:`remark2_violations`): every gain positive (with the free weights theta_i the paper's
inequalities reduce to that), and, where the law's ``controller.discretisation`` resolves to
``euler`` at the period (pinned for every candidate), each observer's forward-Euler step
stable at the control period (pole 1 - g h inside the unit circle: alpha h, omega h < 2; the
exact form is stable at any gain).
Violators are pruned, never run. The period is the base configuration's (``ehs tune --period``
tunes for a bus rate); the chatter cut-off defaults to 500 Hz or a quarter of the control rate,
whichever is lower.

(a) **Remark 2's procedure, automated** (:func:`tune_remark2`): stage 1 raises K and eta
together (x ``step``) while the RMSE improves by more than ``min_gain`` and the command does not
chatter (``chatter`` under ``chatter_max``); stage 2 raises alpha until the estimates fluctuate
(``fluctuation`` over ``fluct_max``) and takes one step back; stage 3 (C4) raises omega, then
zeta and gamma, while the RMSE does not get worse and f2h, xe1h do not fluctuate; stage 4 lowers
every gain by ``backoff``. (b) **Optuna** (:func:`tune_optuna`): multi-objective TPE over the
same gains (log-uniform, 1/4 to 4 times the paper's), objectives (rmse, chatter), pruned
candidates counted. Outputs: ``tune.json`` (each method's path or trials, the Pareto front,
the chosen gains, tuned against the paper's gains on held-out draws), ``pareto.png``, and
``tuned_<method>.yaml``: a ROS 2 parameter file of the controller's gains that ``ehs simulate
--params`` and the nodes accept.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from concurrent.futures import Executor
from pathlib import Path
from typing import Any

import numpy as np

from ehs_control.core.errors import ConfigError
from ehs_control.core.laws import ESTIMATE_NAMES, resolve_discretisation
from ehs_control.core.params import Config
from ehs_sim.core.engine import simulate
from ehs_sim.output.writers import write_json
from ehs_sim.studies.montecarlo import default_draws_path, load_draws, montecarlo_tasks
from ehs_sim.studies.runner import executor

__all__ = [
    "GAINS",
    "UNSTABLE_RMSE",
    "Evaluator",
    "planned_runs",
    "remark2_violations",
    "tune",
    "tune_optuna",
    "tune_remark2",
]

#: The gains each law has (controller keys).
GAINS = {
    "eso-bsmc": ("bsmc.k", "bsmc.eta", "eso.alpha"),
    "dual-eso-bsmc": ("bsmc.k", "bsmc.eta", "eso.alpha", "eso2.omega"),
    "ofnbsmc": ("bsmc.k", "bsmc.eta", "eso.alpha", "do.omega", "rbf.zeta", "rbf.gamma"),
}
#: The observers' bandwidths: forward Euler is stable for gain * h < 2.
BANDWIDTHS = ("eso.alpha", "eso2.omega", "do.omega")
#: What an unstable run counts as in the robust RMSE [deg].
UNSTABLE_RMSE = 100.0
_EST = {name: i for i, name in enumerate(ESTIMATE_NAMES)}


def remark2_violations(
    gains: dict[str, float], period: float, discretisation: str = "euler"
) -> list[str]:
    """Which of Remark 2's checkable conditions ``gains`` break (empty = admissible);
    ``discretisation`` is the law's resolved form (the Euler step bounds apply to ``euler``)."""
    out = [f"{k} = {v:g} must be > 0" for k, v in gains.items() if not v > 0]
    for key in BANDWIDTHS if discretisation == "euler" else ():
        if key in gains and gains[key] * period >= 2.0:
            out.append(f"{key} * h = {gains[key] * period:.3g} >= 2: its Euler step is unstable")
    return out


def _hf_share(x: np.ndarray, h: float, cutoff_hz: float) -> float:
    """Share of ``x``'s (detrended) power above ``cutoff_hz``."""
    x = x[np.isfinite(x)]
    if x.size < 16:
        return math.nan
    spec = np.abs(np.fft.rfft(x - x.mean())) ** 2
    f = np.fft.rfftfreq(x.size, h)
    total = spec.sum()
    return float(spec[f > cutoff_hz].sum() / total) if total > 0 else 0.0


def _run(args: tuple[Config, dict[str, Any], bool, float]) -> dict[str, float]:
    cfg, overrides, traces, cutoff = args
    res = simulate(cfg.replace(overrides))
    stable = res.stopped_early is None
    rmse = float(res.metrics()["rmse_deg"] or math.nan) if stable else UNSTABLE_RMSE
    out = {"rmse": rmse if math.isfinite(rmse) else UNSTABLE_RMSE, "stable": stable}
    if traces:
        h = float(cfg["controller"]["period"])
        keep = res.t >= min(1.0, 0.5 * float(res.t[-1]))
        names = ("x3h", "xe1h", "f2h") if cfg["controller"]["law"] == "ofnbsmc" else ("x3h",)
        out["chatter"] = _hf_share(res.u[keep], h, cutoff) if stable else 1.0
        fl = [_hf_share(res.est[keep, _EST[n]], h, cutoff) for n in names]
        out["fluctuation"] = max(fl) if stable else 1.0
    return out


class Evaluator:
    """The evaluation set and how a candidate is judged (see the module docstring)."""

    def __init__(
        self, base: Config, law: str, draws: int, seed: int, quantile: float, cutoff_hz: float,
        pool: Executor,
    ) -> None:  # fmt: skip
        base = base.replace({"controller.law": law, "trajectory.kind": "low"})
        # the form the paper's gains get at this period, pinned: a candidate's faster gain must
        # not switch an ``auto`` law to another discretisation midway through a search
        self.form = resolve_discretisation(base["controller"])
        self.base = base.replace({"controller.discretisation": self.form})
        self.law, self.quantile, self.cutoff, self.pool = law, quantile, cutoff_hz, pool
        dist = load_draws(default_draws_path())
        self.set = [{}] + [
            t.overrides for t in montecarlo_tasks(self.base, dist, draws, seed, [law])
        ]
        self.period = float(self.base["controller"]["period"])
        self.runs = 0
        self.pruned = 0

    def __call__(self, gains: dict[str, float], on: Sequence[dict] | None = None) -> dict:
        why = remark2_violations(gains, self.period, self.form)
        if why:
            self.pruned += 1
            return {"gains": gains, "pruned": why}
        cfg = self.base.replace({f"controller.{k}": v for k, v in gains.items()})
        items = self.set if on is None else on
        tasks = [(cfg, ov, i == 0, self.cutoff) for i, ov in enumerate(items)]
        results = list(self.pool.map(_run, tasks))
        self.runs += len(tasks)
        rmse = np.array([r["rmse"] for r in results])
        return {
            "gains": dict(gains),
            "rmse": float(np.quantile(rmse, self.quantile)),
            "rmse_nominal": float(rmse[0]),
            "stable": all(r["stable"] for r in results),
            "chatter": results[0]["chatter"],
            "fluctuation": results[0]["fluctuation"],
        }


#: Remark 2's procedure takes at most this many steps per stage (:func:`tune_remark2`)
MAX_STEPS = 8


def planned_runs(methods: Sequence[str], trials: int, draws: int, held_out: int) -> int:
    """The most runs :func:`tune` makes: the paper's gains and each candidate on the nominal
    plant plus ``draws``, then the paper's and each method's gains on ``held_out`` + 1."""
    stages = 2 + 2 * MAX_STEPS + 3 * MAX_STEPS  # start, back off; stages 1-2; stage 3's three
    candidates = 1 + (stages if "remark2" in methods else 0)
    candidates += trials if "optuna" in methods else 0
    return candidates * (1 + draws) + (1 + len(methods)) * (1 + held_out)


def _ok(r: dict, chatter_max: float) -> bool:
    return "pruned" not in r and r["stable"] and r["chatter"] <= chatter_max


def tune_remark2(
    ev: Evaluator, start: dict[str, float], *, step: float = 1.25, min_gain: float = 0.02,
    chatter_max: float, fluct_max: float, backoff: float = 0.9, max_steps: int = MAX_STEPS,
    note: Callable[[str], None] = lambda _: None,
) -> tuple[dict[str, float], list[dict]]:  # fmt: skip
    """Remark 2's four stages; returns the gains and every evaluation made (in order)."""
    path: list[dict] = []
    gains = dict(start)

    def judge(g: dict[str, float], stage: str) -> dict:
        r = ev(g) | {"stage": stage}
        path.append(r)
        return r

    best = judge(gains, "start")
    # stage 1: K and eta up until the tracking stops improving, without chattering
    for _ in range(max_steps):
        trial = gains | {"bsmc.k": gains["bsmc.k"] * step, "bsmc.eta": gains["bsmc.eta"] * step}
        r = judge(trial, "1: K, eta")
        if not _ok(r, chatter_max) or r["rmse"] > best["rmse"] * (1 - min_gain):
            break
        gains, best = trial, r
    note(f"stage 1: K {gains['bsmc.k']:.4g}, eta {gains['bsmc.eta']:.4g}: {best['rmse']:.4g} deg")
    # stage 2: alpha up until the estimates fluctuate, then one step back
    for _ in range(max_steps):
        trial = gains | {"eso.alpha": gains["eso.alpha"] * step}
        r = judge(trial, "2: alpha")
        if not _ok(r, chatter_max) or r["fluctuation"] > fluct_max:
            break  # the step that fluctuates is not taken: "slightly reduced"
        if r["rmse"] <= best["rmse"]:
            best = r
        gains = trial
    note(f"stage 2: alpha {gains['eso.alpha']:.4g}")
    # stage 3: omega, then zeta and gamma, while f2h and xe1h converge and tracking holds
    for keys in (("eso2.omega",), ("do.omega",), ("rbf.zeta", "rbf.gamma")):
        if keys[0] not in gains:
            continue
        for _ in range(max_steps):
            trial = gains | {k: gains[k] * step for k in keys}
            r = judge(trial, f"3: {', '.join(keys)}")
            if not _ok(r, chatter_max) or r["fluctuation"] > fluct_max or r["rmse"] > best["rmse"]:
                break
            gains, best = trial, r
        note(f"stage 3: {', '.join(f'{k} {gains[k]:.4g}' for k in keys)}")
    # stage 4: every gain slightly down
    final = {k: v * backoff for k, v in gains.items()}
    r = judge(final, "4: back off")
    if _ok(r, chatter_max):
        gains = final
    return gains, path


def tune_optuna(
    ev: Evaluator, paper: dict[str, float], *, trials: int, seed: int, chatter_max: float,
    note: Callable[[str], None] = lambda _: None,
) -> tuple[dict[str, float], list[dict], list[dict]]:  # fmt: skip
    """Multi-objective TPE; returns the chosen gains (the Pareto point with the lowest robust
    RMSE among those that do not chatter), every trial, and the Pareto front."""
    try:
        import optuna
    except ImportError as err:  # pragma: no cover - the tune extra installs it
        raise ConfigError("ehs tune --method optuna needs optuna: pip install optuna") from err
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    done: list[dict] = []

    def objective(trial: Any) -> tuple[float, float]:
        g = {k: trial.suggest_float(k, v / 4, v * 4, log=True) for k, v in paper.items()}
        r = ev(g)
        done.append(r | {"trial": trial.number})
        if "pruned" in r:
            raise optuna.TrialPruned("; ".join(r["pruned"]))
        return r["rmse"], r["chatter"]

    sampler = optuna.samplers.TPESampler(seed=seed, multivariate=True)
    study = optuna.create_study(directions=["minimize", "minimize"], sampler=sampler)
    study.enqueue_trial(dict(paper))  # the paper's gains are one of the candidates
    study.optimize(objective, n_trials=trials, callbacks=[lambda s, t: note(f"trial {t.number}")])
    front = [next(d for d in done if d.get("trial") == t.number) for t in study.best_trials]
    calm = [f for f in front if f["chatter"] <= chatter_max] or front
    chosen = min(calm, key=lambda f: f["rmse"])
    return dict(chosen["gains"]), done, front


def _param_file(law: str, gains: dict[str, float]) -> str:
    lines = ["# ehs tune: the tuned gains (ehs simulate --params FILE, or a node's --params-file)",
             "controller:", "  ros__parameters:", f"    law: {law}"]  # fmt: skip
    lines += [f"    {k}: {v!r}" for k, v in sorted(gains.items())]
    return "\n".join(lines) + "\n"


def tune(
    base: Config, out_dir: Path, *, law: str, methods: Sequence[str] = ("remark2", "optuna"),
    trials: int = 40, draws: int = 3, held_out: int = 10, seed: int = 0, quantile: float = 0.75,
    chatter_hz: float | None = None, jobs: int | None = None,
    note: Callable[[str], None] = lambda _: None,
) -> dict[str, Any]:  # fmt: skip
    """Both methods on ``law``; writes tune.json, tuned_<method>.yaml, pareto.png.
    ``chatter_hz`` None: 500 Hz or a quarter of the control rate, whichever is lower."""
    if law not in GAINS:
        raise ConfigError(f"ehs tune: --law must be one of {', '.join(GAINS)} (C2-C4)")
    if chatter_hz is None:
        chatter_hz = min(500.0, 0.25 / float(base["controller"]["period"]))
    out_dir.mkdir(parents=True, exist_ok=True)
    ctl = base["controller"]
    paper = {k: float(ctl[k]) for k in GAINS[law]}
    report: dict[str, Any] = {"law": law, "paper_gains": paper, "quantile": quantile,
                              "evaluation_draws": draws, "chatter_hz": chatter_hz,
                              "period_s": float(base["controller"]["period"]),
                              "duration_s": float(base["run"]["duration"])}  # fmt: skip
    simulate(base.replace({"run.duration": 0.01, "controller.law": law}))  # compile, then fork
    with executor(jobs, None) as pool:
        ev = Evaluator(base, law, draws, seed, quantile, chatter_hz, pool)
        ref = ev(paper)
        chatter_max = max(2.0 * ref["chatter"], 0.02)
        fluct_max = max(2.0 * ref["fluctuation"], 0.02)
        report |= {"paper": ref, "chatter_max": chatter_max, "fluctuation_max": fluct_max}
        held_seed = (seed + 1_000_003) % 2**32  # a seed of one 32-bit word (montecarlo)
        held = Evaluator(base, law, held_out, held_seed, quantile, chatter_hz, pool)
        chosen: dict[str, dict[str, float]] = {}
        if "remark2" in methods:
            gains, path = tune_remark2(ev, paper, chatter_max=chatter_max, fluct_max=fluct_max,
                                       note=note)  # fmt: skip
            chosen["remark2"] = gains
            report["remark2"] = {"gains": gains, "path": path}
        if "optuna" in methods:
            gains, trials_done, front = tune_optuna(ev, paper, trials=trials, seed=seed,
                                                    chatter_max=chatter_max, note=note)  # fmt: skip
            chosen["optuna"] = gains
            report["optuna"] = {"gains": gains, "trials": trials_done, "pareto_front": front}
        report["pruned"] = ev.pruned
        report["held_out"] = {"draws": held_out, "paper": held(paper)}
        for method, gains in chosen.items():
            report["held_out"][method] = held(gains)
            (out_dir / f"tuned_{method}.yaml").write_text(_param_file(law, gains))
    report["runs"] = ev.runs + held.runs
    write_json(out_dir / "tune.json", report)
    _plot(report, out_dir / "pareto.png")
    return report


def _plot(report: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5))
    if "optuna" in report:
        pts = [t for t in report["optuna"]["trials"] if "pruned" not in t]
        ax.plot([t["chatter"] for t in pts], [t["rmse"] for t in pts], ".", color="0.6",
                label="optuna trials")  # fmt: skip
        front = sorted(report["optuna"]["pareto_front"], key=lambda t: t["chatter"])
        ax.plot(
            [t["chatter"] for t in front], [t["rmse"] for t in front], "o-", label="Pareto front"
        )
    if "remark2" in report:
        path_ = [t for t in report["remark2"]["path"] if "pruned" not in t]
        ax.plot([t["chatter"] for t in path_], [t["rmse"] for t in path_], "s--", ms=4,
                label="Remark 2 procedure")  # fmt: skip
    ax.plot([report["paper"]["chatter"]], [report["paper"]["rmse"]], "k*", ms=14, label="paper")
    ax.set_xlabel(f"chatter: share of u's power above {report['chatter_hz']:g} Hz")
    ax.set_ylabel(f"robust RMSE (q{report['quantile']:g} over the set) [deg]")
    ax.set_yscale("log")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(f"ehs tune {report['law']}")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
