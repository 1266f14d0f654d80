"""Message definitions (``ros2msg`` schema text) and type hashes of ROS 2 Jazzy message types.

The text is the concatenated ``.msg`` format rosbag2 stores in MCAP schemas: the type's own fields,
then each nested type after a line of 80 ``=`` and ``MSG: pkg/Type``. rosbags' Jazzy type store
provides every standard message type; types it lacks are read from ``.msg`` files if given.
"""

from __future__ import annotations

import importlib
from functools import cache, lru_cache
from typing import NamedTuple

from servo_sil.bag.errors import BagWriterError

#: MCAP encodings of a rosbag2 bag.
SCHEMA_ENCODING = "ros2msg"
MESSAGE_ENCODING = "cdr"
PROFILE = "ros2"


class MessageDefinition(NamedTuple):
    """Schema text and ``RIHS01_...`` type hash of one message type."""

    msgtype: str
    text: str
    type_hash: str


@lru_cache(maxsize=1)
def _typestore():  # -> rosbags Typestore
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


def typestore():  # -> rosbags Typestore
    """The (cached) rosbags type store of ROS 2 Jazzy."""
    return _typestore()


@cache
def message_definition(msgtype: str) -> MessageDefinition:
    """Schema text and hash of ``msgtype`` (``pkg/msg/Name``); BagWriterError if unknown."""
    store = _typestore()
    if msgtype not in store.fielddefs:
        raise BagWriterError(
            f"no message definition for type {msgtype}: it is not a standard ROS 2 Jazzy type"
            " known to rosbags; record only standard types or register the type's .msg first"
        )
    text, _ = store.generate_msgdef(msgtype, ros_version=2)
    return MessageDefinition(msgtype, text, store.hash_rihs01(msgtype))


def message_class(msgtype: str) -> type:
    """Python (rosidl) class of ``pkg/msg/Name``; BagError if the package is not installed."""
    from servo_sil.bag.errors import BagError

    package, _, name = msgtype.rpartition("/")
    try:
        return getattr(importlib.import_module(package.replace("/", ".")), name)
    except (ImportError, AttributeError, ValueError):
        raise BagError(f"message type {msgtype} is not installed (no Python module)") from None
