"""``servo-sil bag``: ``info`` (like ``ros2 bag info``, plus the run's settings) and ``repair``.

``repair DIR`` turns the MCAP file a killed recorder left into a finalised bag: in place by
default (the original is kept as ``*.mcap.damaged``), or into a new folder with ``--out``.
"""

from __future__ import annotations

import argparse
import json
from datetime import datetime
from pathlib import Path
from typing import Any

from servo_sil.bag.timeline import SIMULATION, WALL_CLOCK
from servo_sil.cli.verbs import add_verb, add_verbs
from servo_sil.cli.verbs import run as run  # the verbs' dispatch
from servo_sil.ros.stamps import NANOSECONDS

TIMELINE_TEXT = {
    SIMULATION: "simulation time (log time = source stamp; t = 0 is the first step)",
    WALL_CLOCK: "wall clock (log time = reception; an older or foreign bag)",
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Verbs of ``bag``."""
    verbs = add_verbs(parser)
    p = add_verb(
        verbs,
        "info",
        run_info,
        "duration, start/end, messages, topics, stored settings of a bag",
        "Summary of a bag like `ros2 bag info`, plus the run settings stored with it.",
        graph=False,
    )
    p.add_argument("bag", type=Path, help="bag folder (holding metadata.yaml and the .mcap)")
    p.add_argument("--settings", action="store_true", help="print every stored setting as JSON")
    p.add_argument("--json", action="store_true", help="print the whole summary as JSON")
    p = add_verb(
        verbs,
        "repair",
        run_repair,
        "make a bag readable again after the recorder was killed",
        "Recover every complete chunk of a bag whose recording did not finish (SIGKILL, power"
        " loss) and write a finalised bag with a correct metadata.yaml. In place by default: the"
        " damaged file is kept as <name>.mcap.damaged.",
        graph=False,
    )
    p.add_argument("bag", type=Path, help="bag folder (or its .mcap file)")
    p.add_argument("--out", type=Path, help="write the repaired bag here; leave BAG untouched")
    p.add_argument(
        "--discard-damaged", action="store_true", help="delete the damaged file after the repair"
    )
    p.add_argument("--force", action="store_true", help="rewrite even a bag that looks intact")


def format_time(stamp_ns: int) -> str:
    """``Dec 12 2026 20:43:27.880226133 (1797108207.880226133)`` as ros2 bag info prints."""
    seconds, nanos = divmod(stamp_ns, NANOSECONDS)
    text = datetime.fromtimestamp(seconds).strftime("%b %d %Y %H:%M:%S")
    return f"{text}.{nanos:09d} ({seconds}.{nanos:09d})"


def format_size(size: int) -> str:
    """Bytes as ros2 bag info prints them (B, KiB, MiB, GiB)."""
    value = float(size)
    for unit in ("B", "KiB", "MiB", "GiB"):
        if value < 1024 or unit == "GiB":
            return f"{value:.0f} {unit}" if unit == "B" else f"{value:.1f} {unit}"
        value /= 1024
    return f"{size} B"


def bag_summary(path: Path) -> dict[str, Any]:
    """Everything ``bag info`` shows, as plain data.

    ``message_count`` and each topic's ``count`` are the messages a reader can read (every
    chunk read through, checksums checked); ``metadata_count`` is what ``metadata.yaml`` says.
    """
    from servo_sil.bag.reader import BagReader

    with BagReader(path) as bag:
        files = list(bag.information.get("relative_file_paths") or [])
        integrity = bag.integrity()
        scanned = all(f.suffix == ".mcap" for f in bag.storage_files())
        topics = bag.topics.values()
        count = {t.name: integrity.readable.get(t.name, 0) if scanned else t.message_count
                 for t in topics}  # fmt: skip
        return {
            "path": str(bag.path),
            "files": files,
            "size_bytes": sum((bag.path / f).stat().st_size for f in files),
            "storage_id": bag.information.get("storage_identifier", ""),
            "ros_distro": bag.information.get("ros_distro", ""),
            "duration_ns": bag.duration_ns,
            "start_ns": bag.start_ns,
            "end_ns": bag.end_ns,
            "message_count": sum(count.values()),
            "metadata_message_count": bag.message_count,
            "topics": [
                {
                    "name": t.name,
                    "type": t.msgtype,
                    "count": count[t.name],
                    "metadata_count": t.message_count,
                    "serialization_format": "cdr",
                    "offered_qos_profiles": t.offered_qos_profiles,
                }
                for t in topics
            ],
            "timeline": bag.timeline,
            "settings": bag.settings,
            "damage": integrity.damage,
        }


def _of_metadata(count: int, said: int) -> str:
    """``1800`` or, where metadata.yaml counts more, ``1800 readable of 2000``."""
    return str(count) if count == said else f"{count} readable of {said} in metadata.yaml"


def run_info(args: argparse.Namespace) -> int:
    """Print the summary of a bag."""
    info = bag_summary(args.bag)
    if args.json:
        print(json.dumps(info, indent=2))
        return 0
    label = "{:<19}".format
    lines = [
        label("Files:") + ("\n" + label("")).join(info["files"]),
        label("Bag size:") + format_size(info["size_bytes"]),
        label("Storage id:") + info["storage_id"],
        label("ROS Distro:") + info["ros_distro"],
        label("Duration:") + f"{info['duration_ns'] / NANOSECONDS:.9f}s",
        label("Start:") + format_time(info["start_ns"]),
        label("End:") + format_time(info["end_ns"]),
        label("Messages:") + _of_metadata(info["message_count"], info["metadata_message_count"]),
        label("Timeline:") + TIMELINE_TEXT[info["timeline"]],
    ]
    topics = [
        f"Topic: {t['name']} | Type: {t['type']}"
        f" | Count: {_of_metadata(t['count'], t['metadata_count'])}"
        f" | Serialization Format: {t['serialization_format']}"
        for t in info["topics"]
    ]
    lines.append(label("Topic information:") + ("\n" + label("")).join(topics or ["none"]))
    lines.append(label("Service:") + "0")
    lines.append(label("Service information:"))
    settings = info["settings"]
    if settings is None:
        lines.append(label("Settings:") + "none stored")
    elif args.settings:
        lines.append("Settings:")
        lines.append(json.dumps(settings, indent=2))
    else:
        scalars = [f"{k}: {v}" for k, v in settings.items() if not isinstance(v, (dict, list))]
        nested = [k for k, v in settings.items() if isinstance(v, (dict, list))]
        if nested:
            scalars.append(f"({', '.join(nested)}: see --settings)")
        lines.append(label("Settings:") + ("\n" + label("")).join(scalars or ["{}"]))
    damage = info["damage"]
    verdict = (
        f"{len(damage)} damaged part(s); readers skip them with a warning"
        if damage
        else "every chunk intact (checksums verified)"
    )
    lines.append(label("Integrity:") + verdict)
    lines += [label("") + text for text in damage]
    if damage:
        lines.append(
            label("") + f"`servo-sil bag repair --out DIR {args.bag}` keeps every intact chunk"
        )
    print("\n".join(lines))
    return 0


def run_repair(args: argparse.Namespace) -> int:
    """Repair a bag and say what was recovered."""
    from servo_sil.analysis.progress import markdown_table
    from servo_sil.bag.repair import repair_bag

    report = repair_bag(
        args.bag, output=args.out, keep_damaged=not args.discard_damaged, force=args.force
    )
    if not report.needed:
        print(f"{report.path}: {report.reason}; nothing to repair (--force rewrites it)")
        return 0
    print(f"{args.bag}: {report.reason}")
    span = (report.end_ns - report.start_ns) / NANOSECONDS if report.message_count else 0.0
    print(
        f"recovered {report.message_count} messages over {span:.3f} s"
        f" ({report.bytes_dropped} bytes dropped; end: {report.stop_reason})"
    )
    for text in report.damage:
        print(f"  skipped: {text}")
    if report.recovered:
        rows = [(topic, count) for topic, count in report.recovered.items()]
        print(markdown_table(("topic", "messages recovered"), rows))
    print(f"settings {'recovered' if report.settings_found else 'not found'}")
    print(f"repaired bag: {report.path}")
    if report.damaged_copy is not None:
        print(f"damaged original kept as {report.damaged_copy}")
    return 0
