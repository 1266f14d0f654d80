"""The contract between a node of the graph and the process that runs it (``run_nodes``).

A graph node is an rclpy ``Node`` with four lifecycle hooks, called by
:func:`servo_sil.ros.node_support.run_nodes` in this order:

1. :attr:`GraphNode.hot_inputs`: its 1 kHz subscriptions, taken by the process's
   :class:`~servo_sil.ros.hot_loop.HotLoop` (read once, after every node of the process is
   built);
2. :meth:`GraphNode.bind_loop`: the loop is ready (defer work to it, set the time through it);
3. the process's main: the simulator's stepping loop, or the loop serving the nodes;
4. :meth:`GraphNode.flush_streams` and then :meth:`GraphNode.close` when the process stops,
   however it stops, before the publishers wait for their subscribers' acknowledgements.

The base class does nothing in each hook; a node overrides what it needs, and mypy checks that
every node run by ``run_nodes`` is one.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

from rclpy.node import Node

if TYPE_CHECKING:
    from servo_sil.ros.hot_loop import HotInput, HotLoop


class GraphNode(Node):
    """An rclpy node run by :func:`~servo_sil.ros.node_support.run_nodes` (see module doc)."""

    #: The node's 1 kHz subscriptions (raw CDR), served by the process's HotLoop.
    hot_inputs: Sequence[HotInput] = ()

    def bind_loop(self, loop: HotLoop) -> None:
        """The process's loop is ready: defer work to it, set the nodes' time through it."""

    def flush_streams(self) -> None:
        """Publish what chunked streams still hold (the process is stopping)."""

    def close(self) -> None:
        """Release what the node holds (a bag, files) before the context goes down."""
