"""What a run or a study may take here: the memory a run holds, the runs a study plans.

Checked before anything is made or written; a run or a plan beyond them is refused (exit 2)
with what fits.
"""

from __future__ import annotations

import os

from ehs_control.core.errors import ConfigError
from ehs_control.core.params import Config


def available_memory() -> int | None:
    """Bytes of memory available now (Linux ``MemAvailable``), else free physical pages."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, AttributeError):
        return None


def check_run_size(cfg: Config) -> None:
    """ConfigError unless what ``ehs simulate`` holds for the run fits in the memory available.

    The engine streams the run to the writers chunk by chunk (``simulate(keep=False)``), so
    what grows with the run is only the missed-period schedule (``run.miss_rate`` > 0: one byte
    per tick); the noise generator holds one chunk's samples (``plant.noise.sample_time``).
    """
    from ehs_sim.core.engine import CHUNK_TICKS

    plant = cfg["plant"]
    duration, period = float(cfg["run"]["duration"]), float(plant["period"])
    per_tick = 1 if cfg["run"]["miss_rate"] > 0 else 0
    ticks = duration / period + 1.0
    noisy = plant["noise.enabled"] and plant["noise.power"] > 0
    samples = CHUNK_TICKS * period / float(plant["noise.sample_time"]) + 1.0 if noisy else 0.0
    available = available_memory()
    if available is None or ticks * per_tick + 8 * samples <= available / 2:
        return
    if 8 * samples > available / 2:
        raise ConfigError(
            f"plant.noise.sample_time = {plant['noise.sample_time']:g} s at plant.period = "
            f"{period:g} s draws {samples:.3g} noise samples per chunk of {CHUNK_TICKS} ticks: "
            f"more than the {available / 2**30:.1f} GiB available here hold"
        )
    fit = available / 2 // per_tick
    raise ConfigError(
        f"run.duration = {duration:g} s at plant.period = {period:g} s is {ticks:.3g} ticks: "
        f"with run.miss_rate > 0 a run keeps {per_tick} byte per tick in memory (the "
        f"missed-period schedule), so at most {fit:.3g} ticks ({fit * period:.4g} s at this "
        f"period) fit in half the {available / 2**30:.1f} GiB available here"
    )


def plan_limit(max_runs: int) -> tuple[int, str]:
    """The most runs a study may plan here, and why: ``--max-runs``, or what half the memory
    available holds at :data:`~ehs_sim.studies.runner.PLAN_BYTES_PER_RUN` a run."""
    from ehs_sim.studies.runner import PLAN_BYTES_PER_RUN

    available = available_memory()
    if available is not None and available / 2 // PLAN_BYTES_PER_RUN < max_runs:
        fit = int(available / 2 // PLAN_BYTES_PER_RUN)
        return fit, (
            f"the {fit} runs half the {available / 2**30:.1f} GiB of memory available here "
            f"holds (about {PLAN_BYTES_PER_RUN // 1024} KiB a planned run)"
        )
    return max_runs, f"the study budget of {max_runs} runs: raise it with --max-runs N if meant"


def check_plan(what: str, tasks: int, laws: int, cfg: Config, max_runs: int) -> None:
    """ConfigError unless a study of ``tasks`` runs of ``laws`` laws each stays within
    :func:`plan_limit`; said before anything is made or written."""
    runs = tasks * laws
    limit, why = plan_limit(max_runs)
    if runs > limit:
        sim_s = runs * float(cfg["run"]["duration"])
        raise ConfigError(
            f"{what}: {tasks} x {laws} law(s) = {runs} runs ({sim_s:.3g} simulated s), more "
            f"than {why}"
        )
