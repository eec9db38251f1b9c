"""The paper's Figures 3-10 from the reproduction's runs: tracking errors, commands and
estimates of every law per trajectory, beside the paper's values (matplotlib, Agg)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ehs_sim.data.paper import PAPER_LAWS  # noqa: E402
from ehs_sim.output.plots import LAW_COLORS, LAW_LABELS, Columns, draw_switches  # noqa: E402

__all__ = ["plot_reproduction"]


def _overlay(
    traces: Mapping[str, Columns],
    laws: Sequence[str],
    quantity: str,
    ylabel: str,
    title: str,
    path: Path,
    switches: Sequence[float],
    *,
    log: bool = False,
    truth: tuple[str, Columns, str] | None = None,
) -> Path:
    """One panel per law (shared x) of ``quantity`` for the given laws."""
    fig, axs = plt.subplots(
        len(laws), 1, figsize=(10, 2.2 * len(laws) + 0.8), sharex=True, squeeze=False
    )
    for ax, law in zip(axs[:, 0], laws, strict=True):
        c = traces[law]
        if truth is not None:
            tq, tc, tlabel = truth
            ax.plot(tc["t"], tc[tq], "k", lw=1.2, alpha=0.6, label=tlabel)
        ax.plot(c["t"], c[quantity], lw=0.8, color=LAW_COLORS[law], label=LAW_LABELS[law])
        if log:
            ax.set_yscale("symlog", linthresh=1e-3)
        ax.set_ylabel(ylabel)
        ax.legend(loc="upper right", fontsize=8)
        ax.grid(alpha=0.3)
        draw_switches(ax, switches)
    axs[0, 0].set_title(title)
    axs[-1, 0].set_xlabel("time [s]")
    _fixed_margins(fig, 2.2 * len(laws) + 0.8)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _fixed_margins(fig: Any, height: float) -> None:
    """Margins for a 10 in wide stack of panels ``height`` [in] tall: 0.5 in above (the title),
    0.6 in below (the time axis), the y labels in the left 8 %. What ``tight_layout`` gives these
    figures, without its text-extent pass (a third of ``ehs reproduce``'s plotting CPU)."""
    fig.subplots_adjust(
        left=0.08, right=0.98, top=1.0 - 0.5 / height, bottom=0.6 / height, hspace=0.35 / 2.2
    )


#: The figures of each trajectory, in order: (laws, column, y label, title, file stem, truth).
#: Laws (:func:`_figure_laws`): ``tracking`` = C1-C4, ``controls`` = C1-C4 and C0,
#: ``observers`` = C2-C4, ``dual`` = C3-C4, ``c4`` = C4 alone. ``truth``: the column of C0's
#: run drawn beside them, and its label (None: no truth).
FIGURES: tuple[tuple[str, str, str, str, str, tuple[str, str] | None], ...] = (
    ("tracking", "e1_deg", "$e_1$ [deg]", "Fig. 3: angle tracking error", "fig3_e1", None),
    ("tracking", "e2_deg_s", "$e_2$ [deg/s]", "Fig. 4: velocity tracking error", "fig4_e2", None),
    (
        "observers", "xe2h", r"$\hat x_{e2}$",
        "Fig. 5: lumped matched uncertainty estimate vs C0's ideal $f_3$", "fig5_xe2",
        ("xe2h", "ideal (C0)"),
    ),
    (
        "observers", "x3h", r"$\hat x_3$ [rad/s$^2$]",
        "Fig. 6: $\\hat x_3$ vs what it can estimate, $x_3 + f_2 + d_2$ "
        "(the split is unobservable from y, u)", "fig6_x3",
        ("acc_total", "true $x_3 + f_2 + d_2$ (C0's run)"),
    ),
    (
        "dual", "xe1h", r"$\hat x_{e1}$ [rad/s$^2$]",
        "Fig. 7-8: mismatched disturbance estimate vs C0's $d_2$", "fig7_xe1",
        ("xe1h", "ideal $d_2$ (C0)"),
    ),
    (
        "c4", "f2h_xe1h", r"$\hat f_2 + \hat x_{e1}$ [rad/s$^2$]",
        "Fig. 7-8: C4's network + DO vs the true $f_2 + d_2$ they share", "fig8_f2_xe1",
        ("f2d2", "true $f_2 + d_2$ (C0's run)"),
    ),
    (
        "c4", "f2h", r"$\hat f_2$ [rad/s$^2$]",
        "Fig. 7: RBF friction estimate vs C0's true $f_2$", "fig7_f2",
        ("f2h", "true $f_2$ (C0)"),
    ),
    ("controls", "u", "u [V]", "Fig. 9: control signals", "fig9_u", None),
)  # fmt: skip
#: The laws with an observer, whose estimates Figures 5-8 show.
OBSERVER_LAWS = ("eso-bsmc", "dual-eso-bsmc", "ofnbsmc")


def _figure_laws(which: str, present: Sequence[str]) -> list[str] | None:
    """The laws of the figure group ``which`` among the ``present`` ones (None: the figure is
    not drawn; the estimate figures need C0's run and an observer law)."""
    laws = [law for law in PAPER_LAWS if law in present]
    observers = [law for law in OBSERVER_LAWS if law in present]
    if which == "tracking":
        return laws
    if which == "controls":
        return [*laws, *(["model-bsc"] if "model-bsc" in present else [])]
    if "model-bsc" not in present or not observers:
        return None
    if which == "observers":
        return observers
    if which == "dual":
        return [law for law in observers if law != "eso-bsmc"]
    return ["ofnbsmc"] if "ofnbsmc" in present else None


def plot_reproduction(
    traces: Mapping[tuple[str, str], Columns],
    table: Mapping[tuple[str, str], Mapping[str, Any]],
    paper: Mapping[tuple[str, str], Mapping[str, Any]],
    out_dir: Path,
    switches: Sequence[float],
    *,
    bars: bool = True,
) -> list[Path]:
    """Figures 3-10 in spirit: tracking, errors, estimates against C0, controls, L2 bars.

    ``traces[(trajectory, law)]`` are decimated columns with derived ``e1_deg``/``e2_deg_s``;
    ``table`` our metrics, ``paper`` the paper's rows, keyed the same way. Figures 3-9 for the
    trajectories in ``traces``; with ``bars``, Fig. 10 for those in ``table``.
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    paths: list[Path] = []
    trajs = sorted({k[0] for k in traces}, key=["low", "high"].index)
    for traj in trajs:
        runs = {law: c for (tj, law), c in traces.items() if tj == traj}
        for which, column, ylabel, title, stem, truth in FIGURES:
            laws = _figure_laws(which, list(runs))
            if laws is None:
                continue
            paths.append(
                _overlay(
                    runs, laws, column, ylabel, f"{title}, {traj} frequency",
                    out_dir / f"{stem}_{traj}.png", switches,
                    truth=None if truth is None else (truth[0], runs["model-bsc"], truth[1]),
                )
            )  # fmt: skip
    if bars:
        in_table = sorted({k[0] for k in table}, key=["low", "high"].index)
        paths.append(_plot_l2(table, paper, in_table, out_dir / "fig10_l2.png"))
    return paths


def _plot_l2(
    table: Mapping[tuple[str, str], Mapping[str, Any]],
    paper: Mapping[tuple[str, str], Mapping[str, Any]],
    trajs: Sequence[str],
    path: Path,
) -> Path:
    """Fig. 10: the paper's first column against ours on the same metric, the integral norm
    sqrt(integral of e1^2 dt) (``l2_e1_deg``; that column is this norm), log scale."""
    fig, axs = plt.subplots(1, len(trajs), figsize=(6 * len(trajs), 4), squeeze=False)
    for ax, traj in zip(axs[0], trajs, strict=True):
        laws = [law for law in PAPER_LAWS if (traj, law) in table]
        x = np.arange(len(laws))
        ours = [table[(traj, law)].get("l2_e1_deg") or np.nan for law in laws]
        theirs = [paper.get((traj, law), {}).get("paper_first_column", np.nan) for law in laws]
        ax.bar(x - 0.2, ours, 0.4, label="this implementation (L2 e1)")
        ax.bar(x + 0.2, theirs, 0.4, label="paper (first column = L2 e1)")
        ax.set_xticks(x, [LAW_LABELS[law].split()[0] for law in laws])
        ax.set_yscale("log")
        ax.set_ylabel("L2 e1 [deg s^0.5]")
        ax.set_title(f"Fig. 10: L2 norm of e1, {traj} frequency")
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3, axis="y", which="both")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
