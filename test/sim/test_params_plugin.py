"""A third party's driver section, registered through ``register_section`` and named in the
entry-point group, is validated, written and loaded exactly as the canopen402 driver's."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

EHS = Path(sys.prefix) / "bin" / "ehs"


@pytest.fixture
def plugin_env(acme_pump: Path) -> dict[str, str]:
    """An environment whose Python finds the ``acme_pump`` distribution (test/conftest.py)."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(acme_pump), env.get("PYTHONPATH")]))
    return env


def _ehs(env: dict[str, str] | None, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [str(EHS), "config", *args], capture_output=True, text=True, env=env, timeout=120
    )


def _blocks(text: str) -> dict[str, list[str]]:
    """``{section: its lines}`` of a parameter file (trailing comments dropped)."""
    out: dict[str, list[str]] = {}
    for line in text.splitlines():
        if line.startswith("#"):
            continue
        if not line.startswith(" "):
            out[line.rstrip(":")] = []
        else:
            out[next(reversed(out))].append(line)
    return out


def _subtree(lines: list[str], group: str) -> list[str]:
    """The lines of ``group:`` (4 spaces in) and everything nested under it."""
    start = lines.index(f"    {group}:")
    end = next((i for i in range(start + 1, len(lines)) if not lines[i].startswith("      ")), None)
    return lines[start:end]


def test_the_section_is_written_like_canopens(plugin_env: dict[str, str]) -> None:
    plain, with_plugin = _ehs(None), _ehs(plugin_env)
    assert plain.returncode == 0 and with_plugin.returncode == 0, with_plugin.stderr
    blocks = _blocks(with_plugin.stdout)
    # after the stack's own sections, listed with the drivers' by name
    assert list(blocks) == [
        "plant",
        "controller",
        "trajectory",
        "run",
        "recorder",
        "acme",
        "canopen",
    ]
    acme, canopen = blocks["acme"], blocks["canopen"]
    assert acme[0] == "  ros__parameters:"
    assert _subtree(acme, "safety") == _subtree(canopen, "safety")
    assert _subtree(acme, "auth") == _subtree(canopen, "auth")
    gain = next(line for line in acme if line.startswith("    gain:"))
    assert gain.split("#")[0].strip() == "gain: 2.0"
    assert gain.split("#")[1].strip() == "acme drive gain [1/V] [0, 10]"
    # nothing else moves
    del blocks["acme"]
    assert blocks == _blocks(plain.stdout)


def test_a_parameter_file_sets_it_like_canopens(plugin_env: dict[str, str], tmp_path: Path) -> None:
    path = tmp_path / "pump.yaml"
    path.write_text(
        "acme:\n  ros__parameters:\n    gain: 3.5\n    safety: {voltage_limit: 48.0}\n"
        "canopen:\n  ros__parameters:\n    node_id: 9\n    safety: {voltage_limit: 48.0}\n"
    )
    out = _ehs(plugin_env, "--params", str(path))
    assert out.returncode == 0, out.stderr
    blocks = _blocks(out.stdout)
    assert any(line.split("#")[0].strip() == "gain: 3.5" for line in blocks["acme"])
    assert any(line.split("#")[0].strip() == "node_id: 9" for line in blocks["canopen"])
    assert _subtree(blocks["acme"], "safety") == _subtree(blocks["canopen"], "safety")
    assert any("voltage_limit: 48.0 " in line for line in blocks["acme"])
    # the written file reads back to itself
    again = tmp_path / "again.yaml"
    again.write_text(out.stdout)
    assert _ehs(plugin_env, "--params", str(again)).stdout == out.stdout


@pytest.mark.parametrize("section", ["acme", "canopen"])
@pytest.mark.parametrize(
    ("body", "names"),
    [
        ("bogus: 1", ["unknown parameter", ".bogus'"]),
        ("safety: {voltage_limit: -1.0}", [".safety.voltage_limit = -1", "outside"]),
        ("safety: {command_timeout: .nan}", [".safety.command_timeout must be finite"]),
    ],
)
def test_a_bad_key_or_value_is_refused_naming_it(
    plugin_env: dict[str, str], tmp_path: Path, section: str, body: str, names: list[str]
) -> None:
    path = tmp_path / "bad.yaml"
    path.write_text(f"{section}:\n  ros__parameters:\n    {body}\n")
    out = _ehs(plugin_env, "--params", str(path))
    assert out.returncode == 2
    assert "Traceback" not in out.stderr
    for name in names:
        assert name in out.stderr, out.stderr
    assert f"{section}." in out.stderr


def test_its_own_bound_is_refused_naming_it(plugin_env: dict[str, str]) -> None:
    out = _ehs(plugin_env, "--set", "acme.gain=11")
    assert out.returncode == 2
    assert "acme.gain = 11 is outside the allowed range [0, 10]" in out.stderr


def test_without_the_distribution_the_section_is_unknown() -> None:
    out = _ehs(None, "--set", "acme.gain=1")
    assert out.returncode == 2
    assert "unknown section 'acme'" in out.stderr and "canopen" in out.stderr
