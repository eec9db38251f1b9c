"""When ``ehs up`` stops following a run (:class:`ehs_sim.stack.processes.RunWatch`): a lockstep
run is followed as long as its progress file shows new ticks, however slowly; one that shows none
for the stall time, or any run past an explicit overall bound, is given up with the reason."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from ehs_sim.stack import processes
from ehs_sim.stack.processes import RunWatch, default_timeout, mark_stopped, start_bound


class Clock:
    """A monotonic clock the test moves by hand."""

    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


@pytest.fixture
def clock(monkeypatch: pytest.MonkeyPatch) -> Clock:
    c = Clock()
    monkeypatch.setattr(processes.time, "monotonic", c)
    return c


def _write(path: Path, done: int, total: int = 10_000) -> None:
    path.write_text(json.dumps({"done": done, "total": total}))


def test_a_slow_run_that_advances_is_followed_to_its_end(tmp_path: Path, clock: Clock) -> None:
    path = tmp_path / "plant.progress"
    seen: list[tuple[int, int]] = []
    watch = RunWatch(path, clock.now, None, 60.0, lambda d, t: seen.append((d, t)))
    assert watch.poll() is None  # no file yet: the stall clock starts now
    for k in range(1, 40):  # 147 ticks/s, one file a second, 59 s between polls
        clock.now += 59.0
        _write(path, 147 * k)
        assert watch.poll() is None, k
    assert seen[-1] == (147 * 39, 10_000)


def test_a_run_with_no_new_tick_for_the_stall_time_is_given_up(
    tmp_path: Path, clock: Clock
) -> None:
    path = tmp_path / "plant.progress"
    watch = RunWatch(path, clock.now, None, 60.0)
    _write(path, 500)
    assert watch.poll() is None
    clock.now += 59.9
    _write(path, 500)  # rewritten, but no new tick
    assert watch.poll() is None
    clock.now += 0.2
    assert watch.poll() == "stalled: no new tick for 60 s of wall time"


def test_a_run_that_never_writes_progress_is_given_up_after_the_stall_time(
    tmp_path: Path, clock: Clock
) -> None:
    watch = RunWatch(tmp_path / "absent.progress", clock.now, None, 60.0)
    assert watch.poll() is None
    clock.now += 61.0
    assert watch.poll() is not None


def test_an_explicit_bound_ends_a_run_that_advances(tmp_path: Path, clock: Clock) -> None:
    path = tmp_path / "plant.progress"
    watch = RunWatch(path, clock.now, 80.0, 60.0)
    for k in range(1, 9):
        clock.now += 10.0
        _write(path, 1000 * k)
        assert watch.poll() is None, k
    clock.now += 0.5
    assert watch.poll() == "timed out after 80 s of wall time"


def test_wall_mode_has_no_stall_watch_but_an_overall_bound(tmp_path: Path, clock: Clock) -> None:
    bound = default_timeout("wall", 20.0)
    assert bound == pytest.approx(90.0)
    assert default_timeout("sim", 20.0) is None
    watch = RunWatch(tmp_path / "absent.progress", clock.now, bound, None)
    clock.now += 89.0
    assert watch.poll() is None
    clock.now += 2.0
    assert watch.poll() == "timed out after 90 s of wall time"
    assert start_bound(None) == processes.START_S and start_bound(30.0) == 30.0


def test_the_reason_reaches_stopped_early() -> None:
    import numpy as np

    class Result:
        t = np.array([0.0, 0.9455])
        stopped_early = ""

    signals = processes.StopSignals()
    signals.gave_up = "stalled: no new tick for 60 s of wall time"
    result = Result()
    mark_stopped(result, signals)  # type: ignore[arg-type]
    assert result.stopped_early == "stalled: no new tick for 60 s of wall time at t = 0.9455 s"
    signals.gave_up, signals.interrupted = None, True
    mark_stopped(result, signals)  # type: ignore[arg-type]
    assert result.stopped_early == "interrupted at t = 0.9455 s"


def test_ehs_up_watches_a_lockstep_run_for_a_stall_and_a_wall_run_not(tmp_path: Path) -> None:
    assert processes.watch_run(tmp_path / "p", 0.0, None, "sim").stall_s == processes.STALL_S
    assert processes.watch_run(tmp_path / "p", 0.0, 90.0, "wall").stall_s is None
