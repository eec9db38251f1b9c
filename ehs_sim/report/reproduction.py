"""``report.md`` of ``ehs reproduce``: the tables side by side with the paper's, the ratios,
the checks of the expected outcomes (:func:`check_outcomes`) and the discussion of where the
runs and the paper differ."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ehs_control.core.params import Config
from ehs_sim.data.paper import ALL_LAWS, C_NAME, PAPER_LAWS, TRAJECTORIES


def _fmt(x: float | None, digits: int = 4) -> str:
    return "—" if x is None else f"{x:.{digits}g}"


def check_outcomes(
    results: dict[tuple[str, str, str], dict[str, Any]],
    paper: dict[tuple[str, str], dict[str, Any]],
    noise_modes: Sequence[str],
) -> list[dict[str, Any]]:
    """The issue's expected outcomes, each with a verdict and the numbers behind it."""
    out = []
    for noise in noise_modes:
        unstable = [
            f"{tj}/{law}"
            for tj in TRAJECTORIES
            for law in ALL_LAWS
            if not results[(noise, tj, law)]["stable"]
        ]
        out.append(
            {
                "noise": noise,
                "check": "every law stable on both trajectories",
                "passed": not unstable,
                "detail": "unstable: " + ", ".join(unstable)
                if unstable
                else "all 10 runs finished inside the plant's range",
            }
        )
        for tj in TRAJECTORIES:
            rm = [results[(noise, tj, law)]["rmse_deg"] for law in reversed(PAPER_LAWS)]
            ok = all(
                a is not None and b is not None and a < b for a, b in zip(rm, rm[1:], strict=False)
            )
            out.append(
                {
                    "noise": noise,
                    "check": f"RMSE C4 < C3 < C2 < C1 ({tj})",
                    "passed": ok,
                    "detail": " < ".join(f"{_fmt(r)}" for r in rm),
                }
            )
            cells = [
                (law, _ratio(results[(noise, tj, law)].get("l2_e1_deg"),
                             paper[(tj, law)]["paper_first_column"]))
                for law in PAPER_LAWS
            ]  # fmt: skip
            out.append(
                {
                    "noise": noise,
                    "check": f"first column = L2 e1 within 0.5-2x of the paper, every cell ({tj})",
                    "passed": all(r is not None and 0.5 <= r <= 2.0 for _, r in cells),
                    "detail": "ours/paper: "
                    + ", ".join(f"{C_NAME[law]} {_fmt(r, 3)}" for law, r in cells),
                }
            )
            ratios = []
            ok = True
            for sc in ("S1", "S2", "S3"):
                ours = results[(noise, tj, "ofnbsmc")]["scenarios"][sc]["max_abs_e1_deg"]
                theirs = paper[(tj, "ofnbsmc")]["scenarios"][sc]["max_abs_e1_deg"]
                r = None if ours is None else ours / theirs
                ok &= r is not None and 1 / 3 <= r <= 3
                ratios.append(f"{sc} {_fmt(r, 3)}")
            out.append(
                {
                    "noise": noise,
                    "check": f"C4 max e1 within 3x of the paper ({tj})",
                    "passed": bool(ok),
                    "detail": "ours/paper: " + ", ".join(ratios),
                }
            )
    return out


def report_text(
    results: dict[tuple[str, str, str], dict[str, Any]],
    paper: dict[tuple[str, str], dict[str, Any]],
    checks: list[dict[str, Any]],
    noise_modes: Sequence[str],
    base: Config,
    figs: list[Path],
    out_dir: Path,
    elapsed: float,
) -> str:
    """``report.md``: the set-up, the checks, Tables 4-5 per noise setting beside the paper's,
    the discussion and the figures (``figs``, linked relative to ``out_dir``)."""
    lines = ["# Reproduction of Dang, Do, Truong (Machines 2024) Tables 4-5", ""]
    lines += _setup_lines(results, base, elapsed)
    lines += ["## Checks", "", "| noise | check | verdict | numbers |", "|---|---|---|---|"]
    for c in checks:
        lines.append(
            f"| {c['noise']} | {c['check']} | {'PASS' if c['passed'] else 'FAIL'} | {c['detail']} |"
        )
    for noise in noise_modes:
        for tj, table in (("low", "Table 4"), ("high", "Table 5")):
            lines += _table_lines(results, paper, noise, tj, table)
    lines += [
        "",
        "## Where we differ from the paper, and why we think so",
        "",
        *_discussion(results, paper, noise_modes, base),
        "",
        "## Figures",
        "",
    ]
    lines += [f"![{f.stem}]({f.relative_to(out_dir).as_posix()})" for f in figs]
    return "\n".join(lines) + "\n"


def integrator_text(plant: Mapping[str, Any]) -> str:
    """The plant integrator of the ``plant`` section in words (``plant.integrator.*``)."""
    tol = f"error control {plant['integrator.error_tol']:g} rad"
    if plant["integrator.method"] == "rodas3":
        return (
            f"RODAS3 (Rosenbrock, analytic Jacobian, step-size control inside each "
            f"{plant['period']:g} s period), {tol} per step"
        )
    return (
        f"SDIRK3, {plant['integrator.substeps']} substeps per {plant['period']:g} s period "
        f"(more where the period is redone), {tol} per period"
    )


def _setup_lines(
    results: dict[tuple[str, str, str], dict[str, Any]], base: Config, elapsed: float
) -> list[str]:
    """How the runs were made (integrator, noise, C4's options), what the errors and windows
    are, and the runs' verdicts."""
    p = base["plant"]
    return [
        f"Generated by `ehs reproduce` in {elapsed:.1f} s. Plant step: {integrator_text(p)}; "
        "noise power "
        f"{p['noise.power']:g} rad^2 s "
        f"(std {np.sqrt(p['noise.power'] / p['noise.sample_time']):.2g} rad) "
        f"when on; C4 ESO f2h mode `{base['controller']['eso.f2h_mode']}`, "
        f"slope term in dx3d: {base['controller']['rbf.slope_in_dx3d']}.",
        "",
        "Errors are true-state errors (e1 = phi - yd in deg, e2 = w - yd' in deg/s). "
        f"Windows: {_windows_text(results)}. 'max' columns include the transient right after "
        f"each switch; '(steady)' leaves out its first "
        f"{base['run']['metrics.switch_settle']:g} s.",
        "",
        *_verdict_lines(results),
    ]


def _cell(ours: float | None, theirs: float | None) -> str:
    """``ours / theirs``, or ``ours`` alone where the paper has no value."""
    return _fmt(ours) if theirs is None else f"{_fmt(ours)} / {_fmt(theirs)}"


def _table_lines(
    results: dict[tuple[str, str, str], dict[str, Any]],
    paper: dict[tuple[str, str], dict[str, Any]],
    noise: str,
    tj: str,
    table: str,
) -> list[str]:
    """The paper's ``table`` (trajectory ``tj``) with our ``noise`` runs beside it, and the
    L2 e1 ratios to C4."""
    lines = [
        "",
        f"## {table} ({tj} frequency, T = {4 if tj == 'low' else 2} s), {noise}",
        "",
        "Each cell: ours / paper.",
        "",
        "| law | RMSE [deg] | L2 e1 [deg s^0.5] (paper's first column, ratio) | "
        "max e1 S1 | max e1 S2 | max e1 S3 | max e2 S1 | "
        "max e2 S2 | max e2 S3 | max e2 S2/S3 (steady) | max abs u [V] |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for law in ALL_LAWS:
        m = results[(noise, tj, law)]
        row_paper = paper.get((tj, law))
        sc = m["scenarios"]
        first = row_paper and row_paper["paper_first_column"]
        l2 = _cell(m.get("l2_e1_deg"), first)
        if first:
            l2 += f" ({_fmt(_ratio(m.get('l2_e1_deg'), first), 3)})"
        row = [
            f"{C_NAME[law]} {law}" + ("" if m["stable"] else " (UNSTABLE)"),
            _fmt(m["rmse_deg"]),
            l2,
        ]
        for q in ("max_abs_e1_deg", "max_abs_e2_deg_s"):
            for s in ("S1", "S2", "S3"):
                row.append(_cell(sc[s][q], row_paper and row_paper["scenarios"][s][q]))
        row.append(
            f"{_fmt(sc['S2']['max_abs_e2_deg_s_steady'])} / "
            f"{_fmt(sc['S3']['max_abs_e2_deg_s_steady'])}"
        )
        row.append(_fmt(m["max_abs_u_v"]))
        lines.append("| " + " | ".join(row) + " |")
    l2 = {law: results[(noise, tj, law)].get("l2_e1_deg") for law in PAPER_LAWS}
    paper_l2 = {law: paper[(tj, law)]["paper_first_column"] for law in PAPER_LAWS}
    lines += [
        "",
        "L2 e1 ratios to C4, ours (paper's first column): "
        + ", ".join(
            f"{C_NAME[law]}/C4 = {_fmt(_ratio(l2[law], l2['ofnbsmc']), 3)} "
            f"({paper_l2[law] / paper_l2['ofnbsmc']:.3g})"
            for law in PAPER_LAWS[:-1]
        ),
    ]
    return lines


def _ratio(a: float | None, b: float | None) -> float | None:
    return None if a is None or b is None or b == 0 else a / b


def _windows_text(results: dict[tuple[str, str, str], dict[str, Any]]) -> str:
    """The scenario windows of the runs, as measured ("S1 [1, 6) s, ...")."""
    sc = next(iter(results.values()))["scenarios"]
    parts = []
    for i, (name, w) in enumerate(sc.items()):
        t0, t1 = w["window_s"]
        if t0 is None or t1 is None:
            parts.append(f"{name} empty (its switch is beyond the run)")
            continue
        parts.append(f"{name} [{t0:g}, {t1:g}{']' if i == len(sc) - 1 else ')'} s")
    return ", ".join(parts)


def _verdict_lines(results: dict[tuple[str, str, str], dict[str, Any]]) -> list[str]:
    """What the runs' verdicts (docs/verdict.md) and stability say, from the runs."""
    invalid = [(k, m) for k, m in sorted(results.items()) if not m.get("valid", True)]
    unstable = ["/".join(k) for k, m in sorted(results.items()) if not m["stable"]]
    if not invalid:
        return [f"Every one of the {len(results)} runs is valid and stable.", ""]
    lines = [
        f"{len(invalid)} of the {len(results)} runs are INVALID (their figures are not a "
        f"controlled run's); unstable: {', '.join(unstable) or 'none'}.",
        "",
    ]
    lines += [f"- {'/'.join(k)}: {'; '.join(m['verdict_reasons'])}" for k, m in invalid]
    return [*lines, ""]


def _range(values: Sequence[float | None]) -> tuple[float, float] | None:
    known = [v for v in values if v is not None]
    return (min(known), max(known)) if known else None


def _range_text(r: tuple[float, float] | None) -> str:
    return "n/a" if r is None else f"{r[0]:.2f}-{r[1]:.2f}x"


def _discussion(
    results: dict[tuple[str, str, str], dict[str, Any]],
    paper: dict[tuple[str, str], dict[str, Any]],
    noise_modes: Sequence[str],
    base: Config,
) -> list[str]:
    """The report's discussion: every figure and every claim from this run's results, its
    configuration or the paper's tables."""
    noise = noise_modes[0]
    return [
        *_first_column(results, paper, noise, base),
        _velocity_maxima(results, paper, noise, base),
        _eps1_maxima(results, paper, noise),
        _f2h_mode(results, noise, base),
        _noise_and_weights(results, noise_modes, base),
    ]


def _first_column(
    results: dict[tuple[str, str, str], dict[str, Any]],
    paper: dict[tuple[str, str], dict[str, Any]],
    noise: str,
    base: Config,
) -> list[str]:
    """The paper's first column against our RMSE and L2 norm (which it matches)."""
    first = {tj: paper[(tj, "pid")]["paper_first_column"] for tj in TRAJECTORIES}
    peak = {
        tj: max(v["max_abs_e1_deg"] for v in paper[(tj, "pid")]["scenarios"].values())
        for tj in TRAJECTORIES
    }
    cells = [(tj, law) for tj in TRAJECTORIES for law in PAPER_LAWS]
    rmse_r = _range(
        [_ratio(results[(noise, tj, law)]["rmse_deg"], paper[(tj, law)]["paper_first_column"])
         for tj, law in cells]
    )  # fmt: skip
    l2 = {
        (tj, law): _ratio(results[(noise, tj, law)].get("l2_e1_deg"),
                          paper[(tj, law)]["paper_first_column"])
        for tj, law in cells
    }  # fmt: skip
    l2_r = _range(list(l2.values()))
    duration = float(base["run"]["duration"])
    c1, c4 = (results[(noise, "low", law)]["rmse_deg"] for law in ("pid", "ofnbsmc"))
    below = rmse_r is not None and rmse_r[1] < 1.0
    matches = l2_r is not None and 0.5 <= l2_r[0] and l2_r[1] <= 2.0
    exceeds = all(first[tj] > peak[tj] for tj in TRAJECTORIES)
    out = [
        "- **First column.** The paper labels it RMSE"
        + (
            ", but it cannot be a plain RMSE of the angle error: an RMSE never exceeds the "
            f"largest error, and C1's {first['low']:.3g} deg (low) and {first['high']:.3g} deg "
            f"(high) exceed its own max e1 of {peak['low']:.3g} and {peak['high']:.3g} deg."
            if exceeds
            else "."
        )
        + f" Our plain RMSE (C1 {_fmt(c1)}, C4 {_fmt(c4)} deg at low frequency) is "
        + (
            f"below it in every cell ({_range_text(rmse_r)})."
            if below
            else f"{_range_text(rmse_r)} of it across the cells."
        )  # fmt: skip
        + f" The integral norm sqrt(integral of e1^2 dt) over the {duration:g} s run "
        f"(`l2_e1_deg`, sqrt({duration:g} s) x RMSE) is {_range_text(l2_r)} of the paper's "
        "cells (the L2 column above, ratio in brackets)"
        + (
            ": consistent with it being the paper's metric."
            if matches
            else ": in this run not within 0.5-2x of every cell."
        )  # fmt: skip
    ]
    outliers = [(k, r) for k, r in l2.items() if r is not None and not 0.8 <= r <= 1.25]
    if outliers:
        out[0] += (
            " The cells outside 0.8-1.25x, next to the same law's largest max e1 ratio of the "
            "three windows (ours/paper):"
        )
    for (tj, law), r in outliers:
        out.append(_outlier_line(results[(noise, tj, law)], paper[(tj, law)], tj, law, r))
    return out


def _outlier_line(m: dict[str, Any], pr: dict[str, Any], tj: str, law: str, r: float) -> str:
    """One cell whose L2 ratio is outside 0.8-1.25x, with its peak error ratio."""
    ms, pm = m["scenarios"], pr["scenarios"]
    peaks = [(_ratio(ms[sc]["max_abs_e1_deg"], pm[sc]["max_abs_e1_deg"]), sc) for sc in pm]
    peak, where = max(((x, sc) for x, sc in peaks if x), default=(None, ""))
    if peak is not None and peak > 1.0 and r < 1.0:
        why = f"smaller on average, larger at its peak (in {where}): errors more concentrated "
        why += "in time than the paper's"
    elif peak is not None and peak < 1.0 and r < 1.0:
        why = "smaller throughout: both the average and the peaks are below the paper's"
    elif r > 1.0:
        why = "larger on average than the paper's"
    else:
        why = "smaller on average than the paper's"
    return f"  - {C_NAME[law]} {tj}: L2 {_fmt(r, 3)}x, max e1 up to {_fmt(peak, 3)}x: {why}."


def _steady_ratios(
    results: dict[tuple[str, str, str], dict[str, Any]],
    paper: dict[tuple[str, str], dict[str, Any]],
    noise: str,
    laws: Sequence[str],
) -> tuple[float, float] | None:
    """Our steady S2/S3 max e2 over the paper's, over ``laws`` and both trajectories."""
    return _range([
        _ratio(results[(noise, tj, law)]["scenarios"][sc]["max_abs_e2_deg_s_steady"],
               paper[(tj, law)]["scenarios"][sc]["max_abs_e2_deg_s"])
        for tj in TRAJECTORIES for law in laws for sc in ("S2", "S3")
    ])  # fmt: skip


def _velocity_maxima(
    results: dict[tuple[str, str, str], dict[str, Any]],
    paper: dict[tuple[str, str], dict[str, Any]],
    noise: str,
    base: Config,
) -> str:
    """Our e2 maxima: the switches' transients, and the steady part against the paper."""
    p = base["plant"]
    m = results[(noise, "low", "ofnbsmc")]
    e2 = m["scenarios"]["S2"]
    period = m.get("trajectory_params", {}).get("period")
    paper_c4 = max(v["max_abs_e2_deg_s"] for v in paper[("low", "ofnbsmc")]["scenarios"].values())
    others = _steady_ratios(results, paper, noise, PAPER_LAWS[:-1])
    c4 = _steady_ratios(results, paper, noise, ("ofnbsmc",))
    reversals = (
        f" (every {period / 2:g} s from t = {period / 4:g} s at low frequency)" if period else ""
    )
    return (
        "- **Velocity error maxima.** Our max e2 in S2/S3 includes the first milliseconds after "
        f"the leakage and load switches (C4, low: {_fmt(e2['max_abs_e2_deg_s'])} deg/s "
        f"including the switch, {_fmt(e2['max_abs_e2_deg_s_steady'])} deg/s after it). The "
        f"leakage flow Ct (P1 - P2) switches on at t = {p['scenario.leak_start']:g} s "
        f"(Ct = {p['leak_coefficient']:.4g} m^3/(s Pa)), an abrupt disturbance every observer "
        f"needs time to absorb. The paper's e2 maxima (C4, low: up to {paper_c4:.3g} deg/s) look "
        "like steady-state ranges, as its text says ('in the steady state'); our '(steady)' "
        f"maxima are {_range_text(others)} of the paper's for C1-C3 and {_range_text(c4)} for "
        f"C4 (S2 and S3, both trajectories). Other peaks sit at the velocity reversals"
        f"{reversals}, where the Coulomb torque flips by 2 b2 = {2 * p['coulomb_friction']:g} N m "
        f"(tanh({p['coulomb_sharpness']:g} w)); an RBF network fed with the ESO's velocity "
        "cannot follow that step (test_rbf.py bounds the best offline fit near w = 0)."
    )


def _eps1_maxima(
    results: dict[tuple[str, str, str], dict[str, Any]],
    paper: dict[tuple[str, str], dict[str, Any]],
    noise: str,
) -> str:
    """C4's max e1 per window against the paper's."""
    r = _range([
        _ratio(results[(noise, tj, "ofnbsmc")]["scenarios"][sc]["max_abs_e1_deg"],
               paper[(tj, "ofnbsmc")]["scenarios"][sc]["max_abs_e1_deg"])
        for tj in TRAJECTORIES for sc in ("S1", "S2", "S3")
    ])  # fmt: skip
    within = r is not None and r[0] >= 0.5 and r[1] <= 2.0
    verdict = "within a factor of 2 of" if within else "NOT within a factor of 2 of"
    return (
        f"- **C4's eps1 maxima** (max e1 per window, both trajectories) are {_range_text(r)} of "
        f"the paper's: {verdict} them. We keep the paper's gains; lambda = 2 makes eps1 converge "
        "slowly once s is small, and the paper's Simulink model (solver, filter, noise power, "
        "where f2h enters the ESO) is not fully specified."
    )


def _f2h_mode(results: dict[tuple[str, str, str], dict[str, Any]], noise: str, base: Config) -> str:
    """The ESO-1 f2h formulation this run used, with its C4 figures."""
    mode = base["controller"]["eso.f2h_mode"]
    rm = " / ".join(f"{_fmt(results[(noise, tj, 'ofnbsmc')]['rmse_deg'])} deg {tj}"
                    for tj in TRAJECTORIES)  # fmt: skip
    return (
        f"- **f2h in ESO-1** (`controller.eso.f2h_mode`). This run uses `{mode}` (C4 RMSE {rm}, "
        f"{noise}). `omit` leaves the RBF estimate out of the discrete ESO; `explicit` puts it in "
        "as eq. 8 has it, `semi_implicit` with a linearly implicit x2h row; docs/eso-study.md "
        "compares them and explains why from y, u and g3 alone the split of x3 + f2 + d2 is "
        "unobservable. Fig. 6 therefore draws x3h against that total, and fig8_f2_xe1 C4's "
        "f2h + xe1h against f2 + d2, each from the run's truth."
    )


def _noise_and_weights(
    results: dict[tuple[str, str, str], dict[str, Any]], noise_modes: Sequence[str], base: Config
) -> str:
    """Noise, the slope term and the weight box: what this run had and how it fared."""
    p, c = base["plant"], base["controller"]
    std = np.sqrt(p["noise.power"] / p["noise.sample_time"])
    parts = []
    for noise in noise_modes:
        bad = [f"{tj}/{law}" for tj in TRAJECTORIES for law in ALL_LAWS
               if not results[(noise, tj, law)]["stable"]]  # fmt: skip
        u = max((results[(noise, tj, "ofnbsmc")]["max_abs_u_v"] or math.inf)
                for tj in TRAJECTORIES)  # fmt: skip
        state = "every law stable" if not bad else f"UNSTABLE: {', '.join(bad)}"
        parts.append(f"{noise}: {state}, C4 max |u| {_fmt(u)} V")
    bound = c["rbf.weight_bound"]
    box = f"|xi| <= {bound:g}" if bound > 0 else "unbounded (the paper's form)"
    return (
        "- **Noise, the slope term of dx3d and the weight box.** The paper gives no noise "
        f"power; this run's is {p['noise.power']:g} rad^2 s (std {std:.2g} rad) when on. "
        f"{'; '.join(parts)}. Slope term (d f2h/d x2h) dx2 in dx3d "
        f"(`controller.rbf.slope_in_dx3d`): {c['rbf.slope_in_dx3d']}; RBF weights {box} "
        "(`controller.rbf.weight_bound`, 0 = the paper's unbounded form). The README's noise "
        "study measures both at higher noise powers."
    )
