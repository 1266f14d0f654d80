"""Crash-safe writer of standard rosbag2 bag folders: ``metadata.yaml`` plus one MCAP file.

The MCAP file has the ``ros2`` profile, one ``ros2msg`` schema per message type and one ``cdr``
channel per topic (channel metadata ``offered_qos_profiles`` and ``topic_type_hash``, as rosbag2
writes them), so ``rosbags.highlevel.AnyReader``, the ``mcap`` reader with ``mcap-ros2-support``,
``ros2 bag``, Foxglove and PlotJuggler all read it.

Crash safety: messages are collected in small chunks (``chunk_size``, 64 KiB by default) and every
chunk is handed to the operating system once it is full or ``flush_interval`` (0.1 s) after its
first message, whichever comes first. A SIGKILL therefore loses at most about ``flush_interval``
of data; ``servo-sil bag repair`` (:mod:`servo_sil.bag.repair`) turns the remaining complete chunks
into a finalised bag.

The run's settings (any JSON-able dict) are stored twice: as an MCAP metadata record
:data:`SETTINGS_RECORD` written at open (so a killed recording keeps them) and as the
``custom_data`` entry :data:`SETTINGS_KEY` of ``metadata.yaml``.

Example
-------
>>> with BagWriter("bags/run1", settings={"clock_mode": "lockstep"}) as bag:  # doctest: +SKIP
...     topic = bag.add_topic("/joint_states", "sensor_msgs/msg/JointState")
...     bag.write(topic, log_time_ns, cdr_bytes)
"""

from __future__ import annotations

import contextlib
import json
import os
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any

import yaml

from servo_sil.bag.errors import BagWriterError
from servo_sil.bag.mcap_writer import McapFileWriter
from servo_sil.bag.schemas import (
    MESSAGE_ENCODING,
    PROFILE,
    SCHEMA_ENCODING,
    MessageDefinition,
    message_definition,
)
from servo_sil.locks import lock_file
from servo_sil.ros.stamps import split_ns

#: rosbag2 metadata version written (Jazzy's).
METADATA_VERSION = 9
METADATA_FILE = "metadata.yaml"
ROS_DISTRO = "jazzy"
#: ``custom_data`` key of metadata.yaml and name of the MCAP metadata record holding the settings.
SETTINGS_KEY = "servo_sil_settings"
SETTINGS_RECORD = "servo_sil"
#: MCAP metadata record holding the ``custom_data`` entries set before the file was opened
#: (e.g. the timeline), so that ``bag repair`` restores them.
CUSTOM_DATA_RECORD = "servo_sil_custom_data"
#: Name and key of the MCAP metadata record rosbag2 writes with a copy of metadata.yaml.
ROSBAG2_RECORD = "rosbag2"
ROSBAG2_RECORD_KEY = "serialized_metadata"

DEFAULT_CHUNK_SIZE = 64 * 1024
DEFAULT_FLUSH_INTERVAL = 0.1

_COMPRESSION = {"zstd": "zstd", "lz4": "lz4", "none": ""}
_NEVER = float("inf")

#: ``Infinite`` duration as rmw reports it (seconds, nanoseconds), used for unset QoS durations.
INFINITE_DURATION = {"sec": 9223372036, "nsec": 854775807}


def qos_profile(
    reliability: str = "reliable",
    durability: str = "volatile",
    history: str = "keep_last",
    depth: int = 0,
    deadline_ns: int | None = None,
    lifespan_ns: int | None = None,
    liveliness: str = "automatic",
    liveliness_lease_ns: int | None = None,
) -> dict[str, Any]:
    """One offered QoS profile in the metadata v9 layout (durations None = infinite)."""

    def duration(ns: int | None) -> dict[str, int]:
        if ns is None:
            return dict(INFINITE_DURATION)
        sec, nsec = split_ns(ns)
        return {"sec": sec, "nsec": nsec}

    return {
        "history": history,
        "depth": int(depth),
        "reliability": reliability,
        "durability": durability,
        "deadline": duration(deadline_ns),
        "lifespan": duration(lifespan_ns),
        "liveliness": liveliness,
        "liveliness_lease_duration": duration(liveliness_lease_ns),
        "avoid_ros_namespace_conventions": False,
    }


@dataclass
class TopicRecord:
    """A topic of the bag: name, type, offered QoS, MCAP channel id and message count."""

    name: str
    msgtype: str
    channel_id: int
    type_hash: str
    offered_qos_profiles: list[dict[str, Any]] = field(default_factory=list)
    message_count: int = 0


@dataclass(frozen=True)
class BagSummary:
    """What a finished bag holds."""

    path: Path
    message_count: int
    start_ns: int
    end_ns: int
    topics: dict[str, int]

    @property
    def duration_s(self) -> float:
        return (self.end_ns - self.start_ns) / 1e9


def settings_text(settings: Mapping[str, Any] | None) -> str | None:
    """JSON text of run settings; BagWriterError if they are not JSON-able."""
    if settings is None:
        return None
    try:
        return json.dumps(dict(settings), sort_keys=False, allow_nan=True)
    except (TypeError, ValueError) as error:
        raise BagWriterError(f"run settings cannot be stored as JSON: {error}") from None


def metadata_dict(
    mcap_name: str,
    topics: Sequence[TopicRecord],
    start_ns: int,
    end_ns: int,
    custom_data: Mapping[str, str] | None,
) -> dict[str, Any]:
    """The ``rosbag2_bagfile_information`` mapping of a one-file bag (metadata v9 layout)."""
    count = sum(t.message_count for t in topics)
    if count == 0:
        start_ns = end_ns = 0
    duration = max(0, end_ns - start_ns)
    return {
        "version": METADATA_VERSION,
        "storage_identifier": "mcap",
        "duration": {"nanoseconds": duration},
        "starting_time": {"nanoseconds_since_epoch": start_ns},
        "message_count": count,
        "topics_with_message_count": [
            {
                "topic_metadata": {
                    "name": t.name,
                    "type": t.msgtype,
                    "serialization_format": MESSAGE_ENCODING,
                    "offered_qos_profiles": list(t.offered_qos_profiles),
                    "type_description_hash": t.type_hash,
                },
                "message_count": t.message_count,
            }
            for t in topics
        ],
        "compression_format": "",
        "compression_mode": "",
        "relative_file_paths": [mcap_name],
        "files": [
            {
                "path": mcap_name,
                "starting_time": {"nanoseconds_since_epoch": start_ns},
                "duration": {"nanoseconds": duration},
                "message_count": count,
            }
        ],
        "custom_data": dict(custom_data) if custom_data else None,
        "ros_distro": ROS_DISTRO,
    }


def dump_yaml(data: Any) -> str:
    """Block-style YAML as rosbag2 writes it (key order kept)."""
    return yaml.safe_dump(data, sort_keys=False, default_flow_style=False)


def write_metadata_file(folder: Path, information: Mapping[str, Any]) -> Path:
    """Write ``folder/metadata.yaml`` atomically (temporary file, then rename)."""
    target = folder / METADATA_FILE
    tmp = target.with_suffix(".yaml.tmp")
    tmp.write_text(dump_yaml({"rosbag2_bagfile_information": dict(information)}), "utf-8")
    tmp.replace(target)
    return target


def mcap_file_name(folder: Path) -> str:
    """File name ``ros2 bag record`` gives the first MCAP file of a bag folder."""
    return f"{folder.name}_0.mcap"


class BagWriter:
    """Context-managed writer of one rosbag2 MCAP bag folder (see the module docstring).

    Parameters
    ----------
    path
        Bag folder to create; it must not exist or be empty.
    settings
        JSON-able run settings stored with the bag (may also be set later with
        :meth:`set_settings`, then they reach ``metadata.yaml`` only).
    chunk_size
        Bytes of messages collected before a chunk is written.
    flush_interval
        Seconds after which a chunk is written even if not full; also bounds data lost to SIGKILL.
    compression
        Chunk compression: ``"zstd"`` (default), ``"lz4"`` or ``"none"``.
    file_name
        Name of the MCAP file (default ``<folder name>_0.mcap``, as ``ros2 bag record``).
    exist_ok
        Allow a folder that already holds other files (the MCAP file itself must be new and
        ``metadata.yaml`` is replaced); ``bag repair`` uses it.
    threaded
        Compress and write full chunks in a worker thread (:mod:`servo_sil.bag.mcap_writer`),
        so a recorder in the 1 kHz loop's process does not wait for them.

    Leaving the ``with`` block finalises the bag even after an exception, since every message
    written is complete; only if finalising itself fails is the file left to ``bag repair``.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        settings: Mapping[str, Any] | None = None,
        chunk_size: int = DEFAULT_CHUNK_SIZE,
        flush_interval: float = DEFAULT_FLUSH_INTERVAL,
        compression: str = "zstd",
        file_name: str | None = None,
        exist_ok: bool = False,
        threaded: bool = True,
    ) -> None:
        if compression not in _COMPRESSION:
            raise BagWriterError(
                f"unknown chunk compression {compression!r}; choose one of {sorted(_COMPRESSION)}"
            )
        if chunk_size <= 0 or flush_interval <= 0:
            raise BagWriterError("chunk_size and flush_interval must be positive")
        self.path = Path(path)
        self.mcap_path = self.path / (file_name or mcap_file_name(self.path))
        self.exist_ok = exist_ok
        self.chunk_size = int(chunk_size)
        self.flush_interval = float(flush_interval)
        self.compression = compression
        self.threaded = threaded
        self._settings_text = settings_text(settings)
        self._custom_data: dict[str, str] = {}
        self._topics: list[TopicRecord] = []
        self._by_name: dict[str, TopicRecord] = {}
        self._schemas: dict[str, int] = {}
        self._file: Any = None
        self._mcap: McapFileWriter | None = None
        self._flush_deadline = float("inf")
        self._closed_count = 0
        self._closed_span = (0, 0)

    # -- life cycle -------------------------------------------------------------------------
    def __enter__(self) -> BagWriter:
        self.open()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if self._mcap is None:
            return
        if exc_type is None:
            self.close()
            return
        try:
            self.close()
        except Exception:  # keep the original error; the file is left to `bag repair`
            self._abandon()

    @property
    def is_open(self) -> bool:
        return self._mcap is not None

    def open(self) -> None:
        """Create the bag folder and start the MCAP file."""
        if self._mcap is not None:
            raise BagWriterError(f"bag {self.path} is already open")
        if self.path.exists() and (
            not self.path.is_dir() or (not self.exist_ok and any(self.path.iterdir()))
        ):
            raise BagWriterError(
                f"{self.path} exists already and is not an empty folder; not overwriting."
                " Choose another output or remove it."
            )
        try:
            self.path.mkdir(parents=True, exist_ok=True)
            self._file = open(self.mcap_path, "xb")  # noqa: SIM115 - closed in close()
        except OSError as error:
            raise BagWriterError(f"cannot create bag {self.path}: {error}") from None
        lock_file(self._file.fileno())
        self._mcap = McapFileWriter(self._file, _COMPRESSION[self.compression], self.threaded)
        self._mcap.start(profile=PROFILE, library="servo_sil.bag")
        if self._settings_text is not None:
            self._mcap.add_metadata(SETTINGS_RECORD, {"settings": self._settings_text})
        if self._custom_data:
            self._mcap.add_metadata(CUSTOM_DATA_RECORD, dict(self._custom_data))
        self._mcap.flush()

    def close(self) -> BagSummary:
        """Write the last chunk, the MCAP summary and footer, then ``metadata.yaml``."""
        if self._mcap is None:
            raise BagWriterError(f"bag {self.path} is not open")
        summary = self.summary()
        self._closed_count, self._closed_span = (
            summary.message_count,
            (summary.start_ns, summary.end_ns),
        )
        for topic in self._topics:
            topic.message_count = summary.topics[topic.name]
        mcap, self._mcap = self._mcap, None
        custom = dict(self._custom_data)
        if self._settings_text is not None:
            custom[SETTINGS_KEY] = self._settings_text
        information = metadata_dict(
            self.mcap_path.name, self._topics, summary.start_ns, summary.end_ns, custom
        )
        try:
            mcap.add_metadata(ROSBAG2_RECORD, {ROSBAG2_RECORD_KEY: dump_yaml(information)})
            mcap.finish()
            write_metadata_file(self.path, information)
            self._file.close()  # releases the writer's lock only now: the bag is complete
        except OSError as error:
            raise BagWriterError(f"cannot finalise bag {self.path}: {error}") from None
        return summary

    def _abandon(self) -> None:
        if self._mcap is not None:
            with contextlib.suppress(Exception):  # what was written stays for `bag repair`
                self._mcap.abandon()
        self._mcap = None
        if self._file is not None and not self._file.closed:
            with contextlib.suppress(OSError):
                self._file.close()

    # -- content ----------------------------------------------------------------------------
    def set_settings(self, settings: Mapping[str, Any]) -> None:
        """Replace the run settings written to ``metadata.yaml`` at close."""
        self._settings_text = settings_text(settings)

    def set_custom_data(self, key: str, value: str) -> None:
        """Add a string entry to ``custom_data`` of ``metadata.yaml``."""
        if not isinstance(value, str):
            raise BagWriterError(f"custom_data values must be strings, not {value!r}")
        self._custom_data[key] = value

    def add_topic(
        self,
        name: str,
        msgtype: str,
        *,
        offered_qos_profiles: Sequence[Mapping[str, Any]] = (),
        definition: MessageDefinition | None = None,
    ) -> int:
        """Register a topic; returns the id to pass to :meth:`write` (one id per topic)."""
        mcap = self._require_open()
        if name in self._by_name:
            existing = self._by_name[name]
            if existing.msgtype != msgtype:
                raise BagWriterError(
                    f"topic {name} is already in bag {self.path} with type {existing.msgtype},"
                    f" not {msgtype}"
                )
            return existing.channel_id
        definition = definition or message_definition(msgtype)
        if msgtype not in self._schemas:
            self._schemas[msgtype] = mcap.add_schema(
                msgtype, SCHEMA_ENCODING, definition.text.encode("utf-8")
            )
        profiles = [dict(p) for p in offered_qos_profiles]
        channel_id = mcap.add_channel(
            name,
            MESSAGE_ENCODING,
            self._schemas[msgtype],
            {
                "offered_qos_profiles": dump_yaml(profiles).strip() if profiles else "",
                "topic_type_hash": definition.type_hash,
            },
        )
        record = TopicRecord(name, msgtype, channel_id, definition.type_hash, profiles)
        if channel_id != len(self._topics) + 1:  # ids are 1, 2, ... in registration order
            raise BagWriterError(f"unexpected MCAP channel id {channel_id} for {name}")
        self._topics.append(record)
        self._by_name[name] = record
        return channel_id

    def write(
        self,
        topic_id: int,
        log_time_ns: int,
        data: bytes,
        publish_time_ns: int | None = None,
        sequence: int = 0,
    ) -> None:
        """Append one serialized message (exact CDR bytes) to topic ``topic_id``."""
        mcap = self._mcap
        if mcap is None:
            raise BagWriterError(f"bag {self.path} is not open")
        if not 0 < topic_id <= len(self._topics):
            raise BagWriterError(f"unknown topic id {topic_id} in bag {self.path}")
        mcap.add_message(
            topic_id,
            log_time_ns,
            data,
            log_time_ns if publish_time_ns is None else publish_time_ns,
            sequence & 0xFFFFFFFF,
        )
        if mcap.pending >= self.chunk_size:
            self.flush()
        elif self._flush_deadline == float("inf"):
            self._flush_deadline = time.monotonic() + self.flush_interval
        elif time.monotonic() >= self._flush_deadline:
            self.flush()

    def appender(self, topic_id: int) -> Callable[[int, bytes, int], None]:
        """``append(log_time_ns, data, publish_time_ns)`` for topic ``topic_id``: :meth:`write`
        for the recorder's hot path. A full chunk is handed over at once; an old one only by
        :meth:`flush_if_due` (call it at least every ``flush_interval / 2``)."""
        mcap = self._require_open()
        if not 0 < topic_id <= len(self._topics):
            raise BagWriterError(f"unknown topic id {topic_id} in bag {self.path}")
        add, chunk_size = mcap.add_message, self.chunk_size

        def append(log_time_ns: int, data: bytes, publish_time_ns: int) -> None:
            if self._mcap is not mcap:
                raise BagWriterError(f"bag {self.path} is not open")
            add(topic_id, log_time_ns, data, publish_time_ns, 0)
            if mcap.pending >= chunk_size:
                self.flush()
            elif self._flush_deadline == _NEVER:
                self._flush_deadline = time.monotonic() + self.flush_interval

        return append

    def flush(self) -> None:
        """Hand the chunk being collected (if any) over to be written (a worker thread writes
        it to the OS at once, unless ``threaded`` is False: then it is written here)."""
        mcap = self._require_open()
        try:
            mcap.flush()
        except OSError as error:
            raise BagWriterError(f"cannot write bag {self.path}: {error}") from None
        self._flush_deadline = float("inf")

    def sync(self) -> None:
        """Wait until every chunk handed over is in the file (what a SIGKILL now would keep)."""
        try:
            self._require_open().sync()
        except OSError as error:
            raise BagWriterError(f"cannot write bag {self.path}: {error}") from None

    def flush_if_due(self) -> bool:
        """Flush if the collected chunk is older than ``flush_interval``; True if it flushed.

        Call it from a timer so that a quiet period does not keep messages in memory.
        """
        if self._mcap is not None and time.monotonic() >= self._flush_deadline:
            self.flush()
            return True
        return False

    def _require_open(self) -> McapFileWriter:
        if self._mcap is None:
            raise BagWriterError(f"bag {self.path} is not open")
        return self._mcap

    # -- state ------------------------------------------------------------------------------
    @property
    def message_count(self) -> int:
        return self._mcap.message_count if self._mcap is not None else self._closed_count

    @property
    def topics(self) -> dict[str, TopicRecord]:
        """Topics registered so far, by name."""
        return dict(self._by_name)

    def counts(self) -> dict[str, int]:
        """Messages written per topic."""
        if self._mcap is None:
            return {t.name: t.message_count for t in self._topics}
        written = self._mcap.channel_counts
        return {t.name: written[t.channel_id] for t in self._topics}

    def summary(self) -> BagSummary:
        """Counts and time span of what has been written."""
        count = self.message_count
        if self._mcap is not None:
            start, end = self._mcap.time_span
        else:
            start, end = self._closed_span
        return BagSummary(
            self.path, count, start if count else 0, end if count else 0, self.counts()
        )
