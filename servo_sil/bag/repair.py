"""``bag repair``: turn what a killed recording left into a finalised, readable bag.

After SIGKILL (or a power cut) the MCAP file has no summary or footer and the folder has no
``metadata.yaml``. Every chunk written completely is still intact: the file is streamed record by
record (chunk CRCs checked) up to the first incomplete or damaged record, and the messages
recovered are written, with their original log/publish times, bytes, topics, QoS, schemas and run
settings, to a new MCAP file with a proper summary and a ``metadata.yaml``.

Semantics
---------
In place (default): ``DIR/NAME.mcap`` is renamed ``DIR/NAME.mcap.damaged`` (kept unless
``keep_damaged=False``) and the repaired ``DIR/NAME.mcap`` plus ``DIR/metadata.yaml`` take its
place, so every tool opens ``DIR`` as before. With ``output``, a new bag folder is written there
and ``DIR`` is left untouched. An intact bag is left alone (:attr:`RepairReport.needed` False).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from servo_sil.bag.errors import BagError
from servo_sil.bag.reader import metadata_problem
from servo_sil.bag.scan import Damage, NotMcapError, ScanEnd, check_magic, scan
from servo_sil.bag.schemas import MessageDefinition, message_definition
from servo_sil.bag.writer import (
    CUSTOM_DATA_RECORD,
    METADATA_FILE,
    SETTINGS_RECORD,
    BagWriter,
)
from servo_sil.locks import locked_by

DAMAGED_SUFFIX = ".damaged"


class BagRepairError(BagError):
    """The bag cannot be repaired (nothing there, not an MCAP file, target exists)."""


@dataclass
class RepairReport:
    """What a repair found and recovered."""

    path: Path
    needed: bool
    reason: str
    recovered: dict[str, int] = field(default_factory=dict)
    start_ns: int = 0
    end_ns: int = 0
    bytes_total: int = 0
    bytes_dropped: int = 0
    damaged_copy: Path | None = None
    settings_found: bool = False
    stop_reason: str = ""
    #: Every damaged chunk or record skipped (the intact chunks after it are recovered).
    damage: list[str] = field(default_factory=list)

    @property
    def message_count(self) -> int:
        return sum(self.recovered.values())


def mcap_is_intact(path: Path) -> tuple[bool, str]:
    """Whether an MCAP file is finished (footer) with every chunk intact, else what is wrong."""
    intact, problem, _ = inspect_mcap(path)
    return intact, problem


def inspect_mcap(path: Path) -> tuple[bool, str, dict[str, int]]:
    """:func:`mcap_is_intact` and the messages per topic the file holds (intact parts)."""
    from mcap.records import Channel, Message

    problems: list[str] = []
    topics: dict[int, str] = {}
    holds: dict[str, int] = {}
    for record in scan(path):
        if isinstance(record, Message) and record.channel_id in topics:
            topic = topics[record.channel_id]
            holds[topic] = holds.get(topic, 0) + 1
        elif isinstance(record, Channel):
            topics.setdefault(record.id, record.topic)
        elif isinstance(record, Damage):
            problems.append(record.describe())
        elif isinstance(record, ScanEnd) and not record.finished:
            problems.append(record.reason)
    return not problems, "; ".join(problems), holds


def find_mcap(folder: Path) -> Path:
    """The single MCAP file of a bag folder (the damaged copy of an earlier repair excluded)."""
    if not folder.exists():
        raise BagRepairError(f"no bag at {folder}: no such folder")
    if folder.is_file():
        if folder.suffix == ".mcap":
            return folder
        raise BagRepairError(f"no bag at {folder}: give the bag folder or its .mcap file")
    files = sorted(folder.glob("*.mcap"))
    if not files:
        raise BagRepairError(f"no bag at {folder}: no .mcap file in it, nothing to repair")
    if len(files) > 1:
        names = ", ".join(f.name for f in files)
        raise BagRepairError(f"bag at {folder} has several MCAP files ({names}); repair one file")
    return files[0]


def _qos_profiles(channel: Any) -> list[dict[str, Any]]:
    text = channel.metadata.get("offered_qos_profiles", "")
    if not text:
        return []
    try:
        value = yaml.safe_load(text)
    except yaml.YAMLError:
        return []
    return [dict(v) for v in value] if isinstance(value, list) else []


def _definition(schema: Any, channel: Any) -> MessageDefinition:
    if schema is None:
        raise BagRepairError(
            f"topic {channel.topic} has no schema in the file; its type cannot be rebuilt"
        )
    text = schema.data.decode("utf-8")
    type_hash = channel.metadata.get("topic_type_hash", "")
    if not text or not type_hash:
        known = message_definition(schema.name)
        return MessageDefinition(schema.name, text or known.text, type_hash or known.type_hash)
    return MessageDefinition(schema.name, text, type_hash)


def repair_bag(
    path: str | os.PathLike[str],
    *,
    output: str | os.PathLike[str] | None = None,
    keep_damaged: bool = True,
    force: bool = False,
) -> RepairReport:
    """Repair the bag at ``path`` (see the module docstring); returns what was recovered.

    ``force`` rewrites even a bag that looks intact (its metadata.yaml is regenerated).
    """
    source = find_mcap(Path(path))
    folder = source.parent
    writer_pid = locked_by(source)
    if writer_pid is not None:
        who = f"process {writer_pid}" if writer_pid else "another process"
        raise BagRepairError(
            f"{source} is still being written by {who} (a live recorder): not touching it."
            " Stop the run (Ctrl-C) and it finalises the bag itself; repair only a bag whose"
            " recorder is dead"
        )
    try:
        check_magic(source)
    except NotMcapError as error:
        raise BagRepairError(
            f"{error}: nothing to repair (even an unfinished MCAP file has its magic or chunks)"
        ) from None
    intact, problem, holds = inspect_mcap(source)
    bad_metadata = metadata_problem(folder, holds) if intact else None
    report = RepairReport(folder, True, "", bytes_total=source.stat().st_size)
    if intact and bad_metadata is None and not force and output is None:
        report.needed = False
        report.reason = (
            f"the bag is intact (MCAP file and {METADATA_FILE} checked: every chunk's checksum,"
            " the message counts)"
        )
        return report
    report.reason = (
        f"MCAP file {source.name} is not intact ({problem})"
        if not intact
        else bad_metadata or "rewrite requested"
    )
    if output is not None:
        target = Path(output)
        if target.exists() and any(target.iterdir()):
            raise BagRepairError(f"{target} exists already and is not empty; not overwriting")
        writer_path, file_name, exist_ok = target, None, False
        reading = source
    else:
        damaged = source.with_name(source.name + DAMAGED_SUFFIX)
        if damaged.exists():
            raise BagRepairError(
                f"{damaged} exists already (an earlier repair?); move it away and retry"
            )
        source.rename(damaged)
        report.damaged_copy = damaged
        writer_path, file_name, exist_ok = folder, source.name, True
        reading = damaged
    metadata = folder / METADATA_FILE
    old_metadata = metadata.with_name(METADATA_FILE + DAMAGED_SUFFIX)
    keep_metadata = output is None and bad_metadata is not None and metadata.is_file()
    if keep_metadata:
        metadata.replace(old_metadata)
    try:
        _rewrite(reading, BagWriterFactory(writer_path, file_name, exist_ok), report)
    except BaseException:
        if output is None and report.damaged_copy is not None:  # put the original back
            partial = folder / source.name
            if partial.exists():
                partial.unlink()
            report.damaged_copy.rename(source)
            report.damaged_copy = None
            if keep_metadata:
                old_metadata.replace(metadata)
        raise
    if output is None and intact and report.damaged_copy is not None:
        # Only metadata.yaml was bad: the MCAP file was intact and is rewritten whole, so the
        # copy worth keeping is the old metadata.yaml.
        report.damaged_copy.unlink()
        report.damaged_copy = old_metadata if keep_metadata else None
    if output is None and not keep_damaged and report.damaged_copy is not None:
        report.damaged_copy.unlink()
        report.damaged_copy = None
    if output is not None:
        report.path = Path(output)
    return report


@dataclass
class BagWriterFactory:
    """Opens the repaired bag's writer on first need (once the settings record was seen)."""

    path: Path
    file_name: str | None
    exist_ok: bool
    writer: BagWriter | None = None

    def get(
        self, settings: dict[str, Any] | None, custom_data: dict[str, str] | None = None
    ) -> BagWriter:
        if self.writer is None:
            self.writer = BagWriter(
                self.path,
                settings=settings,
                chunk_size=1 << 20,
                flush_interval=1e9,
                file_name=self.file_name,
                exist_ok=self.exist_ok,
            )
            for key, value in (custom_data or {}).items():
                self.writer.set_custom_data(key, value)
            self.writer.open()
        return self.writer


def _rewrite(source: Path, factory: BagWriterFactory, report: RepairReport) -> None:
    """Write every intact message of ``source`` (damaged chunks skipped, see ``bag.scan``)."""
    import json

    from mcap.records import Channel, Message, Metadata, Schema

    schemas: dict[int, Any] = {}
    channels: dict[int, Any] = {}
    topic_ids: dict[int, int] = {}
    settings: dict[str, Any] | None = None
    custom: dict[str, str] = {}
    start, end = 2**63 - 1, 0
    dropped = 0
    for record in scan(source):
        if isinstance(record, Schema):
            schemas.setdefault(record.id, record)
        elif isinstance(record, Channel):
            channels.setdefault(record.id, record)
        elif isinstance(record, Metadata) and record.name == SETTINGS_RECORD:
            try:
                settings = json.loads(record.metadata.get("settings", "null"))
                report.settings_found = True
            except ValueError:
                settings = None
            if factory.writer is not None and settings is not None:
                factory.writer.set_settings(settings)
        elif isinstance(record, Metadata) and record.name == CUSTOM_DATA_RECORD:
            custom.update(record.metadata)
        elif isinstance(record, Message):
            channel = channels.get(record.channel_id)
            if channel is None:
                continue
            writer = factory.get(settings, custom)
            if record.channel_id not in topic_ids:
                schema = schemas.get(channel.schema_id)
                definition = _definition(schema, channel)
                topic_ids[record.channel_id] = writer.add_topic(
                    channel.topic,
                    definition.msgtype,
                    offered_qos_profiles=_qos_profiles(channel),
                    definition=definition,
                )
            writer.write(
                topic_ids[record.channel_id],
                record.log_time,
                record.data,
                record.publish_time,
                record.sequence,
            )
            start, end = min(start, record.log_time), max(end, record.log_time)
        elif isinstance(record, Damage):
            report.damage.append(record.describe())
            dropped += record.length
        elif isinstance(record, ScanEnd):
            report.stop_reason = "footer" if record.finished else record.reason
            if not record.finished:
                dropped += max(0, report.bytes_total - record.offset)
    report.bytes_dropped = dropped
    writer = factory.get(settings, custom)
    summary = writer.close()
    report.recovered = summary.topics
    report.start_ns, report.end_ns = (start, end) if summary.message_count else (0, 0)
