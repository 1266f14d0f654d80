"""The lean MCAP writer: files every reader opens, equal in content to the mcap package's."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from mcap.reader import NonSeekingReader, make_reader
from mcap.writer import CompressionType, Writer

from servo_sil.bag.mcap_writer import McapFileWriter

#: (channel, log time, data): three channels, out-of-order times, an empty message.
MESSAGES = [
    (1 + k % 3, 1_000 * k + (500 if k % 7 == 0 else 0), bytes([k % 256]) * (k % 50))
    for k in range(2_000)
]
CHANNELS = [("/a", {"q": "1"}), ("/b", {}), ("/c", {"offered_qos_profiles": "- depth: 1"})]


def write_records(
    writer: Any,
    add_schema: Callable[..., int],
    add_channel: Callable[..., int],
    flush_every: int = 0,
) -> None:
    """The test's records through either writer's API (``add_schema``, ``add_channel``: its
    methods of those names); ours hands a chunk over every ``flush_every`` messages."""
    writer.start("ros2", "test")
    writer.add_metadata("first", {"k": "v"})
    schema = add_schema("pkg/msg/T", "ros2msg", b"int32 x")
    for topic, metadata in CHANNELS:
        add_channel(topic, "cdr", schema, metadata)
    for i, (channel, log_time, data) in enumerate(MESSAGES):
        writer.add_message(channel, log_time, data, log_time + 1, i)
        if flush_every and i % flush_every == flush_every - 1:
            writer.flush()
    writer.add_metadata("last", {"n": str(len(MESSAGES))})
    writer.finish()


def write_lean(path: Path, compression: str, threaded: bool, chunk_every: int) -> None:
    with open(path, "wb") as file:
        writer = McapFileWriter(file, compression, threaded)
        write_records(writer, writer.add_schema, writer.add_channel, chunk_every)


def write_reference(path: Path, compression: CompressionType) -> None:
    with open(path, "wb") as file:
        writer = Writer(file, compression=compression)
        write_records(writer, writer.register_schema, writer.register_channel)


def contents(path: Path, seeking: bool) -> list[tuple[str, int, int, int, bytes]]:
    with open(path, "rb") as file:
        reader = make_reader(file, validate_crcs=True) if seeking else NonSeekingReader(file)
        return [
            (channel.topic, m.log_time, m.publish_time, m.sequence, m.data)
            for _s, channel, m in reader.iter_messages(log_time_order=seeking)
        ]


@pytest.mark.parametrize(("compression", "reference"), [
    ("zstd", CompressionType.ZSTD), ("lz4", CompressionType.LZ4), ("", CompressionType.NONE),
])  # fmt: skip
@pytest.mark.parametrize("threaded", [True, False])
def test_same_content_as_the_mcap_package(
    tmp_path: Path, compression: str, reference: CompressionType, threaded: bool
) -> None:
    lean, ours = tmp_path / "lean.mcap", tmp_path / "ref.mcap"
    write_lean(lean, compression, threaded, chunk_every=300)
    write_reference(ours, reference)
    for seeking in (True, False):
        assert contents(lean, seeking) == contents(ours, seeking)


def test_summary_indexes_and_statistics(tmp_path: Path) -> None:
    path = tmp_path / "lean.mcap"
    write_lean(path, "zstd", True, chunk_every=300)
    with open(path, "rb") as file:
        reader = make_reader(file, validate_crcs=True)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        stats = summary.statistics
        assert stats.message_count == len(MESSAGES)
        assert stats.channel_message_counts == {
            c: sum(m[0] == c for m in MESSAGES) for c in (1, 2, 3)
        }
        assert stats.message_start_time == min(m[1] for m in MESSAGES)
        assert stats.message_end_time == max(m[1] for m in MESSAGES)
        assert stats.chunk_count == len(summary.chunk_indexes) == -(-len(MESSAGES) // 300)
        assert {c.topic: c.metadata for c in summary.channels.values()} == dict(CHANNELS)
        assert [m.name for m in reader.iter_metadata()] == ["first", "last"]
        # log_time_order reads through the chunk indexes and the message indexes
        times = [m.log_time for _s, _c, m in reader.iter_messages(log_time_order=True)]
        assert times == sorted(m[1] for m in MESSAGES)
        # a time window is served from the chunk indexes
        window = list(reader.iter_messages(start_time=500_000, end_time=600_000))
        assert {m.log_time for *_x, m in window} == {
            m[1] for m in MESSAGES if 500_000 <= m[1] < 600_000
        }


def test_a_write_error_is_raised_by_the_writer(tmp_path: Path) -> None:
    class Full:
        def write(self, data: bytes) -> int:
            raise OSError(28, "No space left on device")

        def flush(self) -> None:
            pass

    writer = McapFileWriter(Full(), "zstd", threaded=True)  # type: ignore[arg-type]
    writer.start("ros2", "test")
    with pytest.raises(OSError, match="No space left"):
        writer.sync()
