"""The replay suite: the player's timing against the bag schedule, and as a recorder receives it."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from servo_sil.analysis.progress import format_value
from servo_sil.bench.figures import Figures, figure
from servo_sil.bench.harness import bag_counts, environ, loss_accounting
from servo_sil.bench.options import BenchError, BenchOptions, Say
from servo_sil.stats import summarize


def received_errors(original: Path, replayed: Path) -> dict[str, Any]:
    """Timing error of a recorded replay (at rate 1) against the original bag, per message (ms).

    Messages are paired per topic in order; ``d_i`` = replayed log time - original log time.
    Its median is the constant offset (replay start, typical latency); the error of a
    message is ``d_i - median(d)``. Returns the summary of ``|error|`` and the pairing counts.
    """
    from servo_sil.bag.reader import BagReader

    def times(path: Path) -> dict[str, list[int]]:
        out: dict[str, list[int]] = {}
        with BagReader(path) as reader:
            for message in reader.messages():
                out.setdefault(message.topic, []).append(message.log_time_ns)
        return out

    a, b = times(original), times(replayed)
    diffs: list[np.ndarray] = []
    unpaired = 0
    for topic, ta in a.items():
        tb = b.get(topic, [])
        n = min(len(ta), len(tb))
        unpaired += abs(len(ta) - len(tb))
        if n:
            diffs.append(np.asarray(tb[:n], dtype=np.int64) - np.asarray(ta[:n], dtype=np.int64))
    if not diffs:
        return {"summary_ms": None, "unpaired": unpaired}
    d = np.concatenate(diffs).astype(float) / 1e6
    return {"summary_ms": summarize(np.abs(d - np.median(d))), "unpaired": unpaired}


def measure_replay(options: BenchOptions, bag: Path, say: Say = print) -> Figures:
    """Replay ``bag`` (in this process) to a recorder subscribed to every topic.

    The player reports each message's publish time minus its schedule; the recorder's bag of
    the replay gives the same stream as a subscriber receives it.
    """
    from servo_sil.bag.player_node import PlayOptions, play_bag
    from servo_sil.bag.reader import BagReader
    from servo_sil.bag.recorder_node import recorder_command, wait_for_recorder
    from servo_sil.graph.processes import ProcessGroup, fresh_domain_id, ros_environment

    with BagReader(bag) as reader:
        topics = list(reader.topics)
        span = reader.duration_ns / 1e9
    folder = options.work_dir / "replay"
    folder.mkdir(parents=True, exist_ok=True)
    output = folder / "replayed_bag"
    ready = folder / "recorder_ready.json"
    domain = fresh_domain_id()
    env = ros_environment(domain, folder / "ros_log")
    say(f"  replay of {bag.name} ({span:.1f} s, {len(topics)} topics) to a recorder")
    group = ProcessGroup(env, log_dir=folder / "logs")
    try:
        recorder = group.start(
            "bag_recorder", recorder_command(output, topics=topics, ready_file=ready)
        )
        play = PlayOptions(wait_for_subscribers=True, wait_timeout=30.0, delay=0.5)
        ros_vars = {k: v for k, v in env.items() if k.startswith("ROS_")}
        messages: list[str] = []
        with environ(ros_vars):
            # The recorder subscribes once it sees the player's publishers; the player waits
            # for a subscriber on every topic, then for the recorder's ready file.
            report = play_bag(bag, play, say=messages.append)
        wait_for_recorder(ready, timeout=5.0, process=recorder)
        if report.interrupted:
            raise BenchError("replay interrupted")
        for line in messages:
            say("    " + line)
    finally:
        group.stop_all()
    if recorder.popen.returncode not in (0, None):
        raise BenchError(
            f"the recorder of the replay exited with status {recorder.popen.returncode}"
            f" (log: {recorder.log_path})"
        )
    errors = np.asarray(report.errors_ns, dtype=float) / 1e6
    played = summarize(errors)
    accounting = loss_accounting(report.published, bag_counts(output))
    received = received_errors(bag, output)
    say(
        f"    {report.message_count} messages in {report.elapsed_s:.2f} s; publish - schedule"
        f" p99 {format_value(played['p99'] if played else None)} ms;"
        f" {accounting['lost']} not received"
    )
    rec = received["summary_ms"] or {}
    return {
        "replay.messages": figure(
            f"replay of a {span:.1f} s real-time bag: messages republished",
            "msg",
            [report.message_count],
        ),
        "replay.timing_error_p50": figure(
            "replay publish time - bag schedule p50", "ms", [played["p50"] if played else None]
        ),
        "replay.timing_error_p99": figure(
            "replay publish time - bag schedule p99", "ms", [played["p99"] if played else None]
        ),
        "replay.timing_error_max": figure(
            "replay publish time - bag schedule max", "ms", [played["max"] if played else None]
        ),
        "replay.received_error_p50": figure(
            "replay as received by a recorder: |timing error| vs the bag p50",
            "ms",
            [rec.get("p50")],
        ),
        "replay.received_error_p99": figure(
            "replay as received by a recorder: |timing error| vs the bag p99",
            "ms",
            [rec.get("p99")],
        ),
        "replay.messages_lost": figure(
            "replay: published - received by the recorder",
            "msg",
            [accounting["lost"]],
            "0",
            lambda v: v == 0,
        ),
    }
