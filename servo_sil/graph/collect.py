"""The figures of a finished run: the simulator's statistics, every failure, the bag's
accounting (published vs recorded), the parameter changes, the respawns, the loop's health:
:class:`RunOutcome`.

The accounting reads each process's ledger (:mod:`servo_sil.ros.ledger`), which a killed process
keeps: a message is foreign (another graph on the domain) only beyond what the graph's processes
attempted to publish, so a node killed inside a publish is never taken for another graph. Each
death the supervisor saw is said with who, how, when and the steps it affected (the zero-torque
outage that followed a controller's death); the run's status is that of a failure (1), else of
its loop's health (:mod:`servo_sil.graph.health`, 3), else 0; a stop signal's status wins."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from servo_control.registry import CONTROLLERS
from servo_sil import exit_status, interfaces
from servo_sil.events import Event
from servo_sil.graph.externals import missing_externals, silent_externals, without_external_topics
from servo_sil.graph.health import LoopHealth, Outage, outages
from servo_sil.graph.processes import ProcessGroup
from servo_sil.graph.respawn import RespawnTiming, respawn_timing
from servo_sil.graph.run_folder import RunFolder
from servo_sil.graph.spec import RunSpec
from servo_sil.graph.stop import StopReport
from servo_sil.graph.supervise import (
    Death,
    Supervision,
    Supervisor,
    describe_exit,
    process_events,
)
from servo_sil.graph.trace import finish_trace, part_path
from servo_sil.network import shm
from servo_sil.network.dds import SocketInfo
from servo_sil.ros.ledger import PublishCount, read_ledgers, totals
from servo_sim.run_statistics import RunStatistics
from servo_sim.schedule import AppliedChange
from servo_sim.simulation import sample_count

#: A controller's death and the outage that followed it: the outage starts at most this many
#: steps after the step at which the launcher found it dead (it polls every 50 ms).
OUTAGE_SEARCH = 1000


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
    #: Topic -> messages the graph's processes attempted to publish (published + those of a
    #: process killed inside a publish call): foreign messages are those beyond.
    attempted: dict[str, int] = field(default_factory=dict)
    #: The loop's health (None: no statistics).
    health: LoopHealth | None = None
    #: The bag was not finalised (its recorder died): ``recording`` counts what it holds.
    bag_unfinished: bool = False
    #: Steps the simulator ran; when it wrote no statistics (it was killed) the states it
    #: published (its ledger), and the steps its trace kept (streamed in blocks).
    steps_run: int | None = None
    steps_traced: int | None = None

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
        """Messages in the bag that this graph did not publish (more than its processes even
        attempted to): another graph on the domain."""
        if self.recording is None:
            return None
        return sum(
            max(0, recorded - self.attempted.get(topic, published))
            for topic, (published, recorded) in self.recording.items()
        )

    @property
    def stop_cause(self) -> str | None:
        """What ended the run before its end, in words (``SIGTERM``, ``bag_recorder was killed
        by SIGKILL``, ``--timeout 12 s``); None: it ran to its end."""
        return None if self.stop is None else self.stop.cause

    @property
    def headline(self) -> list[str]:
        """The lines above the summary table: the loop's health."""
        return [] if self.health is None else self.health.headline()


def published_counts(run_dir: Path) -> dict[str, int]:
    """Messages each node of a run published, per topic, summed over the node processes."""
    return interfaces.read_publish_counts(RunFolder(run_dir).published)


def recorded_counts(bag: Path) -> tuple[dict[str, int], bool]:
    """Topic -> messages in the bag, and whether the bag is finished: from ``metadata.yaml``, or
    for a bag whose recorder died from what its file holds (the intact chunks)."""
    from servo_sil.bag.reader import read_information
    from servo_sil.bag.repair import find_mcap, inspect_mcap
    from servo_sil.bag.writer import METADATA_FILE

    if (bag / METADATA_FILE).is_file():
        recorded = {
            entry["topic_metadata"]["name"]: int(entry["message_count"])
            for entry in read_information(bag).get("topics_with_message_count", [])
        }
        return recorded, True
    return inspect_mcap(find_mcap(bag))[2], False


def recording_accounting(
    run_dir: Path, bag: Path, names: interfaces.GraphNames | None = None
) -> tuple[dict[str, tuple[int, int]], dict[str, int], bool]:
    """Topic -> (messages published by the graph, messages in the bag), for the bag's topics
    and the graph's (under ``names``' namespace);
    topic -> messages attempted (:class:`~servo_sil.ros.ledger.PublishCount`); whether the bag
    is finished."""
    counts = totals(read_ledgers(RunFolder(run_dir).published))
    recorded, finished = recorded_counts(bag)
    ours = set(counts) & set((names or interfaces.GraphNames()).run_topics(CONTROLLERS))
    topics = sorted(set(recorded) | ours)
    zero = PublishCount(0, 0)
    recording = {topic: (counts.get(topic, zero).done, recorded.get(topic, 0)) for topic in topics}
    attempted = {topic: counts.get(topic, zero).attempted for topic in topics}
    return recording, attempted, finished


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


def process_failures(group: ProcessGroup, record: Supervision, stop: StopReport) -> list[str]:
    """A line for every process that ended badly in the stop (the deaths before it have theirs):
    killed after its grace, or any other status."""
    dead = {death.pid for death in record.deaths}
    lines = []
    for proc in group.processes:
        if proc.pid in dead or proc.popen.returncode == 0 or proc.name in stop.killed:
            continue
        if proc.name in stop.escalated:
            lines.append(
                f"{proc.name}, pid {proc.pid}, did not stop within its grace after SIGINT and"
                f" SIGTERM: killed (SIGKILL) by the stop (log: {proc.log_path})"
            )
        else:
            lines.append(describe_exit(proc))
    return lines


def bag_accounting(
    spec: RunSpec, domain_id: int, stop: StopReport
) -> tuple[dict[str, tuple[int, int]] | None, dict[str, int], bool, list[str]]:
    """The bag's accounting (published, recorded per topic; attempted per topic; whether the
    bag is unfinished) and what is wrong with it (foreign messages, not finalised)."""
    from servo_sil.bag.errors import BagError
    from servo_sil.bag.reader import repair_hint

    bag = spec.bag_dir
    if bag is None or not bag.exists():
        return None, {}, False, []
    try:
        recording, attempted, finished = recording_accounting(spec.run_dir, bag, spec.names)
    except BagError as error:
        return None, {}, True, [f"the bag {bag} cannot be read ({error}): {repair_hint(bag)}"]
    recording = without_external_topics(spec, recording)
    problems = []
    if not finished:
        why = f" ({stop.cause})" if stop.cause else ""
        problems.append(
            f"the bag {bag} is unfinished{why}: it holds"
            f" {sum(r for _, r in recording.values())} readable messages;"
            f" {repair_hint(bag)}"
        )
    foreign = {
        t: (attempted.get(t, p), r) for t, (p, r) in recording.items() if r > attempted.get(t, p)
    }
    if foreign:
        detail = ", ".join(f"{t} {r} recorded / {a} published" for t, (a, r) in foreign.items())
        problems.append(
            f"the bag holds messages this graph did not publish ({detail}): another graph"
            f" was live on ROS_DOMAIN_ID={domain_id} and mixed into this run; run again on"
            " a free domain (leave --domain-id out)"
        )
    return recording, attempted, not finished, problems


def steps_of_trace(trace: Path) -> int | None:
    """Steps the simulator's trace holds (None: no trace)."""
    import numpy as np

    if not trace.exists():
        return None
    with np.load(trace) as data:
        return len(data["t"])


def death_effect(
    death: Death, spec: RunSpec, outages: list[Outage], steps: int | None, taken: set[int]
) -> str:
    """What a death did to the run: for a controller the zero-torque outage that followed (its
    index is added to ``taken``), else how the run went on or ended."""
    law = death.node.removesuffix("_controller")
    period = spec.settings.control_period
    if law in CONTROLLERS and death.step is not None:
        for index, outage in enumerate(outages):
            if index in taken or outage.controller != law:
                continue
            if (outage.end is None or outage.end > death.step) and outage.start <= (
                death.step + OUTAGE_SEARCH
            ):
                taken.add(index)
                count = outage.steps(steps or death.step)
                return (
                    f"; zero torque (watchdog) followed: {count} steps,"
                    f" {outage.describe(steps or death.step, period)}"
                )
        during = next((o for o in outages if o.controller == law and o.covers(death.step)), None)
        if during is not None:  # e.g. a respawned instance killed before its first command
            return (
                "; it died within the zero-torque outage of"
                f" {during.describe(steps or death.step, period)} (named above)"
            )
        return "; no zero-torque step followed (the loop went on: a standby controller, or one"
        " replaced within command_timeout)"
    if death.node in (spec.main_process, interfaces.SIMULATOR_NODE) and death.step is not None:
        ran = steps if steps is not None else death.step
        total = sample_count(spec.duration, period)
        return f"; the run ended after {ran} of its {total} steps"
    if death.node == interfaces.LIVE_NODE:
        return "; the live view ended, the run went on"
    if death.fatal:
        return "; the run cannot go on without it: stopped"
    return ""


def death_lines(
    record: Supervision, spec: RunSpec, simulator_events: list[Event], steps: int | None
) -> tuple[list[str], list[str]]:
    """The failures and the notes of the deaths the supervisor saw."""
    failures: list[str] = []
    notes: list[str] = []
    found = outages(simulator_events)
    taken: set[int] = set()
    for death in record.deaths:
        first, _, rest = death.description.partition("\n")
        line = first + death_effect(death, spec, found, steps, taken)
        line += ("; respawned" if death.respawned else "") + ("\n" + rest if rest else "")
        (failures if death.failed else notes).append(line)
    return failures, notes


def loop_health(
    spec: RunSpec, stats: dict[str, Any] | None, events: list[Event]
) -> LoopHealth | None:
    """The health of the run's loop (None without statistics, or with a partial record)."""
    if not stats or "steps" not in stats:
        return None
    try:
        statistics = RunStatistics.from_json(stats)
    except (KeyError, TypeError, ValueError):
        return None
    return LoopHealth(
        statistics,
        spec.settings.control_period,
        spec.graph.open_loop_limit,
        spec.graph.missing_limit,
        spec.graph.stall_limit,
        tuple(outages(events)),
    )


def collect(supervisor: Supervisor, stop: StopReport, total_seconds: float) -> RunOutcome:
    """The outcome of a stopped run (the figures phase)."""
    spec, group, record = supervisor.spec, supervisor.group, supervisor.record
    record.events.extend(supervisor.reader.new())  # what the nodes reported as they stopped
    clean_up(spec, group, record, supervisor.domain_id)
    stats = spec.folder.read_stats()
    simulator_events = [e for e in record.events if e.node == interfaces.SIMULATOR_NODE]
    steps = (
        stats["steps"] if stats and "steps" in stats else spec.folder.states_published(spec.names)
    )
    failures, notes = death_lines(record, spec, simulator_events, steps)
    failures = list(record.failures) + failures + process_failures(group, record, stop)
    notes = list(record.notes) + notes
    if record.startup_seconds is None:
        failures[:0] = missing_externals(spec, failures)
    elif spec.external:
        # Lockstep waits for every command: a watchdog to the end means the node is gone. In
        # real time a node that lags behind looks the same, so it is said, not counted a failure.
        silent = silent_externals(spec, simulator_events)
        (failures if spec.clock_mode == "lockstep" else notes).extend(silent)
    recording, attempted, unfinished, problems = bag_accounting(spec, supervisor.domain_id, stop)
    failures += problems
    changes = [AppliedChange.from_dict(c) for c in (stats or {}).get("changes", [])]
    if recording is not None and spec.bag_dir is not None and not unfinished:
        changes = recorded_changes(spec.bag_dir, spec.names)
    timings = [
        respawn_timing(r.node, r.at, process_events(record.events, r.process), simulator_events)
        for r in record.restarts
    ]
    health = loop_health(spec, stats, simulator_events)
    status = stop.status or (exit_status.FAILED if failures else exit_status.OK)
    if not status and health is not None and health.problems():
        status = exit_status.LOOP_HEALTH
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
        attempted=attempted,
        health=health,
        bag_unfinished=unfinished,
        steps_run=steps,
        steps_traced=None if stats else steps_of_trace(spec.folder.trace),
    )
