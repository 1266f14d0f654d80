"""The figures of a finished run: the simulator's statistics, every failure, the bag's
accounting (published vs recorded), the parameter changes, the respawns: :class:`RunOutcome`."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from servo_control.registry import CONTROLLERS
from servo_sil import interfaces
from servo_sil.graph.externals import missing_externals, silent_externals, without_external_topics
from servo_sil.graph.processes import ProcessGroup
from servo_sil.graph.respawn import RespawnTiming, respawn_timing
from servo_sil.graph.run_folder import RunFolder
from servo_sil.graph.spec import RunSpec
from servo_sil.graph.stop import StopReport
from servo_sil.graph.supervise import Supervision, Supervisor, describe_exit, process_events
from servo_sil.graph.trace import finish_trace, part_path
from servo_sil.network import shm
from servo_sil.network.dds import SocketInfo
from servo_sim.run_statistics import RunStatistics
from servo_sim.schedule import AppliedChange


@dataclass
class RunOutcome:
    """What a finished run reports."""

    status: int
    stats: dict[str, Any] | None
    bag: Path | None
    run_dir: Path
    failures: list[str]
    respawns: list[str]
    startup_seconds: float | None = None
    total_seconds: float | None = None
    recording: dict[str, tuple[int, int]] | None = None
    #: Parameter changes as they took effect: from the bag (every node's), else the simulator's.
    changes: list[AppliedChange] = field(default_factory=list)
    #: Node -> where it ran ("this host, pid N" or "external").
    nodes: dict[str, str] = field(default_factory=dict)
    #: Node -> its UDP/TCP sockets, read once the graph had started (None: not read).
    sockets: dict[str, list[SocketInfo]] | None = None
    #: What the user should know that is not a failure (e.g. a lagging external node).
    notes: list[str] = field(default_factory=list)
    #: How fast each respawned controller took over again (servo_sil.graph.respawn).
    respawn_timings: list[RespawnTiming] = field(default_factory=list)
    #: Why the run ended and how it stopped (servo_sil.graph.stop).
    stop: StopReport | None = None

    @property
    def statistics(self) -> RunStatistics | None:
        """The simulator's typed statistics record (None: the run wrote none)."""
        if not self.stats or "steps" not in self.stats:
            return None
        return RunStatistics.from_json(self.stats)

    @property
    def messages_lost(self) -> int | None:
        """Messages published on recorded topics that are not in the bag (None: no bag)."""
        if self.recording is None:
            return None
        return sum(max(0, published - recorded) for published, recorded in self.recording.values())

    @property
    def messages_foreign(self) -> int | None:
        """Messages in the bag that this graph did not publish: another graph on the domain."""
        if self.recording is None:
            return None
        return sum(max(0, recorded - published) for published, recorded in self.recording.values())


def published_counts(run_dir: Path) -> dict[str, int]:
    """Messages each node of a run published, per topic, summed over the node processes."""
    return interfaces.read_publish_counts(RunFolder(run_dir).published)


def recording_accounting(
    run_dir: Path, bag: Path, names: interfaces.GraphNames | None = None
) -> dict[str, tuple[int, int]]:
    """Topic -> (messages published by the graph, messages in the bag), for the bag's topics
    and the graph's (under ``names``' namespace)."""
    from servo_sil.bag.reader import read_information

    recorded = {
        entry["topic_metadata"]["name"]: int(entry["message_count"])
        for entry in read_information(bag).get("topics_with_message_count", [])
    }
    published = published_counts(run_dir)
    ours = set(published) & set((names or interfaces.GraphNames()).run_topics(CONTROLLERS))
    topics = sorted(set(recorded) | ours)
    return {topic: (published.get(topic, 0), recorded.get(topic, 0)) for topic in topics}


def recorded_changes(bag: Path, names: interfaces.GraphNames) -> list[AppliedChange]:
    """The parameter changes recorded in a bag (every node's), in the order they took effect."""
    from servo_sil.bag.reader import BagReader

    topic = names.parameter_changes
    with BagReader(bag) as reader:
        if topic not in reader.topics:
            return []
        changes = [
            AppliedChange.from_dict(json.loads(message.data))
            for _, _, message in reader.decoded([topic])
        ]
    return sorted(changes, key=lambda change: (change.step, change.node))


def clean_up(spec: RunSpec, group: ProcessGroup, supervision: Supervision, domain_id: int) -> None:
    """What killed nodes left: their shared memory, the simulator's unfinished trace."""
    segments = supervision.segments | set(shm.recorded(spec.folder.shm))
    if not any(proc.alive() for proc in group.processes):
        shm.clean(segments, domain_id)
    trace = spec.folder.trace
    if not trace.exists() and part_path(trace).exists():
        finish_trace(trace)  # the simulator was killed: keep the steps it streamed


def process_failures(group: ProcessGroup, failures: list[str]) -> list[str]:
    """A line for every process that ended badly and is not among ``failures`` yet."""
    return [
        describe_exit(proc)
        for proc in group.processes
        if proc.popen.returncode != 0 and not any(f.startswith(proc.name + " ") for f in failures)
    ]


def bag_accounting(
    spec: RunSpec, stats: dict[str, Any] | None, domain_id: int
) -> tuple[dict[str, tuple[int, int]] | None, list[str]]:
    """The bag's accounting and what is wrong with it (foreign messages, not finalised)."""
    from servo_sil.bag.writer import METADATA_FILE

    bag = spec.bag_dir
    if bag is None:
        return None, []
    if not (bag / METADATA_FILE).is_file():
        return None, [] if stats is None else [
            f"the bag {bag} was not finalised (no {METADATA_FILE})"
        ]
    recording = without_external_topics(spec, recording_accounting(spec.run_dir, bag, spec.names))
    foreign = {t: pr for t, pr in recording.items() if pr[1] > pr[0]}
    if not foreign:
        return recording, []
    detail = ", ".join(f"{t} {r} recorded / {p} published" for t, (p, r) in foreign.items())
    return recording, [
        f"the bag holds messages this graph did not publish ({detail}): another graph"
        f" was live on ROS_DOMAIN_ID={domain_id} and mixed into this run; run again on"
        " a free domain (leave --domain-id out)"
    ]


def collect(supervisor: Supervisor, stop: StopReport, total_seconds: float) -> RunOutcome:
    """The outcome of a stopped run (the figures phase)."""
    spec, group, record = supervisor.spec, supervisor.group, supervisor.record
    record.events.extend(supervisor.reader.new())  # what the nodes reported as they stopped
    clean_up(spec, group, record, supervisor.domain_id)
    stats = spec.folder.read_stats()
    failures = list(record.failures)
    notes = list(record.notes)
    failures += process_failures(group, failures)
    simulator_events = [e for e in record.events if e.node == interfaces.SIMULATOR_NODE]
    if record.startup_seconds is None:
        failures[:0] = missing_externals(spec, failures)
    elif spec.external:
        # Lockstep waits for every command: a watchdog to the end means the node is gone. In
        # real time a node that lags behind looks the same, so it is said, not counted a failure.
        silent = silent_externals(spec, simulator_events)
        (failures if spec.clock_mode == "lockstep" else notes).extend(silent)
    recording, problems = bag_accounting(spec, stats, supervisor.domain_id)
    failures += problems
    changes = [AppliedChange.from_dict(c) for c in (stats or {}).get("changes", [])]
    if recording is not None and spec.bag_dir is not None:
        changes = recorded_changes(spec.bag_dir, spec.names)
    timings = [
        respawn_timing(r.node, r.at, process_events(record.events, r.process), simulator_events)
        for r in record.restarts
    ]
    status = stop.status or (1 if failures else 0)
    return RunOutcome(
        status=status,
        stats=stats,
        bag=spec.bag_dir,
        run_dir=spec.run_dir,
        failures=failures,
        respawns=record.respawns,
        startup_seconds=record.startup_seconds,
        total_seconds=total_seconds,
        recording=recording,
        changes=changes,
        nodes=supervisor.node_places(),
        sockets=record.sockets,
        notes=notes,
        respawn_timings=timings,
        stop=stop,
    )
