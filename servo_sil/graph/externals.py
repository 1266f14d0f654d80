"""Controllers of a run that run elsewhere (``servo-sil run --external``, ``servo-sil exec``):
how to start them, and what the run can tell about them from here."""

from __future__ import annotations

from collections.abc import Iterable, Mapping

from servo_sil.events import CommandsMissing, CommandsResumed, Event
from servo_sil.graph.spec import RunSpec


def node_command_line(spec: RunSpec, node: str, domain_id: int) -> str:
    """The ``servo-sil exec`` command that starts ``node`` of this run on another host."""
    words = ["servo-sil", "exec", node, "--domain-id", str(domain_id), "--case", spec.case]
    if spec.namespace:
        words += ["--namespace", spec.namespace]
    words += ["--clock", spec.clock_mode]
    words += ["--control-period", f"{spec.settings.control_period:g}"]
    if not spec.discovery.loopback_only:
        words += ["--discovery-range", spec.discovery.range]
    words += [f"--set {name}={value}" for name, value in spec.overrides.items()]
    return " ".join(words)


def external_instructions(spec: RunSpec, domain_id: int) -> list[str]:
    """What the run says about its external controllers before it waits for them."""
    if not spec.external:
        return []
    nodes = spec.external_nodes
    lines = [
        f"waiting up to {spec.graph.startup_timeout:g} s for the external node(s)"
        f" {', '.join(nodes)}; start each on its host with:"
    ]
    peer_hint = " --peer THIS_HOST" if spec.discovery.peers else ""
    return lines + [f"  {node_command_line(spec, node, domain_id)}{peer_hint}" for node in nodes]


def missing_externals(spec: RunSpec, failures: Iterable[str]) -> list[str]:
    """One line per external controller whose command topic never got its publisher."""
    text = "\n".join(failures)
    names = spec.names
    return [
        f"external node {node} did not join the graph within startup_timeout"
        f" (no publisher on {names.command(name)}): is it running, on the same"
        " ROS_DOMAIN_ID and namespace, with discovery that reaches this host?"
        for name, node in zip(spec.external, spec.external_nodes, strict=True)
        if f"{names.command(name)}: 0/" in text
    ]


def silent_externals(spec: RunSpec, simulator_events: Iterable[Event]) -> list[str]:
    """External controllers that stopped answering and never came back (the simulator's watchdog
    held zero torque to the end): the launcher cannot see their process, only that."""
    last: dict[str, Event] = {}
    for event in simulator_events:
        if isinstance(event, (CommandsMissing, CommandsResumed)):
            last[event.controller] = event
    lost = []
    for name, node in zip(spec.external, spec.external_nodes, strict=True):
        final = last.get(name)
        if isinstance(final, CommandsMissing):
            cause = (
                "" if spec.clock_mode == "lockstep" else ", or lags by more than command_timeout"
            )
            lost.append(
                f"external node {node} stopped answering in time at step {final.step} and never"
                " caught up: the watchdog held zero torque to the end of the run (the node died"
                f" or lost its link{cause})"
            )
    return lost


def without_external_topics(
    spec: RunSpec, recording: Mapping[str, tuple[int, int]]
) -> dict[str, tuple[int, int]]:
    """The accounting without the external nodes' topics: what they published is not known here
    (their completeness shows in the bag itself: ``servo-sil bag info``, ``load_run``)."""
    names = spec.names
    ours = set(names.graph_topics([]))
    theirs = {t for name in spec.external for t in names.graph_topics([name])} - ours
    return {topic: counts for topic, counts in recording.items() if topic not in theirs}
