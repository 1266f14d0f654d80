"""bag repair: recover the complete chunks of a bag whose recording did not finish."""

from __future__ import annotations

import json
import struct
from pathlib import Path

import bag_fixtures
import pytest
import yaml

from servo_sil.bag.reader import BagReader, read_settings
from servo_sil.bag.repair import BagRepairError, repair_bag
from servo_sil.bag.writer import BagWriter, qos_profile
from servo_sil.interfaces import JOINT_STATE_TYPE, GraphNames

#: The graph's full topic names (root namespace).
JOINT_STATE_TOPIC = GraphNames().joint_states
REFERENCE_TOPIC = GraphNames().reference

TICKS = 400


#: ``cut_bytes`` of :func:`killed_bag` that cuts the file 40 bytes into its last chunk record.
INTO_LAST_CHUNK = -1


def into_last_chunk(data: bytes) -> int:
    """Bytes to cut from the end of an unfinished MCAP file so that it ends 40 bytes into its
    last chunk record (its message indexes and the chunk's tail gone)."""
    offset, last = 8, 0
    while offset + 9 <= len(data):
        opcode, length = struct.unpack_from("<BQ", data, offset)
        if opcode == 0x06:
            last = offset
        offset += 9 + length
    return len(data) - (last + 40)


def killed_bag(folder: Path, cut_bytes: int) -> tuple[dict[str, list[bytes]], int]:
    """A bag as a killed recorder leaves it: flushed chunks, no summary, last ``cut_bytes`` cut
    (:data:`INTO_LAST_CHUNK`: into the last chunk record).

    Returns the messages written per topic and the messages one chunk holds.
    """
    written: dict[str, list[bytes]] = {JOINT_STATE_TOPIC: [], REFERENCE_TOPIC: []}
    bag = BagWriter(folder, settings={"clock_mode": "realtime"}, chunk_size=2048)
    bag.set_custom_data("servo_sil_timeline", "simulation")
    bag.open()
    ids = {
        JOINT_STATE_TOPIC: bag.add_topic(
            JOINT_STATE_TOPIC,
            JOINT_STATE_TYPE,
            offered_qos_profiles=[qos_profile(depth=1000, durability="volatile")],
        ),
        REFERENCE_TOPIC: bag.add_topic(
            REFERENCE_TOPIC,
            bag_fixtures.REFERENCE_TYPE,
            offered_qos_profiles=[qos_profile(depth=1000, durability="transient_local")],
        ),
    }
    for k in range(TICKS):
        for topic, msgtype in (
            (JOINT_STATE_TOPIC, JOINT_STATE_TYPE),
            (REFERENCE_TOPIC, bag_fixtures.REFERENCE_TYPE),
        ):
            data = bag_fixtures.cdr(msgtype, k)
            bag.write(ids[topic], 1_000_000 * k + 1, data)
            written[topic].append(data)
    bag.flush()
    bag.sync()
    per_chunk = 2048 // (len(written[JOINT_STATE_TOPIC][0]) + 31)
    data = bag.mcap_path.read_bytes()
    bag._abandon()  # never finalised, like a SIGKILL
    if cut_bytes == INTO_LAST_CHUNK:
        cut_bytes = into_last_chunk(data)
    bag.mcap_path.write_bytes(data[: len(data) - cut_bytes])
    return written, per_chunk


def test_repair_in_place_recovers_every_complete_chunk(tmp_path: Path) -> None:
    folder = tmp_path / "run"
    written, per_chunk = killed_bag(folder, cut_bytes=INTO_LAST_CHUNK)
    report = repair_bag(folder)
    assert report.needed and "did not finish" in report.reason
    assert report.damaged_copy == folder / "run_0.mcap.damaged" and report.damaged_copy.exists()
    assert report.settings_found
    total = sum(report.recovered.values())
    assert 2 * TICKS - 2 * per_chunk <= total < 2 * TICKS  # at most the last chunk is lost
    with BagReader(folder) as bag:
        got: dict[str, list[bytes]] = {t: [] for t in written}
        for message in bag.messages():
            got[message.topic].append(message.data)
        assert bag.settings == {"clock_mode": "realtime"}
        assert bag.timeline == "simulation"  # custom data set before open survives the kill
        latched = bag.topics[REFERENCE_TOPIC].offered_qos_profiles[0]["durability"]
        assert latched == "transient_local"
    for topic, data in got.items():
        assert data == written[topic][: len(data)]  # an exact prefix of what was written
        assert len(data) == report.recovered[topic]
    info = yaml.safe_load((folder / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["message_count"] == total
    assert info["relative_file_paths"] == ["run_0.mcap"]
    again = repair_bag(folder)
    assert not again.needed and "intact" in again.reason


def test_repair_with_truncated_chunk_data(tmp_path: Path) -> None:
    _written, per_chunk = killed_bag(tmp_path / "run", cut_bytes=1500)  # into the chunk records
    report = repair_bag(tmp_path / "run", keep_damaged=False)
    assert report.damaged_copy is None
    assert not (tmp_path / "run" / "run_0.mcap.damaged").exists()
    total = sum(report.recovered.values())
    assert 2 * TICKS - 3 * per_chunk <= total < 2 * TICKS
    assert report.bytes_dropped >= 1
    with BagReader(tmp_path / "run") as bag:
        assert bag.message_count == total


def test_repair_to_other_folder_leaves_original(tmp_path: Path) -> None:
    killed_bag(tmp_path / "run", cut_bytes=10)
    before = sorted(p.name for p in (tmp_path / "run").iterdir())
    report = repair_bag(tmp_path / "run", output=tmp_path / "fixed")
    assert sorted(p.name for p in (tmp_path / "run").iterdir()) == before
    assert report.path == tmp_path / "fixed"
    assert read_settings(tmp_path / "fixed") == {"clock_mode": "realtime"}
    with pytest.raises(BagRepairError, match="not empty"):
        repair_bag(tmp_path / "run", output=tmp_path / "fixed")


def test_repair_rebuilds_missing_metadata_of_intact_file(small_bag) -> None:
    path, content = small_bag
    (path / "metadata.yaml").unlink()
    report = repair_bag(path)
    assert report.needed and "metadata.yaml is missing" in report.reason
    assert report.recovered == dict.fromkeys(content, 500)
    assert report.bytes_dropped == 0
    with BagReader(path) as bag:
        assert [m.data for m in bag.messages([JOINT_STATE_TOPIC])] == [
            d for _, d in content[JOINT_STATE_TOPIC]
        ]


def test_repair_errors(tmp_path: Path) -> None:
    with pytest.raises(BagRepairError, match="no bag at"):
        repair_bag(tmp_path / "absent")
    (tmp_path / "empty").mkdir()
    with pytest.raises(BagRepairError, match=r"no \.mcap file"):
        repair_bag(tmp_path / "empty")
    (tmp_path / "junk").mkdir()
    (tmp_path / "junk" / "junk_0.mcap").write_bytes(b"not an mcap file at all")
    with pytest.raises(BagRepairError, match="not an MCAP file"):
        repair_bag(tmp_path / "junk")


def test_cli_repair_and_info(tmp_path: Path, capsys) -> None:
    from servo_sil.cli import main

    killed_bag(tmp_path / "run", cut_bytes=200)
    assert main(["bag", "info", str(tmp_path / "run")]) == 2
    assert "servo-sil bag repair" in capsys.readouterr().err
    assert main(["bag", "repair", str(tmp_path / "run")]) == 0
    out = capsys.readouterr().out
    assert "recovered" in out and JOINT_STATE_TOPIC in out and "run_0.mcap.damaged" in out
    assert main(["bag", "info", str(tmp_path / "run")]) == 0
    out = capsys.readouterr().out
    assert "Storage id:        mcap" in out and "clock_mode: realtime" in out
    assert f"Topic: {REFERENCE_TOPIC} | Type: trajectory_msgs/msg/JointTrajectory" in out
    assert main(["bag", "info", "--json", str(tmp_path / "run")]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["settings"] == {"clock_mode": "realtime"}
    assert sum(t["count"] for t in info["topics"]) == info["message_count"] > 0
