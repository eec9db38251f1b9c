"""The folder layout is the architecture: the controller never depends on the simulator."""

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _imports(package: str) -> dict[str, set[str]]:
    found = {}
    for path in (ROOT / package).rglob("*.py"):
        names = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                names |= {a.name.split(".")[0] for a in node.names}
            elif isinstance(node, ast.ImportFrom) and node.module:
                names.add(node.module.split(".")[0])
        found[str(path.relative_to(ROOT))] = names
    return found


def test_ehs_control_never_imports_ehs_sim() -> None:
    offenders = [p for p, names in _imports("ehs_control").items() if "ehs_sim" in names]
    assert offenders == []


def test_cores_are_free_of_rclpy() -> None:
    for pkg in ("ehs_control/core", "ehs_sim/core"):
        offenders = [p for p, names in _imports(pkg).items() if "rclpy" in names]
        assert offenders == [], pkg
