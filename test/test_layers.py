"""The layer rule (docs/architecture.md): every import of the project's own modules points down.

1. model and laws     the plant, reference, metrics, parameters, schedule; the laws and their
                      registry (servo_sim, servo_control)
2. closed loop        what runs plant and laws together: the offline runner, the command
                      multiplexer, run statistics; the experiments (paper, sweep, tuning)
3. ROS glue           messages, the CDR codec, QoS, stamps, node support, topic names, processes,
                      the network and the bag format (servo_sil.ros, .interfaces, .network, .bag.*)
4. nodes              the processes of the graph (servo_sim.nodes, servo_control.nodes, the
                      recorder, the player, the live bridge, the composed process)
5. tools              the launcher (servo_sil.graph), bag repair, run analysis, benchmarks,
                      live-graph inspection
6. command line       servo_sil.cli: the top, nothing imports it

A module may import its own layer and the layers below it, never one above, and the imports have
no cycle. The scan reads every import statement, the ones inside functions included, as written
in the source (AST).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("servo_sim", "servo_control", "servo_sil")

#: Module (or package prefix) -> layer; the longest matching prefix wins.
LAYERS: dict[str, int] = {
    # 1. model and laws
    "servo_sim": 1,
    "servo_control": 1,
    # 2. the closed loop: the offline runner, the graph's command multiplexer and the run's
    #    statistics, and the experiments built on them
    "servo_sim.multiplexer": 2,
    "servo_sim.run_statistics": 2,
    "servo_sim.simulation": 2,
    "servo_sim.loop_spec": 2,
    "servo_sim.paper": 2,
    "servo_sim.sweep": 2,
    "servo_sim.tuning": 2,
    # 3. ROS glue and the shared facts (errors, names, locks, memory, statistics)
    "servo_sil": 3,
    "servo_sil.ros": 3,
    "servo_sil.bag": 3,
    "servo_sil.network": 3,
    "servo_sil.graph.processes": 3,
    "servo_sil.graph.trace": 3,
    "servo_sil.graph.versions": 3,
    "servo_sil.live.core": 3,
    # 4. nodes
    "servo_sim.nodes": 4,
    "servo_control.nodes": 4,
    "servo_sil.bag.recorder_node": 4,
    "servo_sil.bag.player_node": 4,
    "servo_sil.live.bridge_node": 4,
    "servo_sil.graph.composed": 4,
    "servo_sil.bench.pingpong": 4,
    # 5. tools: the launcher, bag tools, run analysis, benchmarks, live-graph inspection
    "servo_sil.graph": 5,
    "servo_sil.bag.repair": 5,
    "servo_sil.network.netns": 5,
    "servo_sil.live": 5,
    "servo_sil.analysis": 5,
    "servo_sil.bench": 5,
    "servo_sil.topic_tools": 5,
    # 6. the command line: the top, nothing imports it
    "servo_sil.cli": 6,
    "servo_sil.__main__": 6,
}


def layer_of(module: str) -> int:
    """The layer of a module: its longest prefix in LAYERS."""
    parts = module.split(".")
    for end in range(len(parts), 0, -1):
        prefix = ".".join(parts[:end])
        if prefix in LAYERS:
            return LAYERS[prefix]
    raise KeyError(module)


def project_modules() -> dict[str, Path]:
    """Every module of the three packages, by dotted name."""
    found = {}
    for package in PACKAGES:
        for path in sorted((REPO / package).rglob("*.py")):
            parts = path.relative_to(REPO).with_suffix("").parts
            name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
            found[name] = path
    return found


def imports_of(path: Path) -> list[tuple[int, str]]:
    """``(line, module)`` of every import of a project module in a file."""
    found = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.append((node.lineno, node.module))
            # ``from package import module`` imports the module.
            found += [(node.lineno, f"{node.module}.{alias.name}") for alias in node.names]
    modules = project_modules()
    return [(line, name) for line, name in found if name in modules]


def violations() -> list[str]:
    """``file:line: module (layer a) imports module (layer b)`` for every import that points up."""
    found = []
    for module, path in project_modules().items():
        mine = layer_of(module)
        for line, imported in imports_of(path):
            theirs = layer_of(imported)
            if theirs > mine:
                where = path.relative_to(REPO)
                found.append(
                    f"{where}:{line}: {module} (layer {mine}) imports {imported} (layer {theirs})"
                )
    return found


def import_graph() -> dict[str, set[str]]:
    """Module -> the project modules its import statements name.

    ``from package import name`` counts as an import of ``package.name`` alone when that is a
    module, of ``package`` otherwise (importing a submodule runs its package's ``__init__`` first,
    which is no cycle of its own).
    """
    modules = project_modules()
    graph: dict[str, set[str]] = {}
    for module, path in modules.items():
        edges = graph.setdefault(module, set())
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                edges.update(alias.name for alias in node.names if alias.name in modules)
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                for alias in node.names:
                    target = f"{node.module}.{alias.name}"
                    target = target if target in modules else node.module
                    if target in modules and target != module:
                        edges.add(target)
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """One cycle through every strongly connected group of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    found: list[list[str]] = []

    def visit(module: str) -> None:
        index[module] = low[module] = len(index)
        stack.append(module)
        for target in sorted(graph.get(module, ())):
            if target not in index:
                visit(target)
                low[module] = min(low[module], low[target])
            elif target in stack:
                low[module] = min(low[module], index[target])
        if low[module] == index[module]:
            group = []
            while True:
                member = stack.pop()
                group.append(member)
                if member == module:
                    break
            if len(group) > 1:
                found.append(sorted(group))

    for module in sorted(graph):
        if module not in index:
            visit(module)
    return found


def test_every_module_has_a_layer() -> None:
    for module in project_modules():
        assert layer_of(module) in (1, 2, 3, 4, 5, 6), module


def test_imports_point_down() -> None:
    assert violations() == []


def test_nothing_imports_the_command_line() -> None:
    """Only the CLI's own modules import ``servo_sil.cli``."""
    found = [
        f"{module} imports {target}"
        for module, targets in import_graph().items()
        if not module.startswith("servo_sil.cli") and module != "servo_sil.__main__"
        for target in targets
        if target == "servo_sil.cli" or target.startswith("servo_sil.cli.")
    ]
    assert found == []


def test_no_import_cycles() -> None:
    assert cycles(import_graph()) == []


def test_the_cycle_check_sees_a_cycle() -> None:
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert cycles(graph) == [["a", "b", "c"]]


@pytest.mark.parametrize(
    ("module", "layer"),
    [
        ("servo_sim.plant", 1),
        ("servo_control.registry", 1),
        ("servo_sim.sweep", 2),
        ("servo_sil.ros.cdr", 3),
        ("servo_sil.network.dds", 3),
        ("servo_sim.nodes.simulator", 4),
        ("servo_sil.bag.recorder_node", 4),
        ("servo_sil.bag.reader", 3),
        ("servo_sil.graph.launch", 5),
        ("servo_sil.analysis.plots", 5),
        ("servo_sil.cli.run", 6),
    ],
)
def test_layer_map(module: str, layer: int) -> None:
    assert layer_of(module) == layer


def test_the_scan_sees_an_upward_import(tmp_path: Path) -> None:
    """The scan finds imports at any depth (a function's lazy import too)."""
    source = tmp_path / "m.py"
    source.write_text(
        "def f():\n    from servo_sim.sweep import run_sweep\n    import servo_sil.cli\n"
    )
    assert [name for _, name in imports_of(source)] == ["servo_sim.sweep", "servo_sil.cli"]
