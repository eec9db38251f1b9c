"""The folder layout is the architecture: floors of subpackages, imports only down or across.

``ehs_control`` (the controller, which never depends on the simulator):

- floor 0: ``core`` (pure: laws, observers, model, parameters; no rclpy)
- floor 1: ``ros`` (the topic contract, wire codecs, bags, request auth)
- floor 2: ``driver``, ``executive`` (the driver interface and plugins, the in-process loop)
- floor 3: ``nodes`` (the ROS nodes)

``ehs_sim`` (the simulated side; it may import any of ``ehs_control``):

- floor 0: ``core``, ``data`` (plant integrator, engine, metrics, verdicts, the paper's tables;
  no rclpy)
- floor 1: ``output`` (run writers and plots, used by the log tools and identification)
- floor 2: ``drivers``, ``log``, ``identify``
- floor 3: ``nodes``, ``stack``, ``studies``, ``report`` (the plant and recorder nodes, the ROS 2
  stack run from Python, batches of offline runs, the reproduction's report and figures)
- floor 4: ``faults`` (the fault suite drives the stack)
- floor 5: ``cli`` (the ``ehs`` command)

A module imports modules of its own floor or of floors below, never above; and no two modules
import each other, directly or around a circle (every import counts, also those inside
functions). The imports are read from the source with :mod:`ast`.

No function is longer than :data:`MAX_FUNCTION_LINES` but those :data:`LONG_FUNCTIONS` names.
"""

from __future__ import annotations

import ast
from collections.abc import Iterable
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("ehs_control", "ehs_sim")

#: Floor of each subpackage (the second component of a module's dotted name).
FLOORS = {
    "ehs_control": {"core": 0, "ros": 1, "driver": 2, "executive": 2, "nodes": 3},
    "ehs_sim": {
        "core": 0,
        "data": 0,
        "output": 1,
        "drivers": 2,
        "log": 2,
        "identify": 2,
        "nodes": 3,
        "stack": 3,
        "studies": 3,
        "report": 3,
        "faults": 4,
        "cli": 5,
    },
}


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _sources(package: str) -> dict[str, Path]:
    return {_module_name(p): p for p in (ROOT / package).rglob("*.py")}


def _resolve(name: str, modules: Iterable[str]) -> str | None:
    """The longest module of ours that ``name`` (a dotted import target) names or lies in."""
    known = set(modules)
    parts = name.split(".")
    for n in range(len(parts), 0, -1):
        candidate = ".".join(parts[:n])
        if candidate in known:
            return candidate
    return None


def import_graph(packages: Iterable[str] = PACKAGES) -> dict[str, set[str]]:
    """Module -> the modules of ``packages`` it imports (``from a import b`` counts ``a.b`` when
    that is a module). A package's ``__init__`` is not counted as imported by its modules."""
    sources = {m: p for pkg in packages for m, p in _sources(pkg).items()}
    graph: dict[str, set[str]] = {}
    for module, path in sources.items():
        targets: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
                names = [f"{node.module}.{a.name}" for a in node.names]
            else:
                continue
            for name in names:
                target = _resolve(name, sources)
                if target is not None and target != module:
                    targets.add(target)
        graph[module] = targets
    return graph


def strongly_connected(graph: dict[str, set[str]]) -> list[list[str]]:
    """Tarjan's strongly connected components with more than one module (the import cycles)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    cycles: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                cycles.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return cycles


def floor_of(module: str) -> int | None:
    """The floor of ``module`` (None: not on a floor, e.g. a package's own ``__init__``)."""
    package, _, rest = module.partition(".")
    return FLOORS[package].get(rest.split(".")[0]) if rest else None


def _top_imports(package: str) -> dict[str, set[str]]:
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
    offenders = [p for p, names in _top_imports("ehs_control").items() if "ehs_sim" in names]
    assert offenders == []


def test_cores_are_free_of_rclpy() -> None:
    for pkg in ("ehs_control/core", "ehs_sim/core"):
        offenders = [p for p, names in _top_imports(pkg).items() if "rclpy" in names]
        assert offenders == [], pkg


def test_every_subpackage_has_a_floor() -> None:
    for package in PACKAGES:
        subpackages = {p.name for p in (ROOT / package).iterdir() if (p / "__init__.py").exists()}
        modules = {p.stem for p in (ROOT / package).glob("*.py") if p.stem != "__init__"}
        assert subpackages | modules <= set(FLOORS[package]), package


def test_imports_go_down_or_across_floors_never_up() -> None:
    graph = import_graph()
    upward = []
    for module, targets in graph.items():
        here = floor_of(module)
        for target in targets:
            if module.split(".")[0] != target.split(".")[0]:
                continue  # ehs_sim on ehs_control: any floor (the reverse is refused above)
            there = floor_of(target)
            if here is not None and there is not None and there > here:
                upward.append(f"{module} (floor {here}) imports {target} (floor {there})")
    assert upward == []


def test_no_import_cycles() -> None:
    assert strongly_connected(import_graph()) == []


def test_the_cycle_finder_finds_a_cycle() -> None:
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert strongly_connected(graph) == [["a", "b", "c"]]


#: A function body longer than this many lines (signature and docstring included) is split.
MAX_FUNCTION_LINES = 80

#: Functions allowed beyond :data:`MAX_FUNCTION_LINES`, by module and qualified name: compiled
#: kernels (one numba function is one compiled loop; splitting costs a call per tick), and the
#: functions being split on other branches.
LONG_FUNCTIONS = {
    ("ehs_sim.core.engine", "run_ticks"): "compiled kernel: the engine's tick loop",
    ("ehs_control.core.laws", "_observer_bsmc"): "compiled kernel: one observer update",
    ("ehs_control.core.laws", "_advance_observers"): "compiled kernel: the observers' step",
}


def function_lengths(packages: Iterable[str] = PACKAGES) -> dict[tuple[str, str], int]:
    """(module, qualified name) -> lines of every function and method, nested ones too."""
    lengths: dict[tuple[str, str], int] = {}
    for package in packages:
        for module, path in _sources(package).items():

            def visit(node: ast.AST, prefix: str, module: str = module) -> None:
                for child in ast.iter_child_nodes(node):
                    if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)):
                        name = prefix + child.name
                        lengths[(module, name)] = child.end_lineno - child.lineno + 1
                        visit(child, name + ".")
                    elif isinstance(child, ast.ClassDef):
                        visit(child, prefix + child.name + ".")

            visit(ast.parse(path.read_text()), "")
    return lengths


def test_no_function_is_longer_than_80_lines_but_the_allowed() -> None:
    lengths = function_lengths()
    too_long = {
        f"{m}.{n}: {k} lines"
        for (m, n), k in lengths.items()
        if k > MAX_FUNCTION_LINES and (m, n) not in LONG_FUNCTIONS
    }
    assert too_long == set()


def test_every_allowed_long_function_exists_and_is_long() -> None:
    """An allowance outlives its reason once the function is split (or gone): drop it then."""
    lengths = function_lengths()
    stale = {f"{m}.{n}" for m, n in LONG_FUNCTIONS if lengths.get((m, n), 0) <= MAX_FUNCTION_LINES}
    assert stale == set()
