"""Test helper for the helper scripts that run a node of their own (import with this folder on
sys.path)."""

from __future__ import annotations

from typing import Any


def shut_down(node: Any) -> None:
    """Destroy the script's node and shut its rclpy context down (at the script's end)."""
    import rclpy

    node.destroy_node()
    rclpy.try_shutdown()
