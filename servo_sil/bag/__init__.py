"""rosbag2 MCAP bags of SIL runs: writer, recorder node, reader, repair and player.

Only :mod:`servo_sil.bag.writer`, :mod:`~servo_sil.bag.reader` and :mod:`~servo_sil.bag.repair`
work without rclpy; the recorder and player nodes need it.
"""

from servo_sil.bag.errors import BagError, BagReaderError, BagWriterError

__all__ = ["BagError", "BagReaderError", "BagWriterError"]
