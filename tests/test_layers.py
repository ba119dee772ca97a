"""The layer contract of docs/design.md ("Layers"): every import of s2p_gym, those inside
functions included, goes down the layers, and no chain of imports comes back to its start.

The table in the design doc is the contract's one copy: this test reads it from there.
"""

from __future__ import annotations

import ast
import re
from collections import defaultdict
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = "s2p_gym"
DESIGN = ROOT / "docs" / "design.md"


def package_modules() -> dict[str, Path]:
    """Every module of the package by dotted name (a package by its own name)."""
    modules = {}
    for path in sorted((ROOT / PACKAGE).rglob("*.py")):
        parts = list(path.relative_to(ROOT).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        modules[".".join(parts)] = path
    return modules


def _target_module(name: str, modules: dict[str, Path]) -> str:
    """The module an imported name lives in: itself, or the nearest package above it."""
    while name not in modules:
        name = name.rpartition(".")[0]
    return name


def imports_of(module: str, path: Path, modules: dict[str, Path]) -> list[tuple[str, int]]:
    """``(imported module, line)`` of every import of a package module in ``path``, at any
    depth (functions, ``if TYPE_CHECKING``), with ``from a import b`` resolved to ``a.b`` when
    ``b`` is a module."""
    found = []
    is_package = path.name == "__init__.py"
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        names: list[str] = []
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = module.split(".")
                if not is_package:
                    anchor = anchor[:-1]
                anchor = anchor[: len(anchor) - node.level + 1]
                base = ".".join(anchor + ([node.module] if node.module else []))
            names = [
                f"{base}.{alias.name}" if f"{base}.{alias.name}" in modules else base
                for alias in node.names
            ]
        for name in names:
            if name == PACKAGE or name.startswith(f"{PACKAGE}."):
                found.append((_target_module(name, modules), node.lineno))
    return found


def import_graph() -> dict[str, dict[str, int]]:
    """``{module: {imported module: first line}}`` over the package."""
    modules = package_modules()
    graph: dict[str, dict[str, int]] = defaultdict(dict)
    for module, path in modules.items():
        for target, line in imports_of(module, path, modules):
            if target != module:
                graph[module].setdefault(target, line)
    return graph


def design_layers() -> dict[str, int]:
    """``{unit: layer}`` of the design doc's table: a unit is a module or package, written
    relative to ``s2p_gym`` (``s2p_gym`` itself for the package's ``__init__``)."""
    text = DESIGN.read_text()
    section = text[text.index("## Layers") :]
    layers = {}
    for line in section.splitlines()[1:]:
        if line.startswith("## "):
            break
        row = re.match(r"\|\s*(\d+)\s*\|([^|]*)\|", line)
        if row is None:
            continue
        for unit in re.findall(r"`([^`]+)`", row.group(2)):
            layers[unit if unit == PACKAGE else f"{PACKAGE}.{unit}"] = int(row.group(1))
    return layers


def layer_of(module: str, layers: dict[str, int]) -> int:
    """The layer of the most specific unit holding ``module``."""
    unit = module
    while unit not in layers:
        if "." not in unit:
            raise KeyError(module)
        unit = unit.rpartition(".")[0]
    return layers[unit]


def cycles(graph: dict[str, dict[str, int]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found = []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for target in graph.get(node, {}):
            if target not in index:
                visit(target)
                low[node] = min(low[node], low[target])
            elif target in on_stack:
                low[node] = min(low[node], index[target])
        if low[node] == index[node]:
            component = []
            while True:
                member = stack.pop()
                on_stack.discard(member)
                component.append(member)
                if member == node:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for node in sorted(set(graph) | {t for targets in graph.values() for t in targets}):
        if node not in index:
            visit(node)
    return found


def test_every_module_has_a_layer_in_the_design_doc():
    layers = design_layers()
    assert layers, "docs/design.md has no '## Layers' table"
    unplaced = []
    for module in package_modules():
        try:
            layer_of(module, layers)
        except KeyError:
            unplaced.append(module)
    assert not unplaced, f"Give these modules a row of the Layers table: {unplaced}"
    stale = [unit for unit in layers if unit not in package_modules()]
    assert not stale, f"The Layers table names modules that do not exist: {stale}"


def test_imports_go_down_the_layers():
    layers, modules = design_layers(), package_modules()
    upward = [
        f"{modules[source].relative_to(ROOT)}:{line} imports {target} "
        f"(layer {layer_of(source, layers)} -> {layer_of(target, layers)})"
        for source, targets in import_graph().items()
        for target, line in targets.items()
        if layer_of(target, layers) > layer_of(source, layers)
    ]
    assert not upward, "Upward imports:\n" + "\n".join(upward)


def test_no_import_cycle():
    found = cycles(import_graph())
    assert not found, "Import cycles:\n" + "\n".join(" <-> ".join(c) for c in found)


@pytest.mark.parametrize(
    ("source", "expected"),
    [
        ("from s2p_gym import zoo\n", "s2p_gym.zoo"),
        ("def f():\n    from s2p_gym.data.loader import OfflineData\n", "s2p_gym.data.loader"),
        ("import s2p_gym\n", "s2p_gym"),
        ("from .loader import OfflineData\n", "s2p_gym.data.loader"),
    ],
)
def test_the_parser_sees_every_form_of_import(tmp_path, source, expected):
    path = tmp_path / "probe.py"
    path.write_text(source)
    modules = package_modules()
    assert [target for target, _ in imports_of("s2p_gym.data.probe", path, modules)] == [expected]


def test_the_cycle_finder_finds_a_cycle_through_a_function_level_import():
    graph = {"a": {"b": 1}, "b": {"c": 1}, "c": {"a": 3}, "d": {"a": 1}}
    assert cycles(graph) == [["a", "b", "c"]]
