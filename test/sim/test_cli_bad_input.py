"""Bad input at the ``ehs`` command: exit 2, one line naming the key or file, no traceback."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from ehs_sim.cli.main import main

EHS = Path(sys.prefix) / "bin" / "ehs"
QUICK = ["--duration", "0.05", "--no-plots", "--no-mcap", "--quiet"]


def _fails_naming(capsys: pytest.CaptureFixture[str], argv: list[str], *names: str) -> str:
    """Run ``ehs argv`` in-process; assert exit 2 and a single error line naming ``names``."""
    assert main(argv) == 2
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("ehs: error: "), err
    assert "Traceback" not in err
    for name in names:
        assert name in lines[0], (name, err)
    return lines[0]


@pytest.mark.parametrize(
    ("override", "key"),
    [
        ("controller.pid.kp=1e400", "controller.pid.kp"),  # 1e400 reads as inf
        ("run.duration=.inf", "run.duration"),
        ("plant.noise.power=.inf", "plant.noise.power"),
        ("plant.beta=.inf", "plant.beta"),
        ("controller.bsmc.k=" + "9" * 400, "controller.bsmc.k"),  # an int beyond float range
        ("controller.eso.alpha=-.inf", "controller.eso.alpha"),
    ],
)
def test_a_non_finite_number_is_refused_with_its_key(tmp_path: Path, capsys, override, key):
    out = tmp_path / "x"
    line = _fails_naming(capsys, ["simulate", *QUICK, "--set", override, "--out", str(out)], key)
    assert "finite" in line
    assert not out.exists()


def test_inf_is_accepted_only_where_it_means_off_or_never(tmp_path: Path, capsys) -> None:
    argv = ["config", "--set", "plant.safety.voltage_limit=.inf", "--set"]
    assert main([*argv, "plant.scenario.leak_start=.inf", "--set", "plant.inject.at=.inf"]) == 0
    assert "leak_start: .inf" in capsys.readouterr().out
    _fails_naming(capsys, ["config", "--set", "plant.safety.command_timeout=.inf"], "timeout")


def test_an_integer_beyond_64_bits_is_refused(capsys) -> None:
    _fails_naming(capsys, ["config", "--set", f"plant.ros.start_ns={2**64}"], "start_ns", "64-bit")


def test_a_run_longer_than_memory_holds_is_refused_with_the_limit(tmp_path: Path, capsys) -> None:
    out = tmp_path / "x"
    argv = ["simulate", "--quiet", "--duration", "1e12", "--set", "run.miss_rate=0.01",
            "--out", str(out)]  # fmt: skip
    line = _fails_naming(capsys, argv, "run.duration", "plant.period", "byte per tick")
    assert "at most" in line and "GiB available" in line
    assert not out.exists()
    # the noise generator's samples count too
    argv = ["simulate", *QUICK, "--set", "plant.noise.sample_time=1e-300", "--out", str(out)]
    _fails_naming(capsys, argv, "plant.noise.sample_time")


@pytest.mark.parametrize(
    ("content", "names"),
    [
        (b"t,u\n0,0\n0.1,1,2\n0.2,0\n", ["row 2", "line 3", "3 fields"]),
        (b"t,u\n0,0\n0.1,1e30\n", ["row 2", "1e+30 V", "plant.limits.angle"]),
        (b"t,u\n0,0\n0.1,nan\n", ["row 2", "finite"]),
        (b"t,u\n0,1\n0.1,abc\n", ["row 2", "finite"]),
        (b"t,u\n", ["no data rows"]),
        (bytes(range(256)) * 8, ["binary"]),
        (b"\x89PNG\r\n\x1a\n\0\0\0\rIHDR", ["binary"]),
    ],
)
def test_a_bad_voltage_profile_is_refused_with_file_and_row(tmp_path: Path, capsys, content, names):
    csv = tmp_path / "u.csv"
    csv.write_bytes(content)
    out = tmp_path / "x"
    argv = ["simulate", *QUICK, "--voltage-profile", str(csv), "--out", str(out)]
    _fails_naming(capsys, argv, str(csv), *names)
    assert not out.exists()


def test_a_voltage_profile_with_header_comments_and_blank_lines_is_read(tmp_path: Path) -> None:
    csv = tmp_path / "u.csv"
    csv.write_text("# identification run\nt, u\n\n0, 0\n0.02, 5  # step\n")
    argv = ["simulate", *QUICK, "--voltage-profile", str(csv), "--out", str(tmp_path / "o")]
    assert main(argv) == 0


@pytest.mark.parametrize(
    ("content", "names"),
    [
        (bytes(range(256)) * 8, ["UTF-8"]),
        (b"ros__parameters: 5\n", ["unknown section 'ros__parameters'"]),
        (b"plant:\n  ros__parameters: 5\n", ["plant.ros__parameters must map"]),
        (b"plant:\n  ros__parameters: [1, 2]\n", ["plant.ros__parameters must map"]),
        (b"plant: 5\n", ["'plant' must map"]),
        (b"- 1\n- 2\n", ["top level"]),
        (b"plant: {ros__parameters: {noise: 5}}\n", ["plant.noise"]),
        (b"a: &x {ros__parameters: *x}\n", ["unknown section 'a'"]),
        (b"plant: &x {ros__parameters: {n: *x}}\n", ["plant"]),
        (b"plant: {ros__parameters: {period: [}\n", ["not valid YAML"]),
    ],
)
def test_a_bad_parameter_file_is_refused_naming_the_file(tmp_path: Path, capsys, content, names):
    path = tmp_path / "p.yaml"
    path.write_bytes(content)
    out = tmp_path / "x"
    _fails_naming(capsys, ["simulate", *QUICK, "--params", str(path), "--out", str(out)], str(path))
    assert not out.exists()


def test_out_naming_an_existing_file_is_refused(tmp_path: Path, capsys) -> None:
    target = tmp_path / "taken"
    target.write_text("keep me\n")
    _fails_naming(
        capsys, ["simulate", *QUICK, "--out", str(target)], str(target), "not a directory"
    )
    assert target.read_text() == "keep me\n"
    inside = target / "run"
    _fails_naming(capsys, ["simulate", *QUICK, "--out", str(inside)], str(inside))


def test_out_that_cannot_be_created_is_refused(capsys) -> None:
    _fails_naming(capsys, ["simulate", *QUICK, "--out", "/proc/ehs-out"], "/proc/ehs-out")


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only directories")
def test_out_in_a_read_only_directory_is_refused(tmp_path: Path, capsys) -> None:
    locked = tmp_path / "locked"
    locked.mkdir(mode=0o555)
    _fails_naming(capsys, ["simulate", *QUICK, "--out", str(locked / "x")], str(locked / "x"))


def test_out_on_a_read_only_filesystem_is_refused(tmpfs, capsys) -> None:  # noqa: ANN001
    mnt = tmpfs("ro", "size=1m,ro")
    line = _fails_naming(capsys, ["simulate", *QUICK, "--out", str(mnt / "x")], str(mnt / "x"))
    assert "Read-only" in line


@pytest.mark.parametrize(
    "args",
    [
        ["--set", "controller.pid.kp=1e400"],
        ["--set", "run.duration=.inf"],
        ["--duration", "1e12", "--set", "run.miss_rate=0.01"],
        ["--params", "/dev/urandom-is-not-a-file/p.yaml"],
    ],
)
def test_the_installed_command_prints_one_line_and_no_traceback(tmp_path: Path, args) -> None:
    out = tmp_path / "x"
    done = subprocess.run(
        [str(EHS), "simulate", *QUICK, *args, "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 2, done.stderr
    assert "Traceback" not in done.stderr
    assert done.stderr.startswith("ehs: error: ") and done.stderr.count("\n") == 1
