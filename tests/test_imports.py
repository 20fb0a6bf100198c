"""The import graph of the house (STYLE.md's rooms): controller/ at the bottom imports no other
room and neither MuJoCo nor pyserial; twin/ and hardware/ import controller/ and never each
other, but for the emulator, which drives a SimRig from the far side of a serial line; scripts/
may import every room, and no room imports scripts/. No module imports itself back, however
long the circle (imports inside functions included: they run too)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from tests.common import ROOT

ROOMS = ("controller", "twin", "hardware", "scripts")
#: What each room may import of the project's rooms and of the outside libraries named here.
MAY = {
    "controller": set(),
    "twin": {"controller"},
    "hardware": {"controller"},
    "scripts": {"controller", "twin", "hardware", "scripts"},
}
NEVER = {
    "controller": {"mujoco", "dm_control", "serial", "meshcat"},
    "twin": {"serial"},
    "hardware": {"dm_control", "meshcat"},
}
#: The one exception: the emulator (and only it) drives the twin.
EMULATOR = "hardware.emulator"
#: Script modules import each other by their bare names (scripts/ is on their path).
SCRIPT_NAMES = {p.stem for p in (ROOT / "scripts").glob("*.py")}


def _module(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path) -> set[str]:
    """Every module name ``path`` imports, at its top or inside a function."""
    out = set()
    package = _module(path).rsplit(".", 1)[0] if path.name != "__init__.py" else _module(path)
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:  # relative: from the package
                up = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*up, base] if base else up)
            out.add(base)
            out.update(f"{base}.{alias.name}" for alias in node.names)
    if not _module(path).startswith("scripts."):
        return out
    return {f"scripts.{m}" if m.split(".")[0] in SCRIPT_NAMES else m for m in out}


def _graph() -> tuple[dict[str, set[str]], dict[str, set[str]]]:
    files = [p for room in ROOMS for p in (ROOT / room).rglob("*.py")]
    modules = {_module(p): p for p in files}
    graph = {}
    for name, path in modules.items():
        graph[name] = {m for m in _imports(path) if m in modules and m != name}
    return graph, {name: _imports(path) for name, path in modules.items()}


GRAPH, RAW = _graph()


@pytest.mark.parametrize("room", [r for r in ROOMS if r != "scripts"])
def test_each_room_imports_only_the_rooms_below_it(room):
    wrong = []
    for name, imported in RAW.items():
        if name.split(".")[0] != room:
            continue
        for target in imported:
            top = target.split(".")[0]
            if top in ROOMS and top != room and top not in MAY[room]:
                if not (name.startswith(EMULATOR) and top == "twin"):
                    wrong.append(f"{name} imports {target}")
            if top in NEVER.get(room, ()):
                wrong.append(f"{name} imports {target}")
    assert not wrong, wrong
    assert any(n.split(".")[0] == room for n in RAW), room  # the room was read


def test_the_emulator_is_the_only_hardware_that_drives_the_twin():
    driving = sorted(
        n
        for n, imported in RAW.items()
        if n.startswith("hardware") and any(t.split(".")[0] == "twin" for t in imported)
    )
    assert driving and all(n.startswith(EMULATOR) for n in driving), driving


def test_no_module_imports_itself_back():
    """Depth-first search for a circle in the module graph (package __init__ included)."""
    state: dict[str, int] = {}
    circle: list[str] = []

    def visit(name: str, path: list[str]) -> bool:
        state[name] = 1
        for target in sorted(GRAPH[name]):
            if state.get(target) == 1:
                circle.extend(path[path.index(target) :] + [target] if target in path else [])
                return True
            if state.get(target) is None and visit(target, [*path, target]):
                return True
        state[name] = 2
        return False

    for name in sorted(GRAPH):
        if state.get(name) is None and visit(name, [name]):
            break
    assert not circle, " -> ".join(circle)
    assert len(GRAPH) > 60  # the whole house was read
