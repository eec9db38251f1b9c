"""Studies check their inputs before any work (issue 25): ``ehs montecarlo``, ``sweep``,
``tune`` and ``study`` refuse bad counts, seeds, jobs, quantiles, grids, draws files and plans
beyond the budget with exit 2 and the argument named, and nothing is made or written."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ehs_control.core.errors import ConfigError
from ehs_control.core.params import load_config
from ehs_sim.cli import limits
from ehs_sim.cli.main import main
from ehs_sim.studies.montecarlo import SEED_LIMIT, Draw, montecarlo_tasks

QUIET = ["--quiet"]


def _refused(capsys: pytest.CaptureFixture[str], argv: list[str], out: Path, *names: str) -> str:
    """``ehs argv`` exits 2 (an argparse or a one-line error), naming ``names``, with no
    traceback; ``out`` was never created."""
    try:
        code = main([*argv, "--out", str(out)])
    except SystemExit as exc:  # argparse's refusal of an argument
        code = exc.code
    err = capsys.readouterr().err
    assert code == 2, err
    assert "Traceback" not in err
    last = err.strip().splitlines()[-1]
    assert "error: " in last, err
    for name in names:
        assert name in last, (name, err)
    assert not out.exists()
    return last


@pytest.mark.parametrize(
    ("argv", "names"),
    [
        (["montecarlo", "--runs", "-5"], ["--runs", "1 or more"]),
        (["montecarlo", "--runs", "0"], ["--runs"]),
        (["montecarlo", "--runs", "1e12"], ["--runs"]),
        (["montecarlo", "--jobs", "-3"], ["--jobs", "worker processes"]),
        (["montecarlo", "--jobs", "100000"], ["--jobs"]),
        (["montecarlo", "--seed", "-1"], ["--seed", "4294967295"]),
        (["montecarlo", "--seed", str(2**32)], ["--seed"]),
        (["montecarlo", "--only", "-1"], ["--only"]),
        (["montecarlo", "--only", "1,x"], ["--only"]),
        (["montecarlo", "--only", str(2**32 + 1)], ["--only"]),
        (["montecarlo", "--max-runs", "0"], ["--max-runs"]),
        (["sweep", "--param", "controller.pid.kp=100:600:0"], ["--param"]),
        (["sweep", "--jobs", "0", "--param", "controller.pid.kp=1,2"], ["--jobs"]),
        (["sweep", "--param", "controller.pid.kp=-1,2"], ["--param", "controller.pid.kp"]),
        (["sweep", "--param", "plant.beta=1:2:2", "--param", "plant.beta=1:2:2"], ["--param"]),
        (["tune", "--law", "ofnbsmc", "--draws", "-2"], ["--draws"]),
        (["tune", "--law", "ofnbsmc", "--held-out", "-1"], ["--held-out"]),
        (["tune", "--law", "ofnbsmc", "--trials", "0"], ["--trials"]),
        (["tune", "--law", "ofnbsmc", "--quantile", "7"], ["--quantile", "0 ... 1"]),
        (["tune", "--law", "ofnbsmc", "--quantile", "nan"], ["--quantile", "finite"]),
        (["tune", "--law", "ofnbsmc", "--quantile", "-0.1"], ["--quantile"]),
        (["tune", "--law", "ofnbsmc", "--seed", "-1"], ["--seed"]),
        (["tune", "--law", "ofnbsmc", "--jobs", "-3"], ["--jobs"]),
        (["tune", "--law", "ofnbsmc", "--chatter-hz", "inf"], ["--chatter-hz"]),
        (["tune", "--law", "ofnbsmc", "--chatter-hz", "5000"], ["--chatter-hz", "Nyquist"]),
        (["study", "noise", "--jobs", "-3"], ["--jobs"]),
        (["reproduce", "--jobs", "0"], ["--jobs"]),
    ],
)
def test_a_bad_study_argument_is_refused_naming_it(tmp_path: Path, capsys, argv, names) -> None:
    _refused(capsys, [*argv, *QUIET], tmp_path / "out", *names)


def test_a_huge_grid_is_refused_before_it_is_made(tmp_path: Path, capsys) -> None:
    argv = ["sweep", "--param", "controller.pid.kp=100:600:1000000000", *QUIET]
    line = _refused(capsys, argv, tmp_path / "out", "1000000000 grid points", "--max-runs")
    assert "20000" in line
    # two grids each under the budget whose product is over it
    argv = ["sweep", "--param", "controller.pid.kp=1:2:200", "--param", "plant.beta=1e8:2e8:200",
            "--law", "pid", *QUIET]  # fmt: skip
    _refused(capsys, argv, tmp_path / "out", "40000 x 1 law", "40000 runs", "--max-runs")


def test_a_study_beyond_the_run_budget_is_refused_with_the_figure(tmp_path: Path, capsys) -> None:
    line = _refused(capsys, ["montecarlo", "--runs", "1000000000000", *QUIET], tmp_path / "o",
                    "4000000000000 runs", "--max-runs")  # fmt: skip
    assert "simulated s" in line
    _refused(capsys, ["montecarlo", "--runs", "5001", *QUIET], tmp_path / "o", "20004 runs")
    _refused(capsys, ["montecarlo", "--runs", "11", "--law", "pid", "--max-runs", "10", *QUIET],
             tmp_path / "o", "11 runs", "budget of 10")  # fmt: skip
    _refused(capsys, ["tune", "--law", "ofnbsmc", "--trials", "100000", *QUIET], tmp_path / "o",
             "ehs tune", "--max-runs")  # fmt: skip


def test_a_plan_beyond_the_memory_is_refused_even_under_max_runs(
    tmp_path: Path, capsys, monkeypatch
) -> None:
    monkeypatch.setattr(limits, "available_memory", lambda: 64 << 20)  # 64 MiB: 2048 runs
    argv = ["montecarlo", "--runs", "10000", "--max-runs", "1000000000", *QUIET]
    line = _refused(capsys, argv, tmp_path / "o", "40000 runs", "the 2048 runs", "memory")
    assert "0.1 GiB" in line
    # a grid too: refused before it is made (a 1e9-point grid alone is 8 GB of floats)
    argv = ["sweep", "--param", "controller.pid.kp=100:600:1000000000", "--max-runs", "1e11"]
    _refused(capsys, argv, tmp_path / "o", "--max-runs")
    argv = ["sweep", "--param", "controller.pid.kp=100:600:1000000000",
            "--max-runs", "100000000000", *QUIET]  # fmt: skip
    _refused(capsys, argv, tmp_path / "o", "1000000000 grid points", "2048 runs", "memory")


@pytest.mark.parametrize(
    ("draws", "names"),
    [
        ("plant.inertia: {uniform: [-10, -1]}", ["plant.inertia", "[-10, -1]", "(0, inf)"]),
        ("plant.inertia: {uniform: [-0.5, 1.5], relative: true}", ["plant.inertia"]),
        ("plant.inertia: {normal: [1.0, 0.5], relative: true}", ["plant.inertia", "standard"]),
        ("plant.noise.seed: {uniform: [0, 1.0e30]}", ["plant.noise.seed", "1e+30"]),
        ("plant.leak_coefficient: {uniform: [-1.0, 1.0]}", ["plant.leak_coefficient", "[0, inf)"]),
        ("plant.beta: {normal: [1.0e9, 1.0e9]}", ["plant.beta", "standard deviations"]),
    ],
)
def test_draws_that_leave_the_schema_range_are_refused(tmp_path: Path, capsys, draws, names):
    path = tmp_path / "draws.yaml"
    path.write_text(f"draws:\n  {draws}\n")
    _refused(capsys, ["montecarlo", "--draws", str(path), "--runs", "2", *QUIET],
             tmp_path / "o", str(path), *names, "not clipped")  # fmt: skip


@pytest.mark.parametrize("content", [bytes(range(256)) * 4, b"\x89PNG\r\n\x1a\n\0\0\0\rIHDR",
                                     b"draws: [unclosed\n", b"\xff\xfe d: 1"])  # fmt: skip
def test_a_draws_file_that_is_not_yaml_text_is_refused(tmp_path: Path, capsys, content) -> None:
    path = tmp_path / "draws.yaml"
    path.write_bytes(content)
    _refused(capsys, ["montecarlo", "--draws", str(path), "--runs", "2", *QUIET],
             tmp_path / "o", str(path))  # fmt: skip


def test_integer_draws_cover_the_full_range_without_collisions() -> None:
    base = load_config([], [])
    draws = [Draw("plant.noise.seed", {"uniform": [0, 2**63 - 1]})]
    seeds = [t.overrides["plant.noise.seed"] for t in montecarlo_tasks(base, draws, 2000, 0, [])]
    assert len(set(seeds)) == 2000
    assert max(seeds) > 2**62 and min(seeds) >= 0  # the upper half of the range too
    assert sum(s % 2 for s in seeds) > 900  # exact integers: odd as often as even
    # the noise seed each run draws is distinct across runs
    tasks = montecarlo_tasks(base, [], 20000, 1, [])
    assert len({t.extra["noise_seed"] for t in tasks}) == 20000


def test_a_seed_or_run_id_beyond_32_bits_is_refused() -> None:
    # numpy reads 2**32 as two words, and a trailing zero word as none: seed 2**32's run 0
    # would be seed 0's run 1
    a = np.random.default_rng([2**32, 0]).integers(0, 2**62)
    assert a == np.random.default_rng([0, 1]).integers(0, 2**62)
    base = load_config([], [])
    with pytest.raises(ConfigError, match="seed"):
        montecarlo_tasks(base, [], 1, SEED_LIMIT, [])
    with pytest.raises(ConfigError, match="run id"):
        montecarlo_tasks(base, [], 1, 0, [], only=[SEED_LIMIT])
