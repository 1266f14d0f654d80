"""HotInput: a message its handler cannot use is dropped and counted, the node carries on."""

from __future__ import annotations

import subprocess
import sys

import pytest

pytestmark = pytest.mark.ros

#: One process: a node with a hot reference input, and a foreign publisher on the same topic
#: that sends a reference point without accelerations, then a well-formed one.
SCRIPT = r"""
import time
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile, ReliabilityPolicy, HistoryPolicy, DurabilityPolicy
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint
from servo_sil.interfaces import reference_points
from servo_sil.ros.hot_loop import HotInput, HotLoop

rclpy.init()
node = rclpy.create_node("hot_loop_probe")
executor = SingleThreadedExecutor()
executor.add_node(node)
loop = HotLoop(rclpy.get_default_context(), executor)
qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                 history=HistoryPolicy.KEEP_LAST, durability=DurabilityPolicy.VOLATILE)
good = []
hot = loop.add(HotInput(node, JointTrajectory, "/probe/reference", qos,
                        lambda msg: good.extend(reference_points(msg)), raw=False))
publisher = node.create_publisher(JointTrajectory, "/probe/reference", qos)
bad = JointTrajectory(points=[JointTrajectoryPoint(positions=[1.0], velocities=[0.0])])
fine = JointTrajectory(points=[JointTrajectoryPoint(positions=[1.0], velocities=[2.0],
                                                    accelerations=[3.0])])
deadline = time.monotonic() + 20
while publisher.get_subscription_count() < 1 and time.monotonic() < deadline:
    time.sleep(0.01)
publisher.publish(bad)
publisher.publish(fine)
while (hot.taken < 2) and time.monotonic() < deadline:
    loop.poll(0.01)
print(hot.taken, hot.malformed, good)
node.destroy_node()
rclpy.shutdown()
"""


def test_malformed_message_is_dropped_and_counted(ros_env: dict[str, str]) -> None:
    done = subprocess.run(
        [sys.executable, "-c", SCRIPT], env=ros_env, capture_output=True, text=True, timeout=60
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.split("\n")[0] == "2 1 [(0, 1.0, 2.0, 3.0)]"
    assert "dropped a malformed message on /probe/reference (IndexError" in done.stderr


def test_collector_pauses_freeze_start_up_and_time_each_collection() -> None:
    import gc

    from servo_sil.ros.hot_loop import CollectorPauses

    pauses = CollectorPauses()
    try:
        pauses.start()
        assert gc.get_freeze_count() > 0  # the start-up objects are out of every collection
        frozen = gc.get_freeze_count()
        gc.collect(0)
        gc.collect(2)
        assert pauses.collections[0] >= 1 and pauses.collections[2] >= 1
        assert 0.0 < pauses.longest <= pauses.total
        assert gc.get_freeze_count() == frozen
        assert "collections of generation 0/1/2" in pauses.describe()
    finally:
        pauses.stop()
        gc.unfreeze()
    pauses.stop()  # idempotent
    counted = sum(pauses.collections)
    gc.collect(0)
    assert sum(pauses.collections) == counted  # no longer timed
