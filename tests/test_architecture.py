"""The house's floors, read from the code's own imports (every ``import`` in every file, at any
depth, including those inside functions).

core (artpark_core) → protocol (artpark_protocol) → processes (modules, coordinator, recorder)
→ application (artpark_swarm). A package imports only packages below it; no two files import
each other, directly or round a longer cycle; the core stays pure.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FLOORS = {"artpark_core": 0, "artpark_protocol": 1, "modules": 2, "coordinator": 2,
          "recorder": 2, "artpark_swarm": 3}
"""Each top-level package and its floor: imports may only go to a lower floor or stay inside
the package (the three processes share a floor and do not import one another)."""
CORE_FORBIDDEN = {"pydantic", "zenoh", "rerun", "yaml", "json", "socket", "subprocess",
                  "pathlib", "os", "io", "shutil", "pickle", "urllib", "http", "sqlite3"}
"""What the pure core may not import: validation, transport, recording, files and network."""
CORE_FORBIDDEN_CALLS = {"open", "read_text", "write_text", "read_bytes", "write_bytes", "savetxt",
                        "loadtxt", "save", "load", "savez", "fromfile", "tofile"}


def source_files() -> dict[str, Path]:
    """Module name → file, for every file of the project's packages."""
    out = {}
    for pkg in FLOORS:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            rel = path.relative_to(ROOT).with_suffix("")
            parts = list(rel.parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = path
    return out


FILES = source_files()


def imports_of(path: Path) -> set[str]:
    """Every module name ``path`` imports (absolute; relative imports resolved)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            assert node.level == 0, f"{path}: relative import"
            assert node.module is not None
            names.add(node.module)
            # ``from pkg import mod`` imports the module pkg.mod when it is one
            names.update(f"{node.module}.{a.name}" for a in node.names
                         if f"{node.module}.{a.name}" in FILES)
    return names


def project_edges() -> dict[str, set[str]]:
    """File → the project files it imports."""
    return {m: {n for n in imports_of(p) if n in FILES and n != m} for m, p in FILES.items()}


EDGES = project_edges()


def test_the_import_graph_reads_the_same_as_the_tree():
    assert len(FILES) > 40 and sum(len(v) for v in EDGES.values()) > 100


def test_no_cycle_between_files():
    # Tarjan's strongly connected components: any component of two or more files is a cycle
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    cycles: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in EDGES[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                cycles.append(sorted(comp))

    for v in FILES:
        if v not in index:
            visit(v)
    assert not cycles


@pytest.mark.parametrize("module", sorted(FILES))
def test_imports_go_down_the_floors(module):
    pkg = module.split(".")[0]
    for target in EDGES[module]:
        other = target.split(".")[0]
        if other == pkg:
            continue
        assert FLOORS[other] < FLOORS[pkg], f"{module} imports {target} (floor {FLOORS[other]})"


@pytest.mark.parametrize("module", sorted(m for m in FILES if m.startswith("artpark_core")))
def test_the_core_is_pure(module):
    path = FILES[module]
    roots = {n.split(".")[0] for n in imports_of(path)}
    assert not roots & CORE_FORBIDDEN, f"{module} imports {sorted(roots & CORE_FORBIDDEN)}"
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Call):
            f = node.func
            name = f.id if isinstance(f, ast.Name) else f.attr if isinstance(f, ast.Attribute) \
                else None
            assert name not in CORE_FORBIDDEN_CALLS, f"{module}:{node.lineno} calls {name}()"


def test_the_protocol_knows_no_process():
    for module, targets in EDGES.items():
        if module.startswith("artpark_protocol"):
            assert all(t.split(".")[0] in ("artpark_core", "artpark_protocol") for t in targets)


def test_a_modules_robot_side_never_sees_the_truth():
    # the robot side knows its sensors' readings, not the world side, the plant or the check
    # of a dock on the truth
    for side in ("modules.robot", "modules.sensors"):
        for target in EDGES[side]:
            assert target not in ("modules.world", "artpark_core.plant", "artpark_core.dock")
    assert "modules.sensors" in EDGES["modules.robot"]
    # nor does its decision that it has arrived (the latch decides on the truth, world side)
    assert "artpark_core.arrival" in EDGES["modules.robot"]
    assert not set(EDGES["artpark_core.arrival"]) & {"artpark_core.dock", "artpark_core.plant",
                                                     "artpark_core.kinematics"}


def loaded_after(code: str, roots: tuple[str, ...]) -> list[str]:
    """The modules under ``roots`` that a fresh interpreter has loaded after running ``code``."""
    probe = (f"{code}; import sys; print(' '.join(sorted(m for m in sys.modules "
             f"if m.split('.')[0] in {roots!r})))")
    return subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                          timeout=60, cwd=ROOT, check=True).stdout.split()


def test_a_coordinator_loads_scipy_only_to_plan():
    # a restarted coordinator takes the plan over and does not plan: scipy.optimize (0.4 s to
    # load here) is loaded by the first plan (measured, a coordinator killed mid-run on
    # configs/3mod.yaml: the run resumed after 2.03-2.37 s with it loaded at start, 1.43-1.77 s
    # without)
    assert loaded_after("import coordinator.process", ("scipy",)) == []
    assert "scipy.optimize" in loaded_after(
        "import numpy as np; from coordinator.assembly import least_travel; "
        "least_travel(['a', 'b'], {'a': np.zeros(3), 'b': np.ones(3)}, np.zeros((2, 3)))",
        ("scipy",))


def test_the_launcher_loads_no_process_before_it_starts_them():
    # `up` starts the processes; importing one (the coordinator pulls scipy.optimize in for its
    # plan, the recorder rerun) cost every run half a second of the launcher's before anything
    # started (measured: its start-up 1.03-1.37 s of CPU with the coordinator's import, 0.74-0.87
    # without)
    assert loaded_after("import artpark_swarm.cli as c; c.build_parser(); import artpark_swarm.up",
                        ("coordinator", "modules", "scipy", "rerun", "matplotlib")) == []
