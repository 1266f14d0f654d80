"""A lean MCAP file writer for the recorder's hot path (the MCAP format, written from its spec).

The ``mcap`` package's writer builds a Python record object per message (about 4 us each
here); the recorder of a composed lockstep run writes 2,400 messages per second of wall time at
1x and ten times that at 10x, so this writer appends each message record to the open chunk with
one ``struct.pack`` and keeps the chunk's message index in flat lists. A full chunk is
compressed and written by a worker thread (:class:`ChunkWorker`: ``zstd`` and the file write
release the GIL, so they run beside the loop), in the order it was handed over.

The file it writes is a standard MCAP file (magic, header, chunks with their message indexes,
metadata, data end, then a summary with schemas, channels, statistics, chunk and metadata
indexes and summary offsets, footer, magic), as the ``mcap`` package writes it: schemas and
channels inside the chunk where they are first used, so a stream reader of a file cut short
(``bag repair``) finds them before their messages.
"""

from __future__ import annotations

import queue
import struct
import threading
import zlib
from collections.abc import Callable, Mapping
from typing import Any, BinaryIO

MAGIC = b"\x89MCAP0\r\n"

HEADER, FOOTER, SCHEMA, CHANNEL, MESSAGE, CHUNK, MESSAGE_INDEX, CHUNK_INDEX = range(1, 9)
STATISTICS, METADATA, METADATA_INDEX, SUMMARY_OFFSET, DATA_END = 0x0B, 0x0C, 0x0D, 0x0E, 0x0F

_MESSAGE = struct.Struct("<BQHIQQ")  # opcode, length, channel, sequence, log time, publish time
_MESSAGE_FIXED = 2 + 4 + 8 + 8
_RECORD = struct.Struct("<BQ")
_U16, _U32, _U64 = struct.Struct("<H"), struct.Struct("<I"), struct.Struct("<Q")


def _string(text: str) -> bytes:
    data = text.encode()
    return _U32.pack(len(data)) + data


def _string_map(entries: Mapping[str, str]) -> bytes:
    body = b"".join(_string(k) + _string(v) for k, v in entries.items())
    return _U32.pack(len(body)) + body


def record(opcode: int, body: bytes) -> bytes:
    """One MCAP record: opcode, length, body."""
    return _RECORD.pack(opcode, len(body)) + body


def compressor(name: str) -> Callable[[bytes], bytes]:
    """The chunk compression ``name`` (``zstd``, ``lz4`` or ``""``) as a function."""
    if name == "zstd":
        import zstandard

        return zstandard.ZstdCompressor().compress
    if name == "lz4":
        import lz4.frame  # type: ignore[import-untyped]

        return lz4.frame.compress
    if name == "":
        return bytes
    raise ValueError(f"unknown chunk compression {name!r}")


#: Chunks (64 KiB each by default) handed to the worker and not written yet, at most: a loop
#: that makes chunks faster than they are compressed and written waits for the worker then,
#: instead of holding an ever longer queue in memory.
MAX_PENDING = 32


class ChunkWorker:
    """Writes what it is handed (record bytes, or a finished chunk to compress) to ``file`` in
    order, in a thread of its own with at most :data:`MAX_PENDING` items waiting (or at once
    with ``threaded`` False); keeps the file offset and the chunk indexes. The first write
    error is kept and raised by :meth:`check`."""

    def __init__(self, file: BinaryIO, compression: str, threaded: bool) -> None:
        self._file = file
        self.compression = compression
        self._compress = compressor(compression)
        self.offset = 0
        self.chunk_indexes: list[bytes] = []
        self.metadata_indexes: list[bytes] = []
        self.error: BaseException | None = None
        self._queue: queue.Queue[tuple[str, Any] | None] | None = None
        self._thread: threading.Thread | None = None
        if threaded:
            self._queue = queue.Queue(maxsize=MAX_PENDING)
            self._thread = threading.Thread(target=self._run, name="bag_chunks", daemon=True)
            self._thread.start()

    def put(self, kind: str, item: Any) -> None:
        """Write ``item`` (``raw`` bytes, a ``chunk`` tuple, or ``metadata`` record and name)."""
        self.check()
        if self._queue is None:
            self._do(kind, item)
        else:
            self._queue.put((kind, item))

    def sync(self) -> None:
        """Wait until everything handed over is written (then :meth:`check`)."""
        if self._queue is not None:
            done = threading.Event()
            self._queue.put(("event", done))
            done.wait()
        self.check()

    def check(self) -> None:
        """Raise the first error the writes met."""
        if self.error is not None:
            raise self.error

    def close(self) -> None:
        """Write everything handed over, stop the thread, then :meth:`check`."""
        if self._queue is not None and self._thread is not None:
            self._queue.put(None)
            self._thread.join()
            self._queue = None
            self._thread = None
        self.check()

    def write_now(self, data: bytes) -> None:
        """Write ``data`` in the calling thread (after :meth:`close`)."""
        self._do("raw", data)

    def _run(self) -> None:
        assert self._queue is not None
        while (job := self._queue.get()) is not None:
            if job[0] == "event":  # a sync: answered after an error too
                job[1].set()
            elif self.error is None:
                try:
                    self._do(*job)
                except BaseException as error:  # handed to the writer's thread
                    self.error = error

    def _write(self, data: bytes) -> None:
        self._file.write(data)
        self.offset += len(data)

    def _do(self, kind: str, item: Any) -> None:
        if kind == "event":
            item.set()
            return
        if kind == "raw":
            self._write(item)
        elif kind == "metadata":
            data, name = item
            start = self.offset
            self._write(data)
            self.metadata_indexes.append(
                record(METADATA_INDEX, _U64.pack(start) + _U64.pack(len(data)) + _string(name))
            )
        else:
            self._write_chunk(*item)
        self._file.flush()

    def _write_chunk(
        self, records: bytes, start: int, end: int, indexes: dict[int, list[int]]
    ) -> None:
        compressed = self._compress(records)
        crc = zlib.crc32(records)
        chunk_start = self.offset
        body = (
            struct.pack("<QQQI", start, end, len(records), crc)
            + _string(self.compression)
            + _U64.pack(len(compressed))
        )
        self._write(_RECORD.pack(CHUNK, len(body) + len(compressed)) + body)
        self._write(compressed)
        chunk_length = self.offset - chunk_start
        offsets = []
        index_start = self.offset
        for channel, entries in indexes.items():
            offsets.append(_U16.pack(channel) + _U64.pack(self.offset))
            pairs = struct.pack(f"<{len(entries)}Q", *entries)
            self._write(record(MESSAGE_INDEX, _U16.pack(channel) + _U32.pack(len(pairs)) + pairs))
        offsets_map = b"".join(offsets)
        self.chunk_indexes.append(
            record(
                CHUNK_INDEX,
                struct.pack("<QQQQ", start, end, chunk_start, chunk_length)
                + _U32.pack(len(offsets_map))
                + offsets_map
                + _U64.pack(self.offset - index_start)
                + _string(self.compression)
                + _U64.pack(len(compressed))
                + _U64.pack(len(records)),
            )
        )


class McapFileWriter:
    """Writes one MCAP file to ``file`` (see the module doc); chunks are cut by the caller
    (:meth:`flush`), never by size here.

    Parameters
    ----------
    file : binary file
        Open for writing, at its start.
    compression : str
        ``zstd``, ``lz4`` or ``""`` (none).
    threaded : bool
        Compress and write the chunks in a worker thread.
    """

    def __init__(self, file: BinaryIO, compression: str = "zstd", threaded: bool = True) -> None:
        self._worker = ChunkWorker(file, compression, threaded)
        self._chunk = bytearray()
        self._index: dict[int, list[int]] = {}
        self._chunk_start = 0
        self._chunk_end = 0
        self._chunk_messages = 0
        self._schemas: list[bytes] = []
        self._channels: list[bytes] = []
        self.channel_counts: dict[int, int] = {}
        self.message_count = 0
        self._flushed_span: tuple[int, int] | None = None  # log times of the chunks handed over
        self._metadata = 0
        self._chunks = 0

    @property
    def time_span(self) -> tuple[int, int]:
        """Earliest and latest log time written (0, 0 before the first message): those of the
        chunks handed over and of the open one."""
        spans = [self._flushed_span] if self._flushed_span is not None else []
        if self._chunk_messages:
            spans.append((self._chunk_start, self._chunk_end))
        if not spans:
            return (0, 0)
        return min(start for start, _ in spans), max(end for _, end in spans)

    @property
    def pending(self) -> int:
        """Bytes of records in the open chunk."""
        return len(self._chunk)

    def start(self, profile: str, library: str) -> None:
        """Magic and header."""
        self._worker.put("raw", MAGIC + record(HEADER, _string(profile) + _string(library)))

    def add_schema(self, name: str, encoding: str, data: bytes) -> int:
        """Register a schema; its id."""
        schema_id = len(self._schemas) + 1
        body = _U16.pack(schema_id) + _string(name) + _string(encoding)
        rec = record(SCHEMA, body + _U32.pack(len(data)) + data)
        self._schemas.append(rec)
        self._chunk += rec
        return schema_id

    def add_channel(
        self, topic: str, message_encoding: str, schema_id: int, metadata: Mapping[str, str]
    ) -> int:
        """Register a channel; its id (1, 2, ... in order)."""
        channel_id = len(self._channels) + 1
        body = _U16.pack(channel_id) + _U16.pack(schema_id) + _string(topic)
        rec = record(CHANNEL, body + _string(message_encoding) + _string_map(metadata))
        self._channels.append(rec)
        self.channel_counts[channel_id] = 0
        self._chunk += rec
        return channel_id

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        """A metadata record (outside chunks: the open chunk is written first)."""
        self.flush()
        self._worker.put("metadata", (record(METADATA, _string(name) + _string_map(data)), name))
        self._metadata += 1

    def add_message(
        self, channel_id: int, log_time: int, data: bytes, publish_time: int, sequence: int = 0
    ) -> None:
        """Append one message to the open chunk."""
        chunk = self._chunk
        entries = self._index.get(channel_id)
        if entries is None:
            entries = self._index[channel_id] = []
        entries.append(log_time)
        entries.append(len(chunk))
        chunk += _MESSAGE.pack(
            MESSAGE, _MESSAGE_FIXED + len(data), channel_id, sequence, log_time, publish_time
        )
        chunk += data
        self.channel_counts[channel_id] += 1
        if self._chunk_messages == 0:
            self._chunk_start = self._chunk_end = log_time
        elif log_time < self._chunk_start:
            self._chunk_start = log_time
        elif log_time > self._chunk_end:
            self._chunk_end = log_time
        self._chunk_messages += 1
        self.message_count += 1

    def flush(self) -> None:
        """Hand the open chunk (if any) over to be compressed and written."""
        self._worker.check()
        if not self._chunk:
            return
        self._worker.put(
            "chunk", (bytes(self._chunk), self._chunk_start, self._chunk_end, self._index)
        )
        self._flushed_span = self.time_span
        self._chunks += 1
        self._chunk = bytearray()
        self._index = {}
        self._chunk_messages = 0

    def sync(self) -> None:
        """Wait until every chunk handed over (:meth:`flush`) is in the file."""
        self._worker.sync()

    def finish(self) -> None:
        """The last chunk, data end, summary, footer and magic; waits for every write."""
        self.flush()
        self._worker.put("raw", record(DATA_END, _U32.pack(0)))
        self._worker.close()
        worker = self._worker
        summary_start = worker.offset
        groups: list[tuple[int, bytes]] = [
            (SCHEMA, b"".join(self._schemas)),
            (CHANNEL, b"".join(self._channels)),
            (STATISTICS, record(STATISTICS, self._statistics())),
            (CHUNK_INDEX, b"".join(worker.chunk_indexes)),
            (METADATA_INDEX, b"".join(worker.metadata_indexes)),
        ]
        summary = bytearray()
        offsets = bytearray()
        for opcode, data in groups:
            if data:
                offsets += record(
                    SUMMARY_OFFSET,
                    bytes([opcode])
                    + _U64.pack(summary_start + len(summary))
                    + _U64.pack(len(data)),
                )
                summary += data
        offset_start = summary_start + len(summary)
        summary += offsets
        footer_head = _RECORD.pack(FOOTER, 20) + _U64.pack(summary_start) + _U64.pack(offset_start)
        crc = zlib.crc32(footer_head, zlib.crc32(summary))
        worker.write_now(bytes(summary) + footer_head + _U32.pack(crc) + MAGIC)

    def abandon(self) -> None:
        """Stop without a summary (the file is left to ``bag repair``)."""
        self._worker.close()

    def _statistics(self) -> bytes:
        counts = b"".join(
            _U16.pack(channel) + _U64.pack(count) for channel, count in self.channel_counts.items()
        )
        return (
            _U64.pack(self.message_count)
            + _U16.pack(len(self._schemas))
            + struct.pack("<IIII", len(self._channels), 0, self._metadata, self._chunks)
            + _U64.pack(self.time_span[0])
            + _U64.pack(self.time_span[1])
            + _U32.pack(len(counts))
            + counts
        )
