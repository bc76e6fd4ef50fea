"""The layout's rules (docs/architecture.md): no import circle, the rooms' layering, no
private name imported across modules, files of a readable size."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from tests.paths import REPO

PACKAGES = ("bench", "plant_emulator", "drivers", "controllers")
#: The foundation every room may import: the one exception root, units, the parameter
#: schema (the one upward arrow of the layout: the lower rooms into bench's foundation).
FOUNDATION = ("bench", "bench.errors", "bench.units", "bench.schema")
#: Which top-level packages a package may import, besides itself and the foundation.
ALLOWED = {
    "plant_emulator": set(),
    "drivers": set(),
    "controllers": {"plant_emulator"},
    "bench": {"plant_emulator", "drivers", "controllers"},
}
#: Files allowed past ~600 lines, and why.
LONG_FILES = {
    "bench/recording/recorder.py": "one class whose per-topic encoders are its hot path",
    "bench/session/orchestrator.py": "one steppable class: set-up, poll, side channel, end",
}
MAX_LINES = 600


def _modules() -> dict[str, Path]:
    out = {}
    for package in PACKAGES:
        for path in (REPO / package).rglob("*.py"):
            parts = path.relative_to(REPO).with_suffix("").parts
            name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
            out[name] = path
    return out


MODULES = _modules()


def _imports(path: Path) -> list[tuple[str, list[str]]]:
    """(module, names) of every absolute import of a project module in ``path``."""
    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            if node.module.split(".")[0] in PACKAGES:
                out.append((node.module, [a.name for a in node.names]))
        elif isinstance(node, ast.Import):
            out += [(a.name, []) for a in node.names if a.name.split(".")[0] in PACKAGES]
    return out


def _graph() -> dict[str, set[str]]:
    graph: dict[str, set[str]] = {}
    for name, path in MODULES.items():
        deps = set()
        for module, names in _imports(path):
            targets = [f"{module}.{n}" for n in names if f"{module}.{n}" in MODULES]
            deps.update(targets or ([module] if module in MODULES else []))
        deps.discard(name)
        graph[name] = deps
    return graph


def test_no_import_circle():
    graph = _graph()
    state: dict[str, int] = {}
    cycles = []

    def visit(node: str, stack: list[str]) -> None:
        state[node] = 1
        stack.append(node)
        for dep in sorted(graph.get(node, ())):
            if state.get(dep) == 1:
                cycles.append(" -> ".join([*stack[stack.index(dep) :], dep]))
            elif dep not in state:
                visit(dep, stack)
        stack.pop()
        state[node] = 2

    for node in sorted(graph):
        if node not in state:
            visit(node, [])
    assert not cycles, "\n".join(cycles)


def test_rooms_import_only_downwards():
    wrong = []
    for name, deps in _graph().items():
        room = name.split(".")[0]
        for dep in deps:
            other = dep.split(".")[0]
            if other == room or dep in FOUNDATION or other in ALLOWED[room]:
                continue
            wrong.append(f"{name} -> {dep}")
    assert not wrong, "\n".join(sorted(wrong))


def test_no_private_name_is_imported_across_modules():
    wrong = [
        f"{path.relative_to(REPO)}: from {module} import {n}"
        for path in MODULES.values()
        for module, names in _imports(path)
        for n in names
        if n.startswith("_") and not n.startswith("__")
    ]
    assert not wrong, "\n".join(wrong)


@pytest.mark.parametrize("name", sorted(MODULES))
def test_files_stay_readable(name):
    path = MODULES[name]
    rel = path.relative_to(REPO).as_posix()
    lines = len(path.read_text().splitlines())
    if rel in LONG_FILES:
        assert lines > MAX_LINES, f"{rel} is back under {MAX_LINES} lines: drop it from LONG_FILES"
        return
    assert lines <= MAX_LINES, f"{rel}: {lines} lines (split it, or say why in LONG_FILES)"


def _room_rows() -> dict[str, str]:
    """docs/architecture.md's rooms table: room folder → what its row names."""
    rows = {}
    for line in (REPO / "docs" / "architecture.md").read_text().splitlines():
        cells = [c.strip() for c in line.split("|")]
        room = cells[1] if len(cells) > 3 else ""
        if room == "`bench/` (top)" or (room.startswith("`") and room.endswith("/`")):
            rows[cells[1].split("`")[1]] = cells[2]
    return rows


def test_the_architecture_page_names_every_module_in_its_room():
    """A newcomer finds every file in its room's row (``bench/cli`` names its ``*_cmd.py``
    and ``bench/perf`` its benchmarks by rule, not one by one)."""
    rows = _room_rows()
    assert {"bench/", "bench/session/", "controllers/", "drivers/"} <= set(rows)
    missing = []
    for path in MODULES.values():
        rel = path.relative_to(REPO).as_posix()
        if (
            path.name in ("__init__.py", "__main__.py")
            or rel.startswith("bench/perf/")
            or (rel.startswith("bench/cli/") and path.name.endswith("_cmd.py"))
        ):
            continue
        room = max((r for r in rows if rel.startswith(r)), key=len)
        if f"{path.name}`" not in rows[room]:
            missing.append(f"{rel} (room {room})")
    assert not missing, "not named in docs/architecture.md: " + ", ".join(sorted(missing))


def test_the_architecture_page_says_why_each_long_file_is_long():
    page = (REPO / "docs" / "architecture.md").read_text()
    section = page.split("## Long files", 1)[-1]
    assert all(f"`{rel}`" in section for rel in LONG_FILES), sorted(LONG_FILES)
