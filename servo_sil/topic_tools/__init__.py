"""Live-graph inspection behind ``servo-sil topic``: a graph session, message formatting, rates.

The output follows ``ros2 topic`` (ros2cli, Jazzy) so that users and scripts see the same text:
messages as YAML with ``---`` separators (or one CSV line each), rates as
``average rate: X`` / ``min: Ys max: Ys std dev: Zs window: N``. The ``ros2`` command line and
``rosidl_runtime_py`` are not installable here, so the formatting is done by this package.
rclpy is imported only by :class:`~servo_sil.topic_tools.session.GraphSession` and the QoS
helpers.

By concern: :mod:`~servo_sil.topic_tools.fields` (message types and field paths),
:mod:`~servo_sil.topic_tools.formatting` (echo output), :mod:`~servo_sil.topic_tools.rates`
(the rate meter) and :mod:`~servo_sil.topic_tools.session` (the graph session).
"""
