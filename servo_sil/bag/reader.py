"""Read rosbag2 bags (any made by ``ros2 bag`` or :mod:`servo_sil.bag.writer`) via rosbags.

:func:`read_messages` yields ``(topic, log_time_ns, message)`` with rosbags' decoded messages;
:class:`BagReader` also gives the raw bytes, topics with types, counts and QoS, and the stored run
settings. A missing, unfinished or damaged bag raises :class:`BagReaderError` saying which and
what to do (``servo-sil bag repair`` for a recording that was killed).
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from servo_sil.bag.errors import BagReaderError
from servo_sil.bag.scan import Damage, NotMcapError, ScanEnd, check_magic, scan
from servo_sil.bag.schemas import typestore
from servo_sil.bag.timeline import timeline_of
from servo_sil.bag.writer import METADATA_FILE, SETTINGS_KEY


@dataclass(frozen=True)
class TopicInfo:
    """One topic of a bag."""

    name: str
    msgtype: str
    message_count: int
    offered_qos_profiles: list[dict[str, Any]] = field(default_factory=list)


@dataclass
class Integrity:
    """What a full read of a bag's files found: damaged parts, readable messages per topic."""

    damage: list[str] = field(default_factory=list)
    readable: dict[str, int] = field(default_factory=dict)


@dataclass(frozen=True)
class BagMessage:
    """One recorded message: exact CDR bytes and the time it was recorded."""

    topic: str
    msgtype: str
    log_time_ns: int
    data: bytes


def repair_hint(path: Path) -> str:
    return f"run `servo-sil bag repair {path}` to recover what it holds"


def locate_bag(path: str | os.PathLike[str]) -> Path:
    """Folder of the bag at ``path`` (the folder, its metadata.yaml or its .mcap file).

    Raises :class:`BagReaderError` with what is wrong: nothing there, not a bag, not finalised.
    """
    given = Path(path)
    if not given.exists():
        raise BagReaderError(f"no bag at {given}: no such file or folder")
    folder = given.parent if given.is_file() else given
    if given.is_file() and given.suffix not in (".mcap", ".yaml"):
        raise BagReaderError(
            f"no bag at {given}: a bag is a folder with metadata.yaml and an .mcap file"
        )
    if not (folder / METADATA_FILE).is_file():
        if any(folder.glob("*.mcap")):
            raise BagReaderError(
                f"bag at {folder} is not finalised (no {METADATA_FILE}; the recorder was"
                f" probably killed): {repair_hint(folder)}"
            )
        raise BagReaderError(f"no bag at {folder}: no {METADATA_FILE} and no .mcap file in it")
    return folder


def read_information(folder: Path) -> dict[str, Any]:
    """The ``rosbag2_bagfile_information`` mapping of ``folder/metadata.yaml``."""
    try:
        data = yaml.safe_load((folder / METADATA_FILE).read_text("utf-8"))
        return dict(data["rosbag2_bagfile_information"])
    except (OSError, yaml.YAMLError, KeyError, TypeError, ValueError) as error:
        raise BagReaderError(
            f"bag at {folder} has an unreadable {METADATA_FILE} ({error}): {repair_hint(folder)}"
        ) from None


def metadata_problem(folder: Path, holds: dict[str, int]) -> str | None:
    """What is wrong with ``folder/metadata.yaml`` (None: nothing): missing, unreadable, of the
    wrong shape, or counting other messages than the bag's files hold (``holds``: per topic)."""
    if not (folder / METADATA_FILE).is_file():
        return f"{METADATA_FILE} is missing"
    try:
        with BagReader(folder) as bag:
            counts = {name: topic.message_count for name, topic in bag.topics.items()}
    except BagReaderError as error:
        text = str(error).removesuffix(f": {repair_hint(folder)}")
        text = text.removeprefix(f"bag at {folder} ")
        return f"{METADATA_FILE} is unusable ({text})"
    for topic in sorted(set(counts) | set(holds)):
        said, held = counts.get(topic, 0), holds.get(topic, 0)
        if said != held:
            return (
                f"{METADATA_FILE} does not match the file: it counts {said} messages on {topic},"
                f" the file holds {held}"
            )
    return None


class BagReader:
    """Context-managed reader of one bag folder.

    Parameters
    ----------
    path
        The bag folder (or its ``metadata.yaml`` or ``.mcap`` file).
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = locate_bag(path)
        self.information = read_information(self.path)
        self._reader: Any = None

    def __enter__(self) -> BagReader:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def open(self) -> None:
        """Open the bag's storage and check its files."""
        from rosbags.highlevel import AnyReader, AnyReaderError

        for name in self.information.get("relative_file_paths") or []:
            if not (self.path / name).is_file():
                raise BagReaderError(
                    f"bag at {self.path} lists {name} in {METADATA_FILE} but the file is missing"
                )
        for path in self.storage_files():
            if path.suffix == ".mcap":
                try:
                    header_damage = check_magic(path)
                except NotMcapError as error:
                    raise BagReaderError(f"bag at {self.path}: {error}") from None
                except OSError as error:
                    raise BagReaderError(f"bag at {self.path} cannot be read: {error}") from None
                if header_damage is not None:
                    raise BagReaderError(
                        f"bag at {self.path}: {path.name}: {header_damage}:"
                        f" {repair_hint(self.path)}"
                    )
        try:
            reader = AnyReader([self.path], default_typestore=typestore())
            reader.open()
        except (AnyReaderError, FileNotFoundError, OSError, ValueError, KeyError) as error:
            raise BagReaderError(
                f"bag at {self.path} cannot be read ({error}): {repair_hint(self.path)}"
            ) from None
        except Exception as error:  # a damaged summary: struct, zstd, index errors
            raise BagReaderError(
                f"bag at {self.path} has a damaged summary ({type(error).__name__}: {error}):"
                f" {repair_hint(self.path)}"
            ) from None
        self._reader = reader

    def close(self) -> None:
        """Close the storage (safe to call twice)."""
        reader, self._reader = self._reader, None
        if reader is not None:
            reader.close()

    def _require(self) -> Any:
        if self._reader is None:
            raise BagReaderError(f"bag at {self.path} is not open")
        return self._reader

    # -- summary --------------------------------------------------------------------------------
    @property
    def start_ns(self) -> int:
        return int(self._require().start_time) if self.message_count else 0

    @property
    def end_ns(self) -> int:
        """Log time of the last message (ns)."""
        return int(self._require().end_time) - 1 if self.message_count else 0

    @property
    def duration_ns(self) -> int:
        return self.end_ns - self.start_ns

    @property
    def message_count(self) -> int:
        return int(self._require().message_count)

    @property
    def topics(self) -> dict[str, TopicInfo]:
        """Topics by name, in the order of the bag."""
        from rosbags.rosbag2.metadata import dump_qos_v9

        topics: dict[str, TopicInfo] = {}
        for connection in self._require().connections:
            qos = getattr(connection.ext, "offered_qos_profiles", [])
            previous = topics.get(connection.topic)
            count = connection.msgcount + (previous.message_count if previous else 0)
            topics[connection.topic] = TopicInfo(
                connection.topic,
                connection.msgtype,
                count,
                [dict(q) for q in dump_qos_v9(list(qos))],
            )
        return topics

    @property
    def custom_data(self) -> dict[str, str]:
        """The ``custom_data`` of ``metadata.yaml`` (values as text; empty when it has none)."""
        return custom_data_of(self.information)

    @property
    def timeline(self) -> str:
        """``simulation`` (log time = simulation time) or ``wall_clock`` (older bags, other
        tools); see :mod:`servo_sil.bag.timeline`."""
        return timeline_of(self.custom_data)

    @property
    def settings(self) -> dict[str, Any] | None:
        """Run settings stored by the recorder (None if the bag has none)."""
        return settings_of(self.custom_data, self.path)

    # -- messages -------------------------------------------------------------------------------
    def messages(
        self,
        topics: Iterable[str] | None = None,
        start_ns: int | None = None,
        stop_ns: int | None = None,
        on_damage: Callable[[str], None] | None = None,
    ) -> Iterator[BagMessage]:
        """Messages in log-time order; ``topics`` None = all, ``[start_ns, stop_ns)`` window.

        A damaged chunk of an MCAP file raises :class:`BagReaderError` naming the chunk and its
        log times, or, with ``on_damage``, is reported to it and skipped (every intact chunk
        after it is still read).
        """
        reader = self._require()
        wanted = None if topics is None else set(topics)
        if wanted is not None:
            unknown = wanted - {c.topic for c in reader.connections}
            if unknown:
                raise BagReaderError(
                    f"bag at {self.path} has no topic {', '.join(sorted(unknown))}; it has"
                    f" {', '.join(sorted(self.topics))}"
                )
        files = self.storage_files()
        if files and all(f.suffix == ".mcap" for f in files):
            for path in files:
                yield from self._scan_messages(path, wanted, start_ns, stop_ns, on_damage)
            return
        connections = [c for c in reader.connections if wanted is None or c.topic in wanted]
        try:
            for connection, timestamp, data in reader.messages(
                connections=connections, start=start_ns, stop=stop_ns
            ):
                yield BagMessage(connection.topic, connection.msgtype, timestamp, bytes(data))
        except BagReaderError:
            raise
        except Exception as error:  # rosbags raises several types for damaged storage
            raise BagReaderError(
                f"bag at {self.path} is damaged ({type(error).__name__}: {error}):"
                f" {repair_hint(self.path)}"
            ) from None

    def storage_files(self) -> list[Path]:
        """The bag's storage files, as ``metadata.yaml`` lists them."""
        return [self.path / name for name in self.information.get("relative_file_paths") or []]

    def _scan_messages(
        self,
        path: Path,
        wanted: set[str] | None,
        start_ns: int | None,
        stop_ns: int | None,
        on_damage: Callable[[str], None] | None,
    ) -> Iterator[BagMessage]:
        from mcap.records import Channel, Message, Schema

        types = {c.topic: c.msgtype for c in self._require().connections}
        channels: dict[int, tuple[str, str]] = {}
        schemas: dict[int, str] = {}
        try:
            for record in scan(path, ordered=True):
                if isinstance(record, Message):
                    topic, msgtype = channels.get(record.channel_id, ("", ""))
                    if not topic or (wanted is not None and topic not in wanted):
                        continue
                    if start_ns is not None and record.log_time < start_ns:
                        continue
                    if stop_ns is not None and record.log_time >= stop_ns:
                        continue
                    yield BagMessage(topic, msgtype, record.log_time, bytes(record.data))
                elif isinstance(record, Schema):
                    schemas[record.id] = record.name
                elif isinstance(record, Channel):
                    msgtype = types.get(record.topic) or schemas.get(record.schema_id, "")
                    channels.setdefault(record.id, (record.topic, msgtype))
                elif isinstance(record, Damage):
                    origin = self.start_ns
                    text = f"{record.describe(path.name, origin)}; its messages are skipped"
                    if on_damage is None:
                        raise BagReaderError(
                            f"bag at {self.path}: {text}. `servo-sil bag repair --out DIR"
                            f" {self.path}` writes a bag of every intact chunk"
                        )
                    on_damage(text)
                elif isinstance(record, ScanEnd) and not record.finished:
                    text = f"{path.name}: {record.reason}"
                    if on_damage is None:
                        raise BagReaderError(
                            f"bag at {self.path}: {text}: {repair_hint(self.path)}"
                        )
                    on_damage(text)
        except NotMcapError as error:
            raise BagReaderError(f"bag at {self.path}: {error}") from None
        except OSError as error:
            raise BagReaderError(f"bag at {self.path} cannot be read: {error}") from None

    def damage(self) -> list[str]:
        """Every damaged chunk or cut-off end of the bag's MCAP files (empty: all intact)."""
        return self.integrity().damage

    def integrity(self) -> Integrity:
        """Read every MCAP file of the bag through: what is damaged, what is readable."""
        from mcap.records import Channel, Message

        result = Integrity()
        for path in self.storage_files():
            if path.suffix != ".mcap":
                continue
            topics: dict[int, str] = {}
            try:
                for record in scan(path):
                    if isinstance(record, Message):
                        topic = topics.get(record.channel_id)
                        if topic is not None:
                            result.readable[topic] = result.readable.get(topic, 0) + 1
                    elif isinstance(record, Channel):
                        topics.setdefault(record.id, record.topic)
                    elif isinstance(record, Damage):
                        result.damage.append(record.describe(path.name, self.start_ns))
                    elif isinstance(record, ScanEnd) and not record.finished:
                        result.damage.append(f"{path.name}: {record.reason}")
            except (NotMcapError, OSError) as error:
                result.damage.append(str(error))
        return result

    def deserialize(self, message: BagMessage) -> Any:
        """Decode a message (a rosbags dataclass with the ROS field names)."""
        try:
            return self._require().deserialize(message.data, message.msgtype)
        except Exception as error:
            raise BagReaderError(
                f"message on {message.topic} at {message.log_time_ns} in {self.path} cannot be"
                f" decoded as {message.msgtype}: {error}"
            ) from None

    def decoded(
        self,
        topics: Iterable[str] | None = None,
        start_ns: int | None = None,
        stop_ns: int | None = None,
    ) -> Iterator[tuple[str, int, Any]]:
        """``(topic, log_time_ns, decoded message)`` in log-time order."""
        for message in self.messages(topics, start_ns, stop_ns):
            yield message.topic, message.log_time_ns, self.deserialize(message)


def custom_data_of(information: dict[str, Any]) -> dict[str, str]:
    """``custom_data`` of a ``rosbag2_bagfile_information`` mapping, values as text."""
    custom = information.get("custom_data")
    return {str(k): str(v) for k, v in custom.items()} if isinstance(custom, dict) else {}


def settings_of(custom_data: dict[str, str], where: Path | str) -> dict[str, Any] | None:
    """Run settings of a bag's ``custom_data`` (None if absent)."""
    text = custom_data.get(SETTINGS_KEY)
    if text is None:
        return None
    try:
        settings = json.loads(text)
    except ValueError as error:
        raise BagReaderError(f"run settings in {where} are not valid JSON: {error}") from None
    return settings if isinstance(settings, dict) else {"value": settings}


def read_messages(
    path: str | os.PathLike[str], topics: Iterable[str] | None = None
) -> Iterator[tuple[str, int, Any]]:
    """``(topic, log_time_ns, decoded message)`` of every message of a bag, in log-time order."""
    with BagReader(path) as bag:
        yield from bag.decoded(topics)


def read_settings(path: str | os.PathLike[str]) -> dict[str, Any] | None:
    """The run settings stored with a bag (None if it has none)."""
    folder = locate_bag(path)
    return settings_of(custom_data_of(read_information(folder)), folder)
