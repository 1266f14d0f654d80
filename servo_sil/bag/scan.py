"""Walk an MCAP file record by record, surviving damage: every intact chunk, each damaged one named.

The ``mcap`` and ``rosbags`` readers stop at the first bad record (a CRC mismatch, a zstd error,
a cut-off file). :func:`scan` reads the file itself: it parses each top-level record, opens each
chunk (CRC checked), and when a record or chunk is damaged it yields a :class:`Damage` (where,
which log times, why) and resynchronises on the next record that parses as a plausible chunk
header, so every intact chunk after a damaged one is still read. A file whose magic or header
record is damaged is walked from its first intact chunk (found by its structure, checked by its
CRC); only a file with neither is "not an MCAP file". ``bag repair``, the bag reader
(plot, replay, ``bag info``) and the loaders use it.

What it yields, in file order: the :class:`~mcap.records.Schema`, ``Channel``, ``Metadata`` and
``Message`` records (those inside chunks unpacked, messages of one chunk in log-time order),
:class:`Damage` entries, and at the end one :class:`ScanEnd` saying how the file ended.
"""

from __future__ import annotations

import heapq
import io
import mmap
import os
import struct
from collections.abc import Iterator
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import Any

MCAP_MAGIC = b"\x89MCAP0\r\n"

# Opcodes of the MCAP specification.
HEADER, FOOTER, SCHEMA, CHANNEL, MESSAGE, CHUNK = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
METADATA, DATA_END = 0x0C, 0x0F
KNOWN_OPCODES = frozenset(range(0x01, 0x10))
COMPRESSIONS = ("", "zstd", "lz4")
_U64 = struct.Struct("<Q")
_U32 = struct.Struct("<I")


class NotMcapError(Exception):
    """The file does not start with the MCAP magic: it is not an MCAP file at all."""


@dataclass(frozen=True)
class Damage:
    """A damaged stretch of the file: skipped, with what it concerned."""

    offset: int
    length: int
    reason: str
    chunk: int | None = None
    start_ns: int | None = None
    end_ns: int | None = None

    def describe(self, path: Path | str = "", origin_ns: int | None = None) -> str:
        """``chunk 3 (bytes 1200-3400, log time 21:26:15.123 to 21:26:15.223, 1.100-1.200 s
        into the bag): reason``; ``origin_ns`` is the bag's first log time."""
        where = f"chunk {self.chunk}" if self.chunk is not None else "record"
        span = f"bytes {self.offset}-{self.offset + self.length}"
        times = ""
        if self.start_ns is not None and self.end_ns is not None and _plausible(self.start_ns):
            times = f", log time {_clock(self.start_ns)} to {_clock(self.end_ns)}"
            if origin_ns and self.end_ns >= self.start_ns >= origin_ns:
                times += (
                    f", {(self.start_ns - origin_ns) / 1e9:.3f}-"
                    f"{(self.end_ns - origin_ns) / 1e9:.3f} s into the bag"
                )
        prefix = f"{path}: " if path else ""
        return f"{prefix}{where} ({span}{times}) is damaged: {self.reason}"


@dataclass(frozen=True)
class ChunkEnd:
    """End of a chunk whose header parsed (intact or damaged): the log times it spans."""

    start_ns: int
    end_ns: int


@dataclass(frozen=True)
class ScanEnd:
    """How the walk ended: ``finished`` (footer found) or why not, and where."""

    finished: bool
    reason: str
    offset: int


def _plausible(ns: int) -> bool:
    return 0 < ns < 2**62


#: Log times below this (1973) are a simulation timeline (seconds from t = 0), not a wall clock.
WALL_CLOCK_FROM_NS = 100_000_000 * 1_000_000_000


def _clock(ns: int) -> str:
    if ns < WALL_CLOCK_FROM_NS:
        return f"t = {ns / 1e9:.3f} s"
    return datetime.fromtimestamp(ns / 1e9).strftime("%H:%M:%S.%f")[:-3]


def check_magic(path: Path) -> str | None:
    """None if ``path`` starts with the MCAP magic; else what is damaged, if intact chunks follow.

    A file whose magic or header record is damaged but which holds an intact chunk (found by its
    record structure and checked by its CRC) is a damaged MCAP file: the description says so.
    Raises :class:`NotMcapError` when there is neither magic nor an intact chunk.
    """
    with open(path, "rb") as stream:
        head = stream.read(len(MCAP_MAGIC))
        if head == MCAP_MAGIC:
            return None
        if head:
            data = mmap.mmap(stream.fileno(), 0, access=mmap.ACCESS_READ)
            try:
                start = _first_intact_chunk(data, len(data))
            finally:
                data.close()
            if start is not None:
                return _header_damage(head, start).reason
    what = "an empty file" if not head else f"it starts with {head[:8]!r}"
    raise NotMcapError(
        f"{path} is not an MCAP file ({what}: no MCAP magic and no intact MCAP chunk in it)"
    )


def _header_damage(head: bytes, start: int) -> Damage:
    return Damage(
        0,
        start,
        f"the MCAP magic or header is damaged (the file starts with {head[:8]!r}); every"
        f" record from the first intact chunk (byte {start}) on is read",
    )


def _first_intact_chunk(data: Any, size: int) -> int | None:
    """Offset of the first chunk record whose structure and CRC check out, None if none."""
    pos = -1
    while True:
        pos = _resync(data, pos, size)
        if pos >= size:
            return None
        header = _chunk_header(data, pos, size)
        if header is not None and _chunk_intact(data, pos, header[0]):
            return pos


def _chunk_intact(data: Any, pos: int, end: int) -> bool:
    """Whether the chunk record at ``pos`` decompresses and matches its CRC."""
    from mcap.stream_reader import breakup_chunk

    try:
        breakup_chunk(_parse(CHUNK, bytes(data[pos + 9 : end])), validate_crc=True)
    except Exception:  # CRC, zstd, struct, value errors: not an intact chunk
        return False
    return True


def _chunk_header(data: Any, pos: int, size: int) -> tuple[int, int, int] | None:
    """(record end, start_ns, end_ns) if a plausible chunk record starts at ``pos``."""
    if pos + 9 + 40 > size or data[pos] != CHUNK:
        return None
    length = _U64.unpack_from(data, pos + 1)[0]
    end = pos + 9 + length
    if end > size or length < 40:
        return None
    body = pos + 9
    start_ns, end_ns, uncompressed = struct.unpack_from("<QQQ", data, body)
    comp_len = _U32.unpack_from(data, body + 28)[0]
    if comp_len > 4 or end_ns < start_ns or uncompressed > 1 << 36:
        return None
    compression = bytes(data[body + 32 : body + 32 + comp_len]).decode("ascii", "replace")
    if compression not in COMPRESSIONS:
        return None
    records_len = _U64.unpack_from(data, body + 32 + comp_len)[0]
    if body + 40 + comp_len + records_len != end:
        return None
    return end, start_ns, end_ns


def _resync(data: Any, pos: int, size: int) -> int:
    """Offset of the next plausible chunk record after ``pos``, or ``size`` if none."""
    while True:
        pos = data.find(bytes([CHUNK]), pos + 1)
        if pos < 0:
            return size
        if _chunk_header(data, pos, size) is not None:
            return pos


def _parse(opcode: int, body: bytes) -> Any:
    """A top-level record parsed by the ``mcap`` library (None for records skipped here)."""
    from mcap.data_stream import ReadDataStream
    from mcap.records import Channel, Chunk, Message, Metadata, Schema

    stream = ReadDataStream(io.BytesIO(body))
    if opcode == SCHEMA:
        return Schema.read(stream)
    if opcode == CHANNEL:
        return Channel.read(stream)
    if opcode == MESSAGE:
        return Message.read(stream, len(body))
    if opcode == CHUNK:
        return Chunk.read(stream)
    if opcode == METADATA:
        return Metadata.read(stream)
    return None


def scan(path: str | os.PathLike[str], ordered: bool = False) -> Iterator[Any]:
    """Walk ``path`` (see the module docstring); raises :class:`NotMcapError` for a non-MCAP.

    With ``ordered``, messages come in log-time order across chunks too (chunks may overlap in
    time): a first pass reads only the chunk headers, and a message is held back until no later
    chunk can start before it, so memory is bounded by the overlap, not by the file.
    """
    path = Path(path)
    if not ordered:
        yield from _scan(path, decode=True)
        return
    from mcap.records import Message

    starts = [r.start_ns for r in _scan(path, decode=False) if isinstance(r, ChunkEnd)]
    later_start = [2**63] * (len(starts) + 1)  # min start of the chunks after chunk i
    for i in range(len(starts) - 1, -1, -1):
        later_start[i] = min(starts[i], later_start[i + 1])
    held: list[tuple[int, int, Any]] = []
    count = chunk = 0
    for record in _scan(path, decode=True):
        if isinstance(record, Message):
            heapq.heappush(held, (record.log_time, count, record))
            count += 1
            continue
        if isinstance(record, ChunkEnd):
            chunk += 1
            limit = later_start[min(chunk, len(starts))]
            while held and held[0][0] < limit:
                yield heapq.heappop(held)[2]
            continue
        if isinstance(record, ScanEnd):
            while held:
                yield heapq.heappop(held)[2]
        yield record
    while held:
        yield heapq.heappop(held)[2]


def _scan(path: Path, decode: bool) -> Iterator[Any]:
    from mcap.stream_reader import breakup_chunk

    with open(path, "rb") as stream:
        head = stream.read(len(MCAP_MAGIC))
        size = os.fstat(stream.fileno()).st_size
        if head == MCAP_MAGIC and size <= len(MCAP_MAGIC):
            yield ScanEnd(False, "the file ends after its magic: nothing was written", size)
            return
        if not head:
            check_magic(path)  # raises NotMcapError (an empty file)
        data = mmap.mmap(stream.fileno(), 0, access=mmap.ACCESS_READ)
        try:
            start = len(MCAP_MAGIC)
            if head != MCAP_MAGIC:
                first = _first_intact_chunk(data, size)
                if first is None:
                    check_magic(path)  # raises NotMcapError
                    return
                start = first
                yield _header_damage(head, start)
            yield from _walk(data, size, breakup_chunk if decode else None, start)
        finally:
            data.close()


def _walk(data: Any, size: int, breakup: Any, pos: int) -> Iterator[Any]:
    """The records of the file from ``pos``; ``breakup`` None: chunk headers only (no
    decompression)."""
    from mcap.records import Message

    chunk_number = -1
    # The first record stepped over since the last intact chunk: a record is checked only by
    # what follows it, so after damage the search for the next chunk starts there.
    suspect: int | None = None
    while True:
        if pos + 9 > size:
            reason = "the file ends without a footer (the recording did not finish)"
            yield ScanEnd(False, reason, pos)
            return
        opcode = data[pos]
        length = _U64.unpack_from(data, pos + 1)[0]
        end = pos + 9 + length
        if opcode not in KNOWN_OPCODES or end > size:
            origin = pos if suspect is None else suspect
            nxt = _resync(data, origin, size)
            if nxt >= size and opcode == CHUNK:  # the last chunk, cut off: an unfinished file
                yield ScanEnd(
                    False,
                    f"chunk {chunk_number + 1} is cut off at byte {size} (the"
                    " recording did not finish)",
                    pos,
                )
                return
            if nxt >= size and opcode in KNOWN_OPCODES:  # the last record, cut off
                yield ScanEnd(
                    False,
                    f"the file ends inside a record at byte {size} (the recording did not finish)",
                    pos,
                )
                return
            why = (
                f"unknown record type 0x{opcode:02x}"
                if opcode not in KNOWN_OPCODES
                else "a record longer than the file"
            )
            start = pos if nxt > pos else origin
            yield Damage(start, nxt - start, why)
            suspect = None
            if nxt >= size:
                yield ScanEnd(False, "no intact record after the damage", size)
                return
            pos = nxt
            continue
        if opcode == FOOTER:
            yield ScanEnd(True, "footer", pos)
            return
        if opcode == CHUNK:
            chunk_number += 1
            header = _chunk_header(data, pos, size)
            if header is not None and breakup is None:
                yield ChunkEnd(header[1], header[2])
                pos, suspect = end, None
                continue
            try:
                if header is None:
                    raise ValueError("malformed chunk header")
                chunk = _parse(opcode, bytes(data[pos + 9 : end]))
                records = breakup(chunk, validate_crc=True)
            except Exception as error:  # CRC, zstd, struct, value errors: a damaged chunk
                start_ns, end_ns = (header[1], header[2]) if header else (None, None)
                reason = str(error) or type(error).__name__
                if "crc" in reason.lower() or "checksum" in reason.lower():
                    reason = f"checksum mismatch ({reason})"
                if header is None:
                    origin = pos if suspect is None else suspect
                    nxt = _resync(data, origin, size)
                    start = pos if nxt > pos else origin
                    yield Damage(start, nxt - start, reason, chunk_number)
                    pos, suspect = nxt, None
                    continue
                yield Damage(pos, end - pos, reason, chunk_number, start_ns, end_ns)
                yield ChunkEnd(header[1], header[2])
                pos, suspect = end, None
                continue
            yield from (r for r in records if not isinstance(r, Message))
            yield from sorted(
                (r for r in records if isinstance(r, Message)), key=lambda m: m.log_time
            )
            yield ChunkEnd(header[1], header[2])
            pos, suspect = end, None
            continue
        if opcode in (SCHEMA, CHANNEL, MESSAGE, METADATA) and breakup is not None:
            try:
                record = _parse(opcode, bytes(data[pos + 9 : end]))
            except Exception as error:
                origin = pos if suspect is None else suspect
                nxt = _resync(data, origin, size)
                start = pos if nxt > pos else origin
                yield Damage(start, nxt - start, f"unreadable record ({error})")
                suspect = None
                pos = nxt
                continue
            if record is not None:
                yield record
        if suspect is None:
            suspect = pos
        pos = end
