"""The package's layout: imports point one way (no cycle between modules, no room importing
a room above it), and `import formation_mj` registers the environment ids."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import formation_mj

PACKAGE_DIR = Path(formation_mj.__file__).resolve().parent
# Rooms from the bottom up: a module may import its own room and the rooms below it only.
# `benchmarl` (the tasks in BenchMARL/TorchRL, an optional extra) sits beside `rl`, above the envs it
# wraps and the policy files it may write, below the studies that may load its policies.
ROOMS = ["errors", "versions", "processes", "resources", "validation", "maths", "physics", "media", "control",
         "pipeline", "envs", "rl", "benchmarl", "studies", "cli"]


def _module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE_DIR.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports() -> dict[str, set[str]]:
    """module -> the package modules it imports (at module level or inside functions)."""
    modules = {_module_name(p): p for p in PACKAGE_DIR.rglob("*.py")}
    graph: dict[str, set[str]] = {}
    for name, path in modules.items():
        found: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                targets = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
            elif isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            else:
                continue
            found.update(t for t in targets if t in modules and t != name)
        graph[name] = found
    return graph


def _room(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "__init__"


def test_no_import_cycle():
    graph = _imports()
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node: str) -> None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph[node]):
            # a package's __init__ importing its own submodules is how packages export
            if nxt.startswith(node + ".") and node.count(".") < nxt.count("."):
                continue
            if state.get(nxt) == 1:
                cycle = stack[stack.index(nxt):] + [nxt]
                raise AssertionError("import cycle: " + " -> ".join(cycle))
            if nxt not in state:
                visit(nxt)
        stack.pop()
        state[node] = 2

    for node in sorted(graph):
        if node not in state:
            visit(node)
    assert len(graph) > 30  # the walk saw the package


def test_rooms_import_downward_only():
    graph = _imports()
    upward = []
    for module, targets in graph.items():
        room = _room(module)
        if room in ("__init__", "__main__"):
            continue
        for target in targets:
            other = _room(target)
            if other == "__init__":
                continue
            if ROOMS.index(other) > ROOMS.index(room):
                upward.append(f"{module} imports {target}")
    assert not upward, "\n".join(sorted(upward))


def test_every_module_is_in_a_room():
    rooms = {_room(m) for m in _imports()} - {"__init__", "__main__"}
    assert rooms <= set(ROOMS), rooms - set(ROOMS)


def test_controllers_and_formation_import_no_backend():
    graph = _imports()
    backends = {"formation_mj.physics.mujoco_backend", "formation_mj.physics.kinematic_backend",
                "formation_mj.physics.scene", "formation_mj.physics.render", "formation_mj.media.video"}
    offenders = [f"{m} -> {t}" for m, ts in graph.items() if m.startswith("formation_mj.control")
                 for t in ts & backends]
    assert not offenders, offenders


def test_import_registers_the_environment_ids():
    code = ("import gymnasium, formation_mj, sys\n"
            "from pettingzoo.env_registry.registration import _get_registry\n"
            "assert 'formation_mj/Tracking-v0' in gymnasium.registry\n"
            "assert 'formation_mj/Transport-v0' in _get_registry('parallel')\n"
            "assert 'mujoco' not in sys.modules, 'importing the package must not load MuJoCo'\n")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)
