"""package.xml declares every dependency the packages import (issue 26): under a rosdep key, or,
where no key exists, in a comment ``pip: NAME``; and it is installed (``share/ehs_stack``)."""

from __future__ import annotations

import ast
import re
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import ehs_control
import ehs_sim

ROOT = Path(__file__).resolve().parents[2]

#: the imported top-level module -> its rosdep key, or "pip: NAME" where rosdep has none.
#: Keys verified against ros/rosdistro's lists as quoted in the design notes: python3-numba,
#: python3-scipy, python3-matplotlib, python3-tqdm, canopen-pip; the ROS package keys are the
#: packages' own names; python3-numpy, python3-yaml, python3-can, python3-pandas and
#: python3-pytest were in package.xml before (not verified here: no rosdistro index offline).
DECLARED_AS = {
    "rclpy": "rclpy", "ament_index_python": "ament_index_python",
    "rcl_interfaces": "rcl_interfaces", "builtin_interfaces": "builtin_interfaces",
    "std_msgs": "std_msgs", "sensor_msgs": "sensor_msgs", "trajectory_msgs": "trajectory_msgs",
    "diagnostic_msgs": "diagnostic_msgs", "std_srvs": "std_srvs", "rosgraph_msgs": "rosgraph_msgs",
    "launch": "launch", "launch_ros": "launch_ros",
    "numpy": "python3-numpy", "numba": "python3-numba", "yaml": "python3-yaml",
    "matplotlib": "python3-matplotlib", "tqdm": "python3-tqdm", "can": "python3-can",
    "canopen": "canopen-pip", "pandas": "python3-pandas", "pytest": "python3-pytest",
    "scipy": "python3-scipy",
    "mcap": "pip: mcap", "zstandard": "pip: zstandard", "can_remote": "pip: python-can-remote",
    "pyarrow": "pip: pyarrow", "foxglove": "pip: foxglove-sdk", "optuna": "pip: optuna",
    "distributed": "pip: distributed",
}  # fmt: skip
#: what rosdep does not resolve: the old spelling of canopen's key
NOT_KEYS = {"python3-canopen-pip"}


def _imports(files: list[Path]) -> dict[str, str]:
    """Third-party top-level modules imported anywhere in ``files`` -> a file importing it."""
    out: dict[str, str] = {}
    own = {"ehs_control", "ehs_sim", "__future__"}
    for path in files:
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            else:
                continue
            for top in {n.split(".")[0] for n in names} - own:
                if top not in sys.stdlib_module_names:
                    out.setdefault(top, str(path))
    return out


def _declared(text: str) -> tuple[set[str], set[str]]:
    """(the rosdep keys of every *depend element, the NAMEs of the ``pip: NAME`` comments)."""
    root = ET.fromstring(text)
    keys = {e.text.strip() for e in root if e.tag.endswith("depend") and e.text}
    pips = set(re.findall(r"pip: ([A-Za-z0-9_.-]+)", text))
    return keys, pips


def test_every_import_is_declared_under_a_rosdep_key_or_a_pip_comment() -> None:
    files = [p for pkg in (ehs_control, ehs_sim) for p in Path(pkg.__file__).parent.rglob("*.py")]
    files += sorted((ROOT / "launch").glob("*.py"))
    imported = _imports(files)
    assert {"numpy", "numba", "rclpy", "mcap", "canopen"} <= imported.keys()  # the scan works
    unknown = {m: f for m, f in imported.items() if m not in DECLARED_AS}
    assert not unknown, (
        f"imports with no entry in DECLARED_AS (add it and to package.xml): {unknown}"
    )
    keys, pips = _declared((ROOT / "package.xml").read_text())
    missing = []
    for module in imported:
        want = DECLARED_AS[module]
        found = want[5:] in pips if want.startswith("pip: ") else want in keys
        if not found:
            missing.append(f"{module} ({want})")
    assert not missing, f"imported but not declared in package.xml: {missing}"
    assert not keys & NOT_KEYS, keys & NOT_KEYS
    assert keys <= {k for k in DECLARED_AS.values() if not k.startswith("pip: ")} | {"launch_xml"}


def test_package_xml_is_installed() -> None:
    share = Path(sys.prefix) / "share"
    for pkg in ("ehs_stack", "ehs_control", "ehs_sim"):
        installed = share / pkg / "package.xml"
        assert installed.read_text() == (ROOT / "package.xml").read_text(), installed
