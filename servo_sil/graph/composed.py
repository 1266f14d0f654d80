"""The composed layout: several nodes of the graph in one process (``--layout composed``).

The rclpy counterpart of a ROS 2 component container. Every node keeps its own name, its own
parameters (from its own ``--ros-args``, exactly those the node gets as a process of its own in
the ``separate`` layout), its parameter services, topics and QoS; the graph looks the same from
outside. What changes is the transport: the nodes share one context and one DDS participant, so
Fast DDS hands their messages over in-process, and one :class:`~servo_sil.ros.hot_loop.HotLoop`
serves every node's 1 kHz inputs in one thread. The simulator's stepping loop drives it: after it
publishes a state, its next poll runs the controllers, whose commands the poll after takes.

Run as ``python -m servo_sil.graph.composed SPEC.json``, where the spec lists the nodes in start
order::

    [{"node": "reference_generator", "ros_args": ["--params-file", "...", ...]}, ...]
"""

from __future__ import annotations

import json
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from servo_control.registry import CONTROLLERS
from servo_sil import interfaces
from servo_sil.bag.errors import BagError
from servo_sil.errors import SilError
from servo_sil.ros.graph_node import GraphNode
from servo_sil.ros.hot_loop import HotLoop
from servo_sil.ros.node_support import run_nodes


def node_factory(node: str, ros_args: Sequence[str]) -> Callable[[], GraphNode]:
    """A factory of graph node ``node`` that reads only its own ``ros_args`` (its
    ``node_name`` names the node in the process's fault event, ``run_nodes``)."""
    make = _factory(node, ros_args)
    make.node_name = node  # type: ignore[attr-defined]
    return make


def _factory(node: str, ros_args: Sequence[str]) -> Callable[[], GraphNode]:
    options: dict[str, Any] = {
        "cli_args": ["--ros-args", *ros_args],
        "use_global_arguments": False,
    }
    if node == interfaces.SIMULATOR_NODE:
        from servo_sim.nodes.simulator import ServoSimulatorNode

        return lambda: ServoSimulatorNode(**options)
    if node == interfaces.RECORDER_NODE:
        from servo_sil.bag.recorder_node import RecorderNode

        return lambda: RecorderNode(**options)
    if node == interfaces.REFERENCE_NODE:
        from servo_sim.nodes.reference import ReferenceNode

        return lambda: ReferenceNode(**options)
    for controller in CONTROLLERS:
        if node == interfaces.controller_node_name(controller):
            from servo_control.nodes.base import ControllerNode

            return lambda: ControllerNode(controller, **options)
    raise SilError(f"the composed layout has no node {node!r}")


def drive(nodes: list[GraphNode], loop: HotLoop) -> None:
    """Run the simulator's stepping loop if the process has one, else serve until shutdown."""
    from servo_sim.nodes.simulator import ServoSimulatorNode

    for node in nodes:
        if isinstance(node, ServoSimulatorNode):
            node.layout = "composed"
            try:
                node.run(loop)
            except SilError as error:  # name the node: the process runs several (run_nodes)
                if getattr(error, "node", None) is None:
                    failing = interfaces.RECORDER_NODE if isinstance(error, BagError) else None
                    error.node = failing or node.get_name()  # type: ignore[attr-defined]
                raise
            return
    loop.spin()


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m servo_sil.graph.composed SPEC.json``."""
    argv = list(sys.argv if argv is None else argv)
    if len(argv) != 2:
        print("usage: python -m servo_sil.graph.composed SPEC.json", file=sys.stderr)
        return 2
    try:
        spec = json.loads(Path(argv[1]).read_text())
        factories = [node_factory(entry["node"], entry["ros_args"]) for entry in spec]
    except (OSError, ValueError, KeyError, TypeError, SilError) as error:
        print(f"error: bad composed spec {argv[1]}: {error}", file=sys.stderr)
        return 2
    return run_nodes(factories, [argv[0]], main=drive, process_name=interfaces.COMPOSED_PROCESS)


if __name__ == "__main__":
    raise SystemExit(main())
