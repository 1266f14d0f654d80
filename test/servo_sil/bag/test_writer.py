"""BagWriter: round trip through both readers, exact bytes, settings, chunking, errors."""

from __future__ import annotations

import json
import time
from pathlib import Path

import bag_fixtures
import pytest
import yaml

from servo_sil.bag.errors import BagWriterError
from servo_sil.bag.writer import (
    SETTINGS_KEY,
    SETTINGS_RECORD,
    BagWriter,
    qos_profile,
)
from servo_sil.interfaces import CLOCK_TOPIC, CLOCK_TYPE, JOINT_STATE_TYPE, GraphNames

#: The graph's full topic names (root namespace).
JOINT_STATE_TOPIC = GraphNames().joint_states
REFERENCE_TOPIC = GraphNames().reference


def test_round_trip_anyreader_exact_bytes_and_values(small_bag) -> None:
    from rosbags.highlevel import AnyReader

    from servo_sil.bag.schemas import typestore

    path, content = small_bag
    seen: dict[str, list[tuple[int, bytes]]] = {t: [] for t in content}
    with AnyReader([path], default_typestore=typestore()) as reader:
        assert {c.topic: c.msgtype for c in reader.connections} == bag_fixtures.SMALL_TOPICS
        for connection, stamp, data in reader.messages():
            seen[connection.topic].append((stamp, bytes(data)))
        last_js = reader.deserialize(seen[JOINT_STATE_TOPIC][-1][1], JOINT_STATE_TYPE)
        last_ref = reader.deserialize(seen[REFERENCE_TOPIC][-1][1], bag_fixtures.REFERENCE_TYPE)
        last_clock = reader.deserialize(seen[CLOCK_TOPIC][-1][1], CLOCK_TYPE)
    assert seen == content
    assert last_js.position.tolist() == [499.0] and last_js.name == ["servo_joint"]
    assert last_js.header.frame_id == "test"
    assert last_ref.points[0].positions.tolist() == [499.0]
    assert (last_clock.clock.sec, last_clock.clock.nanosec) == (0, 499_000_000)


def test_round_trip_mcap_ros2_decoder(small_bag) -> None:
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    path, content = small_bag
    counts = dict.fromkeys(content, 0)
    with open(path / "small_0.mcap", "rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
        assert summary is not None and summary.statistics.message_count == 1500
        assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}
        assert {c.message_encoding for c in summary.channels.values()} == {"cdr"}
        for _schema, channel, message, decoded in reader.iter_decoded_messages():
            k = counts[channel.topic]
            assert message.data == content[channel.topic][k][1]
            if channel.topic == JOINT_STATE_TOPIC:
                assert list(decoded.position) == [float(k)]
            elif channel.topic == CLOCK_TOPIC:
                assert decoded.clock.nanosec == k * 1_000_000
            else:
                assert list(decoded.points[0].velocities) == [0.5 * k]
            counts[channel.topic] += 1
        qos = yaml.safe_load(summary.channels[1].metadata["offered_qos_profiles"])
        assert qos[0]["reliability"] == "reliable" and qos[0]["depth"] == 1000
        assert summary.channels[1].metadata["topic_type_hash"].startswith("RIHS01_")
    assert counts == dict.fromkeys(content, 500)


def test_metadata_yaml_and_settings_record(small_bag) -> None:
    from mcap.reader import make_reader

    path, content = small_bag
    info = yaml.safe_load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["version"] == 9 and info["storage_identifier"] == "mcap"
    assert info["relative_file_paths"] == ["small_0.mcap"]
    assert info["message_count"] == 1500
    first = min(s for msgs in content.values() for s, _ in msgs)
    last = max(s for msgs in content.values() for s, _ in msgs)
    assert info["starting_time"]["nanoseconds_since_epoch"] == first
    assert info["duration"]["nanoseconds"] == last - first
    topics = {t["topic_metadata"]["name"]: t for t in info["topics_with_message_count"]}
    assert {n: t["message_count"] for n, t in topics.items()} == dict.fromkeys(content, 500)
    profile = topics[JOINT_STATE_TOPIC]["topic_metadata"]["offered_qos_profiles"][0]
    assert profile["durability"] == "volatile" and profile["history"] == "keep_last"
    settings = json.loads(info["custom_data"][SETTINGS_KEY])
    assert settings["gains"] == [1, 2] and settings["note"] == 'it\'s "quoted"'
    with open(path / "small_0.mcap", "rb") as stream:
        records = {m.name: m.metadata for m in make_reader(stream).iter_metadata()}
    assert json.loads(records[SETTINGS_RECORD]["settings"]) == settings
    assert "message_count: 1500" in records["rosbag2"]["serialized_metadata"]


def test_out_of_order_log_times_are_read_in_order(tmp_path: Path) -> None:
    from servo_sil.bag.reader import BagReader

    stamps = [5, 1, 4, 2, 3]
    with BagWriter(tmp_path / "b") as bag:
        topic = bag.add_topic(CLOCK_TOPIC, CLOCK_TYPE)
        for k in stamps:
            bag.write(topic, k * 1_000_000, bag_fixtures.cdr(CLOCK_TYPE, k))
            bag.flush()  # one chunk each: chunks overlap in time
    with BagReader(tmp_path / "b") as bag:
        assert [m.log_time_ns for m in bag.messages()] == sorted(s * 1_000_000 for s in stamps)
        assert bag.start_ns == 1_000_000 and bag.end_ns == 5_000_000


def test_complete_chunks_reach_the_file_before_close(tmp_path: Path) -> None:
    """What a SIGKILL would leave: everything older than flush_interval is on disk."""
    from mcap.reader import NonSeekingReader

    bag = BagWriter(tmp_path / "b", chunk_size=1 << 30, flush_interval=0.05)
    bag.open()
    try:
        topic = bag.add_topic(CLOCK_TOPIC, CLOCK_TYPE)
        for k in range(20):
            bag.write(topic, k, bag_fixtures.cdr(CLOCK_TYPE, k))
        time.sleep(0.06)
        bag.write(topic, 20, bag_fixtures.cdr(CLOCK_TYPE, 20))  # due: this write flushes
        bag.write(topic, 21, bag_fixtures.cdr(CLOCK_TYPE, 21))  # stays in memory
        bag.sync()  # the worker thread has written what was handed over
        with open(bag.mcap_path, "rb") as stream:
            reader = NonSeekingReader(stream)
            got = []
            try:
                for _s, _c, message in reader.iter_messages(log_time_order=False):
                    got.append(message.log_time)
            except Exception:  # no footer yet: the stream ends mid-file
                pass
        assert got == list(range(21))
    finally:
        bag.close()


def test_size_limit_cuts_chunks(tmp_path: Path) -> None:
    from mcap.reader import make_reader

    data = bag_fixtures.cdr(JOINT_STATE_TYPE, 1)
    with BagWriter(tmp_path / "b", chunk_size=4096, flush_interval=60.0) as bag:
        topic = bag.add_topic(JOINT_STATE_TOPIC, JOINT_STATE_TYPE)
        for k in range(1000):
            bag.write(topic, k, data)
    with open(tmp_path / "b" / "b_0.mcap", "rb") as stream:
        statistics = make_reader(stream).get_summary().statistics
    per_chunk = 4096 / (len(data) + 31)
    assert statistics.chunk_count == pytest.approx(1000 / per_chunk, rel=0.1)


def test_writer_refuses_existing_bag_unknown_type_and_bad_settings(small_bag) -> None:
    path, _ = small_bag
    with pytest.raises(BagWriterError, match="exists already"):
        BagWriter(path).open()
    with pytest.raises(BagWriterError, match="JSON"):
        BagWriter(path.parent / "other", settings={"f": object()})
    with BagWriter(path.parent / "other") as bag:
        with pytest.raises(BagWriterError, match="no message definition"):
            bag.add_topic("/x", "my_pkg/msg/Unknown")
        topic = bag.add_topic(CLOCK_TOPIC, CLOCK_TYPE)
        assert bag.add_topic(CLOCK_TOPIC, CLOCK_TYPE) == topic
        with pytest.raises(BagWriterError, match="already in bag"):
            bag.add_topic(CLOCK_TOPIC, JOINT_STATE_TYPE)
        with pytest.raises(BagWriterError, match="unknown topic id"):
            bag.write(topic + 1, 0, b"")


def test_writer_finalises_on_exception_in_with_block(tmp_path: Path) -> None:
    from servo_sil.bag.reader import BagReader

    with pytest.raises(RuntimeError), BagWriter(tmp_path / "b") as bag:
        topic = bag.add_topic(CLOCK_TOPIC, CLOCK_TYPE, offered_qos_profiles=[qos_profile()])
        bag.write(topic, 7, bag_fixtures.cdr(CLOCK_TYPE, 7))
        raise RuntimeError("boom")
    with BagReader(tmp_path / "b") as reader:
        assert reader.message_count == 1
        assert reader.topics[CLOCK_TOPIC].offered_qos_profiles[0]["reliability"] == "reliable"
