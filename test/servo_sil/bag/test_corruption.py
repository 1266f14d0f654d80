"""Damaged bags: every reader reports or skips the damage, repair keeps every intact chunk, and
random corruption never ends in a traceback (property-based)."""

from __future__ import annotations

import contextlib
import json
import shutil
import tempfile
from pathlib import Path

import bag_fixtures
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from servo_sil.analysis.runs import load_run
from servo_sil.bag.errors import BagError
from servo_sil.bag.reader import BagReader
from servo_sil.bag.repair import repair_bag
from servo_sil.bag.scan import Damage, scan
from servo_sil.cli import main
from servo_sil.errors import SilError


@pytest.fixture(scope="module")
def chunked_bag(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[tuple[int, bytes]]]:
    """A finished bag in many small chunks; returns it and every (log time, bytes) it holds."""
    path = tmp_path_factory.mktemp("chunked") / "run"
    content = bag_fixtures.write_small_bag(path, ticks=400, chunk_size=4096)
    return path, sorted(m for messages in content.values() for m in messages)


def copy_bag(source: Path, target: Path) -> Path:
    shutil.copytree(source, target)
    return next(target.glob("*.mcap"))


def chunk_spans(mcap: Path) -> list[tuple[int, int, int, int]]:
    """(offset, length, start_ns, end_ns) of every chunk, from the chunk indexes."""
    from mcap.reader import make_reader

    with open(mcap, "rb") as stream:
        summary = make_reader(stream).get_summary()
    return [
        (c.chunk_start_offset, c.chunk_length, c.message_start_time, c.message_end_time)
        for c in summary.chunk_indexes
    ]


def test_a_damaged_chunk_is_named_or_skipped_and_repair_keeps_the_rest(
    chunked_bag, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    source, messages = chunked_bag
    mcap = copy_bag(source, tmp_path / "bad")
    spans = chunk_spans(mcap)
    assert len(spans) >= 6
    offset, length, first_ns, last_ns = spans[2]
    data = bytearray(mcap.read_bytes())
    for i in range(offset + length // 2, offset + length // 2 + 64):
        data[i] ^= 0x5A
    mcap.write_bytes(bytes(data))
    kept = [(t, b) for t, b in messages if not first_ns <= t <= last_ns]
    # Strict reading names the chunk and its time; tolerant reading skips only that chunk.
    with BagReader(tmp_path / "bad") as bag:
        with pytest.raises(BagError, match=r"chunk 2 \(bytes .* into the bag\) is damaged"):
            list(bag.messages())
        warnings: list[str] = []
        read = [(m.log_time_ns, m.data) for m in bag.messages(on_damage=warnings.append)]
    assert len(warnings) == 1 and "is damaged" in warnings[0]
    assert len(read) == len(kept), (len(read), len(kept), len(messages))
    assert read == kept
    # plot and bag info say so, without a traceback.
    assert main(["bag", "info", str(tmp_path / "bad")]) == 0
    assert "1 damaged part(s)" in capsys.readouterr().out
    # Repair recovers every intact chunk, those after the damaged one included.
    report = repair_bag(tmp_path / "bad", output=tmp_path / "fixed")
    assert report.needed and len(report.damage) == 1 and "chunk 2" in report.damage[0]
    with BagReader(tmp_path / "fixed") as bag:
        assert [(m.log_time_ns, m.data) for m in bag.messages()] == kept
        assert bag.damage() == []


def test_not_an_mcap_file_and_an_unfinished_one_are_told_apart(chunked_bag, tmp_path) -> None:
    source, _ = chunked_bag
    mcap = copy_bag(source, tmp_path / "junk")
    mcap.write_bytes(b"PK\x03\x04 a zip file, say" + bytes(100))
    with pytest.raises(BagError, match="is not an MCAP file"):
        repair_bag(tmp_path / "junk")
    with pytest.raises(BagError, match="is not an MCAP file"), BagReader(tmp_path / "junk"):
        pass
    mcap = copy_bag(source, tmp_path / "cut")
    mcap.write_bytes(mcap.read_bytes()[: mcap.stat().st_size // 2])
    (tmp_path / "cut" / "metadata.yaml").unlink()
    report = repair_bag(tmp_path / "cut")
    assert "did not finish" in report.reason and report.message_count > 0


@st.composite
def corruptions(draw: st.DrawFn) -> list[tuple[str, float, bytes]]:
    """A few edits: (kind, relative position, bytes) with kind flip, zero, cut, insert."""
    return draw(
        st.lists(
            st.tuples(
                st.sampled_from(["flip", "zero", "cut", "insert", "truncate"]),
                st.floats(0.0, 1.0),
                st.binary(min_size=1, max_size=300),
            ),
            min_size=1,
            max_size=4,
        )
    )


def corrupt(data: bytes, edits: list[tuple[str, float, bytes]]) -> bytes:
    out = bytearray(data)
    for kind, where, blob in edits:
        i = int(where * max(0, len(out) - 1))
        if kind == "flip":
            for j, b in enumerate(blob):
                if i + j < len(out):
                    out[i + j] ^= b or 0xFF
        elif kind == "zero":
            out[i : i + len(blob)] = bytes(len(out[i : i + len(blob)]))
        elif kind == "cut":
            del out[i : i + len(blob)]
        elif kind == "insert":
            out[i:i] = blob
        else:
            del out[i:]
    return bytes(out)


@settings(
    max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(edits=corruptions(), with_plot=st.booleans())
def test_random_corruption_never_raises_a_traceback(
    chunked_bag, tmp_path, edits, with_plot: bool
) -> None:
    source, messages = chunked_bag
    folder = Path(tempfile.mkdtemp(dir=tmp_path)) / "bag"
    mcap = copy_bag(source, folder)
    mcap.write_bytes(corrupt(mcap.read_bytes(), edits))
    for record in scan(mcap) if mcap.read_bytes()[:8] == b"\x89MCAP0\r\n" else ():
        assert not isinstance(record, Damage) or record.length >= 0
    try:
        with BagReader(folder) as bag:
            read = list(bag.messages(on_damage=lambda _text: None))
        assert len(read) <= len(messages) + 50
    except BagError:
        pass
    with contextlib.suppress(SilError):
        load_run(folder)
    try:
        report = repair_bag(folder, output=folder.with_name("fixed"))
    except BagError:
        pass
    else:
        with BagReader(report.path) as bag:
            assert bag.damage() == []
            assert len(list(bag.messages())) == report.message_count
    assert main(["bag", "info", str(folder)]) in (0, 2)
    if with_plot:  # the whole plot command (figures are the slow part)
        assert main(["plot", str(folder), "--out", str(folder / "plots")]) in (0, 2)


def first_chunk_offset(mcap: Path) -> int:
    return min(offset for offset, _, _, _ in chunk_spans(mcap))


@pytest.mark.parametrize(
    "damage", ["zeroed magic and header", "flipped magic", "flipped header record"]
)
def test_a_damaged_header_is_repaired_from_the_chunks(
    chunked_bag, tmp_path: Path, damage: str, capsys: pytest.CaptureFixture[str]
) -> None:
    source, messages = chunked_bag
    mcap = copy_bag(source, tmp_path / "bad")
    data = bytearray(mcap.read_bytes())
    first = first_chunk_offset(mcap)
    if damage == "zeroed magic and header":
        data[:first] = bytes(first)
    elif damage == "flipped magic":
        data[1] ^= 0xFF
    else:
        data[8:first] = bytes(b ^ 0xA5 for b in data[8:first])
    mcap.write_bytes(bytes(data))
    assert main(["bag", "info", str(tmp_path / "bad")]) == 2
    err = capsys.readouterr().err
    if damage != "flipped header record":  # with the magic intact the summary still reads
        assert "header is damaged" in err and "servo-sil bag repair" in err, err
    report = repair_bag(tmp_path / "bad")
    assert report.needed and "is not intact" in report.reason
    with BagReader(tmp_path / "bad") as bag:
        assert [(m.log_time_ns, m.data) for m in bag.messages()] == messages
        assert bag.damage() == []


def test_a_file_without_magic_or_chunks_is_still_not_an_mcap_file(tmp_path: Path) -> None:
    folder = tmp_path / "bag"
    folder.mkdir()
    (folder / "bag_0.mcap").write_bytes(bytes(range(256)) * 40)  # every byte value, no chunk
    with pytest.raises(BagError, match=r"is not an MCAP file .*no intact MCAP chunk"):
        repair_bag(folder)
    (folder / "bag_0.mcap").write_bytes(b"\x89MCAP0\r\n")  # the magic alone: unfinished
    assert "nothing was written" in repair_bag(folder).stop_reason


BAD_METADATA = {
    "empty": "",
    "garbage": "\x00\x01 ][ {",
    "a list": "rosbag2_bagfile_information: [1, 2]\n",
    "keys missing": "rosbag2_bagfile_information: {version: 9}\n",
}


@pytest.mark.parametrize("kind", [*BAD_METADATA, "wrong counts"])
def test_a_bad_metadata_yaml_is_rewritten_without_force(
    chunked_bag, tmp_path: Path, kind: str, capsys: pytest.CaptureFixture[str]
) -> None:
    source, messages = chunked_bag
    copy_bag(source, tmp_path / "bag")
    metadata = tmp_path / "bag" / "metadata.yaml"
    if kind == "wrong counts":
        text = metadata.read_text().replace(
            f"message_count: {len(messages) // 3}", "message_count: 7"
        )
        assert text != metadata.read_text()
    else:
        text = BAD_METADATA[kind]
    metadata.write_text(text)
    if kind != "wrong counts":
        assert main(["bag", "info", str(tmp_path / "bag")]) == 2
        assert "servo-sil bag repair" in capsys.readouterr().err
    assert main(["bag", "repair", str(tmp_path / "bag")]) == 0
    out = capsys.readouterr().out
    assert "metadata.yaml" in out and "nothing to repair" not in out, out
    assert (tmp_path / "bag" / "metadata.yaml.damaged").read_text() == text
    assert not list((tmp_path / "bag").glob("*.mcap.damaged"))  # the MCAP file was intact
    with BagReader(tmp_path / "bag") as bag:
        assert [(m.log_time_ns, m.data) for m in bag.messages()] == messages
    assert main(["bag", "repair", str(tmp_path / "bag")]) == 0
    assert "intact" in capsys.readouterr().out


def test_bag_info_counts_the_readable_messages(
    chunked_bag, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    source, messages = chunked_bag
    mcap = copy_bag(source, tmp_path / "bad")
    offset, length, first_ns, last_ns = chunk_spans(mcap)[3]
    data = bytearray(mcap.read_bytes())
    data[offset + length - 40 : offset + length - 8] = bytes(32)
    mcap.write_bytes(bytes(data))
    readable = sum(1 for t, _ in messages if not first_ns <= t <= last_ns)
    assert 0 < readable < len(messages)
    assert main(["bag", "info", "--json", str(tmp_path / "bad")]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["message_count"] == readable
    assert info["metadata_message_count"] == len(messages)
    assert sum(t["count"] for t in info["topics"]) == readable
    assert main(["bag", "info", str(tmp_path / "bad")]) == 0
    assert f"{readable} readable of {len(messages)} in metadata.yaml" in capsys.readouterr().out
    assert main(["replay", str(tmp_path / "bad"), "--strict"]) == 2
    assert "--strict: bag at" in capsys.readouterr().err


@settings(
    max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(edits=corruptions())
def test_any_damage_before_the_first_chunk_loses_no_message(chunked_bag, tmp_path, edits) -> None:
    """Flipped, zeroed, inserted or cut bytes in the magic and header: repair keeps everything."""
    source, messages = chunked_bag
    folder = Path(tempfile.mkdtemp(dir=tmp_path)) / "bag"
    mcap = copy_bag(source, folder)
    data = mcap.read_bytes()
    first = first_chunk_offset(mcap)
    head = corrupt(data[:first], [(k if k != "truncate" else "zero", w, b) for k, w, b in edits])
    mcap.write_bytes(head + data[first:])
    report = repair_bag(folder, output=folder.with_name("fixed"))
    with BagReader(report.path) as bag:
        assert [(m.log_time_ns, m.data) for m in bag.messages()] == messages
