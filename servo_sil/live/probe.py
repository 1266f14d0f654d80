"""``servo-sil live probe``: watch a live view as the Foxglove app would, without the app.

Connects to a bridge, lists the advertised channels, subscribes to the servo's topics for a
while, decodes what arrives (rosbags, from the channels' CDR bytes) and prints one row per
topic: messages, rate, simulation-time span. ``--plot PNG`` draws what arrived: angle and
reference, position error, and the applied torque coloured by the controller that produced it.
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from servo_sil.interfaces import GraphNames, applied_samples, reference_points
from servo_sil.ros.stamps import NANOSECONDS as NS

#: The graph (root namespace) the probe watches.
NAMES = GraphNames()
JOINT_STATE_TOPIC, REFERENCE_TOPIC, APPLIED_EFFORT_TOPIC = (
    NAMES.joint_states, NAMES.reference, NAMES.applied_effort,
)  # fmt: skip
DEFAULT_TOPICS = (JOINT_STATE_TOPIC, REFERENCE_TOPIC, APPLIED_EFFORT_TOPIC)


@dataclass
class ProbeResult:
    """What a probe saw: channels (topic -> type), per-topic decoded messages with log time."""

    channels: dict[str, str] = field(default_factory=dict)
    messages: dict[str, list[tuple[int, Any]]] = field(default_factory=dict)
    seconds: float = 0.0

    def rows(self) -> list[tuple[str, str, int, float, str]]:
        """(topic, type, messages, rate Hz of wall time, simulation-time span)."""
        out = []
        for topic, received in self.messages.items():
            span = "-"
            if received:
                span = f"{received[0][0] / NS:.3f} .. {received[-1][0] / NS:.3f} s"
            rate = len(received) / self.seconds if self.seconds else 0.0
            out.append((topic, self.channels.get(topic, "?"), len(received), rate, span))
        return out


def probe(
    url: str, topics: Sequence[str], duration: float, say: Callable[[str], None] = print
) -> ProbeResult:
    """Subscribe to ``topics`` at ``url`` for ``duration`` s (wall) and decode what arrives."""
    from servo_sil.bag.schemas import typestore
    from servo_sil.errors import SilError
    from servo_sil.live.client import LiveClient

    try:
        client = LiveClient(url)
    except Exception as error:  # OSError, websockets' handshake errors
        raise SilError(f"cannot connect to {url}: {error}") from None
    result = ProbeResult()
    with client:
        client.wait_for(lambda: set(topics) <= set(client.topics()), 10.0)
        advertised = client.topics()
        result.channels = {t: c["schemaName"] for t, c in sorted(advertised.items())}
        say(
            f"{url}: {len(advertised)} channels, capabilities"
            f" {', '.join((client.server_info or {}).get('capabilities', []))}"
        )
        wanted = [t for t in topics if t in advertised]
        missing = sorted(set(topics) - set(wanted))
        if missing:
            say(f"not advertised (yet): {', '.join(missing)}")
        if not wanted:
            raise SilError(f"{url} advertises none of {', '.join(topics)}: is a graph running?")
        client.subscribe(wanted)
        started = time.monotonic()
        time.sleep(duration)
        result.seconds = time.monotonic() - started
        received = list(client.messages)
    store = typestore()
    result.messages = {t: [] for t in wanted}
    for message in received:
        msgtype = result.channels[message.topic]
        result.messages[message.topic].append(
            (message.log_time_ns, store.deserialize_cdr(message.data, msgtype))
        )
    return result


def legend_above(ax: Any, **extra: Any) -> None:
    """The axes' legend in one row above it: inside, it would hide some of the points."""
    handles, _ = ax.get_legend_handles_labels()
    if handles:
        ax.legend(
            loc="lower left",
            bbox_to_anchor=(0.0, 1.0),
            ncol=len(handles),
            fontsize=8,
            frameon=False,
            borderaxespad=0.2,
            **extra,
        )


def source_colour(source: str, index: int) -> str:
    """A controller's colour of every other figure (its registry entry), else a spare one."""
    from servo_control.registry import CONTROLLERS

    kind = CONTROLLERS.get(source)
    return kind.color if kind is not None else f"C{index + 4}"


def mark_source_changes(axes: Sequence[Any], applied: Sequence[tuple[int, float, str]]) -> None:
    """A dotted vertical line on every panel where the applied torque changes source."""
    ordered = sorted(applied)
    for (_, _, before), (stamp, _, after) in itertools.pairwise(ordered):
        if after != before:
            for ax in axes:
                ax.axvline(stamp / NS, color="0.4", linestyle=":", linewidth=1.0)
            axes[-1].annotate(
                f" to {after}",
                (stamp / NS, 0.02),
                xycoords=("data", "axes fraction"),
                fontsize=7,
                color="0.3",
            )


def plot_probe(result: ProbeResult, out: Path) -> Path:
    """Angle and reference, position error, applied torque by source, against simulation time."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    states = result.messages.get(JOINT_STATE_TOPIC, [])
    if not states:
        from servo_sil.errors import SilError

        raise SilError(f"nothing received on {JOINT_STATE_TOPIC}: nothing to plot")
    t = np.array([stamp for stamp, _ in states]) / NS
    x = np.array([m.position[0] for _, m in states])
    reference = {
        stamp: xd
        for _, msg in result.messages.get(REFERENCE_TOPIC, [])
        for stamp, xd, _v, _a in reference_points(msg)
    }
    fig, axes = plt.subplots(3, 1, figsize=(9, 7), sharex=True, constrained_layout=True)
    axes[0].plot(t, x, ".", ms=3, label=f"angle x ({JOINT_STATE_TOPIC})")
    paired = [(s / NS, x[i] - reference[s]) for i, (s, _) in enumerate(states) if s in reference]
    if reference:
        ref_t = np.array(sorted(reference)) / NS
        ref_x = [reference[s] for s in sorted(reference)]
        axes[0].plot(ref_t, ref_x, "-", lw=1, color="k", label=f"reference x_d ({REFERENCE_TOPIC})")
    axes[0].set_ylabel("angle (rad)")
    legend_above(axes[0])
    if paired:
        axes[1].plot(*zip(*paired, strict=True), ".", ms=3, color="0.25")
    axes[1].set_ylabel("e1 = x - x_d (rad)")
    axes[1].axhline(0.0, color="k", lw=0.5)
    applied = [
        sample
        for _, m in result.messages.get(APPLIED_EFFORT_TOPIC, [])
        for sample in applied_samples(m)
    ]
    for i, source in enumerate(sorted({source for _, _, source in applied})):
        points = [(s / NS, u) for s, u, who in applied if who == source]
        axes[2].plot(
            *zip(*points, strict=True), ".", ms=3, color=source_colour(source, i), label=source
        )
    mark_source_changes(axes, applied)
    title = f"{APPLIED_EFFORT_TOPIC}, applied by"
    legend_above(axes[2], title=title, title_fontsize=8, alignment="left")
    axes[2].set_ylabel("applied torque (N m)")
    axes[2].set_xlabel("simulation time (s): message log time as received")
    rates = ", ".join(f"{topic} {n} msgs" for topic, _t, n, _r, _s in result.rows())
    fig.suptitle(f"What a live-view client received in {result.seconds:.1f} s: {rates}", fontsize=9)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
