"""Bag reader: messages, topics, settings, and errors a user can act on."""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import bag_fixtures
import pytest

from servo_sil.bag.errors import BagReaderError
from servo_sil.bag.reader import BagReader, read_messages, read_settings
from servo_sil.interfaces import CLOCK_TOPIC, GraphNames

#: The graph's full topic names (root namespace).
JOINT_STATE_TOPIC = GraphNames().joint_states
REFERENCE_TOPIC = GraphNames().reference


def test_read_messages_decodes_in_log_time_order(small_bag) -> None:
    path, content = small_bag
    rows = list(read_messages(path, topics=[JOINT_STATE_TOPIC, REFERENCE_TOPIC]))
    assert len(rows) == 1000
    stamps = [stamp for _, stamp, _ in rows]
    assert stamps == sorted(stamps)
    states = [msg for topic, _, msg in rows if topic == JOINT_STATE_TOPIC]
    assert [m.position[0] for m in states] == [float(k) for k in range(500)]
    assert [s for s, _ in content[JOINT_STATE_TOPIC]] == [
        s for t, s, _ in rows if t == JOINT_STATE_TOPIC
    ]


def test_bag_reader_summary_window_and_settings(small_bag) -> None:
    path, content = small_bag
    with BagReader(path / "metadata.yaml") as bag:  # the file works as well as the folder
        assert bag.path == path
        assert bag.message_count == 1500
        assert {n: t.message_count for n, t in bag.topics.items()} == dict.fromkeys(content, 500)
        first = content[CLOCK_TOPIC][0][0]
        assert bag.start_ns == first
        window = list(bag.messages([CLOCK_TOPIC], start_ns=first + 100_000_000))
        assert len(window) == 400
        assert bag.settings == read_settings(path)
        assert bag.settings["clock_mode"] == "lockstep"
        with pytest.raises(BagReaderError, match="has no topic /nope"):
            list(bag.messages(["/nope"]))


def test_missing_bag_says_so(tmp_path: Path) -> None:
    with pytest.raises(
        BagReaderError, match=re.escape(f"no bag at {tmp_path / 'absent'}: no such")
    ):
        BagReader(tmp_path / "absent")
    (tmp_path / "empty").mkdir()
    with pytest.raises(BagReaderError, match=r"no metadata\.yaml and no \.mcap"):
        BagReader(tmp_path / "empty")
    (tmp_path / "notes.txt").write_text("x")
    with pytest.raises(BagReaderError, match="a bag is a folder"):
        BagReader(tmp_path / "notes.txt")


def test_unfinished_bag_suggests_repair(tmp_path: Path) -> None:
    from servo_sil.bag.writer import BagWriter

    bag = BagWriter(tmp_path / "killed")
    bag.open()
    topic = bag.add_topic(CLOCK_TOPIC, bag_fixtures.CLOCK_TYPE)
    bag.write(topic, 1, bag_fixtures.cdr(bag_fixtures.CLOCK_TYPE, 1))
    bag.flush()  # what a killed recorder leaves: chunks, no summary, no metadata.yaml
    with pytest.raises(BagReaderError, match=r"not finalised.*servo-sil bag repair"):
        BagReader(tmp_path / "killed")
    bag.close()


def test_damaged_bag_suggests_repair(small_bag, tmp_path: Path) -> None:
    path, _ = small_bag
    broken = tmp_path / "broken"
    shutil.copytree(path, broken)
    mcap = broken / "small_0.mcap"
    data = mcap.read_bytes()
    mcap.write_bytes(data[: len(data) // 2])  # metadata.yaml says finished, file says not
    with pytest.raises(BagReaderError, match="servo-sil bag repair"), BagReader(broken) as bag:
        list(bag.messages())
    (broken / "metadata.yaml").write_text("rosbag2_bagfile_information: [unclosed")
    with pytest.raises(BagReaderError, match=r"unreadable metadata\.yaml"):
        BagReader(broken)


def test_cli_reports_missing_bag_without_traceback(tmp_path: Path, capsys) -> None:
    from servo_sil.cli import main

    assert main(["bag", "info", str(tmp_path / "nothing")]) == 2
    err = capsys.readouterr().err
    assert f"servo-sil bag: error: no bag at {tmp_path / 'nothing'}" in err
    assert "Traceback" not in err
    assert main(["replay", str(tmp_path / "nothing")]) == 2
    assert "no bag at" in capsys.readouterr().err
