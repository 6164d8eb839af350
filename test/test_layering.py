"""The import graph of the three packages is a layering: no cycle, no upward import.

Every ``import`` and ``from ... import`` of every module under ``msg_tools/``, ``sim_bridge/`` and
``apc_controller/`` is read with :mod:`ast` (including imports inside functions, which a runtime
check would miss) and checked against :data:`LEVELS`, the layer order that docs/DESIGN.md draws
("Layering"). A new module must be given a layer here.

Processes started by name (``python -m sim_bridge.sim_node`` from ``apc_bringup``) are not
imports and are not checked.

Run on the layout before the ``layering`` branch (c610177, where ``sim_bridge`` and ``msg_tools``
imported ``apc_controller.errors`` and ``apc_controller.paths``, placed in apc_controller.core),
this file fails::

    test_no_cycle_between_the_top_level_packages: apc_controller -> msg_tools -> apc_controller
    test_no_import_against_the_layer_order: 8 imports against the layering:
      msg_tools.bag:40 imports apc_controller.errors: msg_tools.core (level 1) is not above
      apc_controller.core (level 5); package order msg_tools <- sim_bridge <- apc_controller
      ... (msg_tools.conversions, sim_bridge.push, .simulator, .sim_node, .disturbance_node)
"""

from __future__ import annotations

import ast
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: The top-level packages, bottom first: each may import only the ones before it.
PACKAGES = ("msg_tools", "sim_bridge", "apc_controller")


@dataclass(frozen=True)
class Group:
    """A group of modules that forms one layer (or one of the sibling layers of a level).

    Attributes:
        name: how the group is called in messages and in docs/DESIGN.md.
        modules: dotted module names; ``"pkg.sub.*"`` is the subpackage ``pkg.sub`` and all in it.
        ros: its modules may import rclpy (and the ROS groups below); the others may not, directly
            or through a module of ours.
    """

    name: str
    modules: tuple[str, ...]
    ros: bool = False


#: Bottom level first. A module may import its own group and the groups of lower levels, never a
#: higher level nor a sibling group of its own level.
LEVELS: tuple[tuple[Group, ...], ...] = (
    (
        Group("msg_tools.base",
              ("msg_tools", "msg_tools.errors", "msg_tools.paths", "msg_tools.diagnostics",
               "msg_tools.dds", "msg_tools.recorder_counts")),
    ),
    (
        Group("msg_tools.core", ("msg_tools.conversions", "msg_tools.cdr", "msg_tools.bag.*",
                                 "msg_tools.realtime",
                                 "msg_tools.params", "msg_tools.geometry")),
    ),
    (
        Group(
            "msg_tools.ros",
            ("msg_tools.ros_params", "msg_tools.spin", "msg_tools.waiter", "msg_tools.watcher",
             "msg_tools.inputs", "msg_tools.recorder"),
            ros=True,
        ),
    ),
    (
        Group("sim_bridge.core", ("sim_bridge", "sim_bridge.push", "sim_bridge.simulator",
                                  "sim_bridge.sim_settings", "sim_bridge.pybullet_quiet")),
    ),
    (
        Group(
            "sim_bridge.nodes",
            ("sim_bridge.sim_node", "sim_bridge.disturbance_node", "sim_bridge.push_cli"),
            ros=True,
        ),
    ),
    (
        Group(
            "apc_controller.core",
            ("apc_controller", "apc_controller.model", "apc_controller.zmp",
             "apc_controller.polygon", "apc_controller.projection", "apc_controller.zmp_qp",
             "apc_controller.disturbance", "apc_controller.trajectory",
             "apc_controller.controller", "apc_controller.controller_config",
             "apc_controller.controller_params", "apc_controller.contact_ocp",
             "apc_controller.balance_mpc"),
        ),
    ),
    (
        Group(
            "apc_controller.lab",
            ("apc_controller.scenario", "apc_controller.loop", "apc_controller.survival",
             "apc_controller.capture_point", "apc_controller.status_line",
             "apc_controller.optimal_bound"),
        ),
        Group("apc_controller.node", ("apc_controller.controller_node",), ros=True),
    ),
    (Group("apc_controller.report", ("apc_controller.report.*",)),),
    # The sweep's ROS re-check reads its bags with the report's reader.
    (Group("apc_controller.sweep", ("apc_controller.sweep.*",)),),
    (
        Group("apc_controller.bringup", ("apc_controller.bringup", "apc_controller.child"),
              ros=True),
    ),
)  # fmt: skip


@dataclass(frozen=True)
class Edge:
    """One import: ``source`` (line ``line``) imports ``target``, both modules of ours."""

    source: str
    line: int
    target: str

    def __str__(self) -> str:
        return f"{self.source}:{self.line} imports {self.target}"


def module_files(root: Path = ROOT) -> dict[str, Path]:
    """Every module of the three packages: dotted name -> file (a package is its __init__)."""
    found: dict[str, Path] = {}
    for package in PACKAGES:
        for path in sorted((root / package).rglob("*.py")):
            parts = path.relative_to(root).with_suffix("").parts
            if parts[-1] == "__init__":
                parts = parts[:-1]
            found[".".join(parts)] = path
    return found


def imported_names(name: str, path: Path) -> Iterator[tuple[int, str]]:
    """(line, dotted name) of everything module ``name`` imports, wherever in the file.

    For ``from X import y`` both ``X.y`` (``y`` may be a submodule) and ``X`` are yielded.
    """
    is_package = path.name == "__init__.py"
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield node.lineno, alias.name
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = name.split(".") if is_package else name.split(".")[:-1]
                base = base[: len(base) - node.level + 1]
                module = ".".join([*base, node.module] if node.module else base)
            else:
                module = node.module or ""
            yield node.lineno, module
            for alias in node.names:
                yield node.lineno, f"{module}.{alias.name}"


def import_edges(root: Path = ROOT) -> list[Edge]:
    """Every import of one of our modules by another (the deepest module a name resolves to)."""
    modules = module_files(root)
    edges: set[Edge] = set()
    for name, path in modules.items():
        for line, imported in imported_names(name, path):
            target = imported
            while target and target not in modules:
                target = target.rpartition(".")[0]
            if target and target != name:
                edges.add(Edge(name, line, target))
    return sorted(edges, key=lambda e: (e.source, e.line, e.target))


def group_of(module: str) -> tuple[int, Group] | None:
    """(level, group) of a module, None if it has none."""
    for level, groups in enumerate(LEVELS):
        for group in groups:
            for member in group.modules:
                if module == member or (
                    member.endswith(".*")
                    and (module == member[:-2] or module.startswith(member[:-1]))
                ):
                    return level, group
    return None


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle of a directed graph as [a, b, ..., a], None if it has none."""
    done: set[str] = set()
    path: list[str] = []

    def visit(node: str) -> list[str] | None:
        if node in path:
            return [*path[path.index(node):], node]
        if node in done:
            return None
        path.append(node)
        for successor in sorted(graph.get(node, ())):
            cycle = visit(successor)
            if cycle:
                return cycle
        path.pop()
        done.add(node)
        return None

    for start in sorted(graph):
        cycle = visit(start)
        if cycle:
            return cycle
    return None


def test_every_module_has_a_layer() -> None:
    missing = sorted(m for m in module_files() if group_of(m) is None)
    assert not missing, f"give these modules a layer in LEVELS (and docs/DESIGN.md): {missing}"


def test_no_cycle_between_the_top_level_packages() -> None:
    graph: dict[str, set[str]] = {}
    for edge in import_edges():
        source, target = edge.source.split(".")[0], edge.target.split(".")[0]
        if source != target:
            graph.setdefault(source, set()).add(target)
    cycle = find_cycle(graph)
    assert cycle is None, " -> ".join(cycle or [])


def test_no_import_against_the_layer_order() -> None:
    wrong = []
    for edge in import_edges():
        placed_source, placed_target = group_of(edge.source), group_of(edge.target)
        if placed_source is None or placed_target is None:
            continue  # test_every_module_has_a_layer says so
        (level, group), (target_level, target_group) = placed_source, placed_target
        reasons = []
        if target_group != group and target_level >= level:
            reasons.append(f"{group.name} (level {level}) is not above {target_group.name} "
                           f"(level {target_level})")
        if PACKAGES.index(edge.target.split(".")[0]) > PACKAGES.index(edge.source.split(".")[0]):
            reasons.append(f"package order {' <- '.join(PACKAGES)}")
        if reasons:
            wrong.append(f"{edge}: {'; '.join(reasons)}")
    assert not wrong, f"{len(wrong)} imports against the layering:\n" + "\n".join(wrong)


def test_no_cycle_between_modules() -> None:
    # A package's own __init__ is imported with each of its submodules anyway: not an edge.
    graph: dict[str, set[str]] = {}
    for edge in import_edges():
        if not edge.source.startswith(edge.target + "."):
            graph.setdefault(edge.source, set()).add(edge.target)
    cycle = find_cycle(graph)
    assert cycle is None, " -> ".join(cycle or [])


def test_rclpy_only_in_the_ros_layers() -> None:
    wrong = []
    modules = module_files()
    for name, path in modules.items():
        placed = group_of(name)
        if placed is None or placed[1].ros:
            continue
        for line, imported in imported_names(name, path):
            if imported.split(".")[0] == "rclpy":
                wrong.append(f"{name}:{line} imports {imported}")
    for edge in import_edges():
        source, target = group_of(edge.source), group_of(edge.target)
        if source and target and not source[1].ros and target[1].ros:
            wrong.append(f"{edge} ({source[1].name} is ROS-free, {target[1].name} is not)")
    assert not wrong, "\n".join(wrong)


def test_the_checks_see_a_cycle_and_an_upward_import() -> None:
    # The checks themselves: a cycle is found, an upward import is placed above its target.
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": {"c"}}) is None
    low, high = group_of("msg_tools.errors"), group_of("apc_controller.sweep.trial")
    assert low is not None and high is not None and low[0] < high[0]
    assert any(
        edge.target == "msg_tools.errors" and edge.source == "sim_bridge.push"
        for edge in import_edges()
    ), "the parser misses sim_bridge.push's import of msg_tools.errors"
