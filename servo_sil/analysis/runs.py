"""Load a recorded run (rosbag2 folder) or an offline run (``simulate --csv``) as a RunLog.

A bag holds one message per topic and control sample, each stamped with the simulation time of
the sample it belongs to (``servo_sil.interfaces``). :func:`load_run` puts them back on the
sample grid ``t[k] = t0 + k Ts``: state, reference, applied torque and the internals of the
controller whose command was applied at that sample, with NaN where a message is missing.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from servo_control.base import INTERNAL_SIGNALS
from servo_sil import interfaces
from servo_sil.errors import SilError
from servo_sil.ros.stamps import NANOSECONDS, header_stamp_ns
from servo_sim.loop_spec import Difference
from servo_sim.multiplexer import WATCHDOG_SOURCE
from servo_sim.parameters import CASES
from servo_sim.schedule import AppliedChange
from servo_sim.simulation import RUN_COLUMNS, RunLog, read_csv

#: Internals signal name (``INTERNAL_SIGNALS``) -> RunLog column.
SIGNAL_COLUMNS: dict[str, str] = dict(
    zip(INTERNAL_SIGNALS, ("s", "K", "eta", "in_band", "u_eq"), strict=True)
)

#: applied_effort frame_ids that name no controller: the simulator's own zero torque.
NO_CONTROLLER_IDS: tuple[str, ...] = (WATCHDOG_SOURCE, "none")

#: Columns that must be finite for a sample to count as complete.
ESSENTIAL_COLUMNS: tuple[str, ...] = ("x", "v", "x_ref", "v_ref", "u", "s", "K")

HOW_TO_GET_A_RUN = (
    "give a bag folder recorded by `servo-sil run` (bags/<run-name>/) or a CSV written by"
    " `servo-sil simulate --csv PATH`"
)


@dataclass(frozen=True)
class LoadedRun:
    """One run ready to plot: the per-sample log and what is known about it.

    Attributes
    ----------
    log : RunLog
        Every column of ``RUN_COLUMNS`` (NaN where the source has no value).
    label : str
        Human-readable name, e.g. ``"ASMC nominal"``.
    controller : str or None
        The controller of the run; for a run with a runtime swap the one applied first.
    controllers : tuple of str
        Every controller whose command was applied, in order of first use.
    case : str or None
        ``"nominal"`` or ``"perturbed"`` when known.
    source : Path
        The bag folder or CSV file.
    kind : str
        ``"bag"`` or ``"csv"``.
    active : numpy.ndarray
        Per sample, the controller whose internals fill ``s``, ``K``, ... (str array).
    metadata : dict
        The recorder's settings (bag custom data), plus what the loader found.
    missing : dict
        Stream -> number of samples without a message on it.
    label_given : bool
        True when the label was given by the user rather than built from controller and case.
    changes : tuple of AppliedChange
        Parameter changes (live or scheduled) in the order they took effect.
    gaps : dict
        Stream -> every run of consecutive samples without a message on it (:class:`Gap`).
    """

    log: RunLog
    label: str
    controller: str | None
    controllers: tuple[str, ...]
    case: str | None
    source: Path
    kind: str
    active: np.ndarray
    metadata: dict[str, Any] = field(default_factory=dict)
    missing: dict[str, int] = field(default_factory=dict)
    label_given: bool = False
    changes: tuple[AppliedChange, ...] = ()
    gaps: dict[str, tuple[Gap, ...]] = field(default_factory=dict)

    def setting(self, name: str) -> Any:
        """A run setting or parameter value stored with the run, None if it has none.

        Looked up at the top level of the recorder's settings, then in the run's spec: its
        ``--set`` values, the laws of the run's controllers, the plant, the simulation settings,
        the graph settings (a bag of an older version: its ``parameters`` groups).
        """
        if name in self.metadata:
            return self.metadata[name]
        for group in self.parameter_groups():
            if name in group:
                return group[name]
        return None

    def parameter_groups(self) -> list[dict[str, Any]]:
        """The groups of parameter values the run recorded, in lookup order."""
        spec = self.metadata.get("spec")
        if isinstance(spec, dict):
            loop = spec.get("loop", {})
            laws = loop.get("laws", {})
            groups = [spec.get("overrides", {}), *(laws.get(c, {}) for c in self.controllers)]
            groups += [*laws.values(), loop.get("plant", {}), loop.get("simulation", {})]
            return [g for g in [*groups, spec.get("graph", {})] if isinstance(g, dict)]
        parameters = self.metadata.get("parameters")
        if not isinstance(parameters, dict):
            return []
        order = ["overrides", *self.controllers, *parameters]
        return [parameters[k] for k in order if isinstance(parameters.get(k), dict)]

    @property
    def differences(self) -> tuple[Difference, ...]:
        """The values of the run that differ from its case in ``config/`` as it was when the
        run started (recorded in its spec; none for an offline run or an older bag)."""
        spec = self.metadata.get("spec")
        if not isinstance(spec, dict):
            return ()
        found = spec.get("loop", {}).get("differences", [])
        return tuple(Difference.from_json(d) for d in found if isinstance(d, dict))

    @property
    def incomplete_samples(self) -> int:
        """Samples where any of ESSENTIAL_COLUMNS is NaN."""
        return int(np.count_nonzero(~self.complete_mask()))

    def complete_mask(self) -> np.ndarray:
        """True at the samples where every one of ESSENTIAL_COLUMNS is finite."""
        mask = np.ones(len(self.log), dtype=bool)
        for name in ESSENTIAL_COLUMNS:
            mask &= np.isfinite(self.log[name])
        return mask

    def notes(self) -> list[str]:
        """One line per damaged chunk skipped and per stream with missing samples (empty when
        the run is complete)."""
        n = len(self.log)
        lines = [f"{self.label}: warning: {text}" for text in self.metadata.get("damage", [])]
        if self.kind == "bag" and not isinstance(self.metadata.get("spec"), dict):
            lines.append(
                f"{self.label}: recorded before runs kept their spec: a value the bag does not"
                " hold (J0, lambda) is taken from today's config/"
            )
        if self.metadata.get("undecodable_messages"):
            lines.append(
                f"{self.label}: warning: {self.metadata['undecodable_messages']} message(s)"
                " could not be decoded and were skipped"
            )
        return lines + [
            f"{self.label}: {count} of {n} samples have no {stream} value (left as NaN)"
            + describe_gaps(self.gaps.get(stream, ()))
            for stream, count in self.missing.items()
            if count
        ]

    @property
    def damaged(self) -> bool:
        """Whether the source had damaged parts or undecodable messages (``plot --strict``)."""
        return bool(self.metadata.get("damage") or self.metadata.get("undecodable_messages"))


@dataclass(frozen=True)
class Gap:
    """Consecutive samples without a message on a stream: first and last sample time (s)."""

    start: float
    end: float
    samples: int

    def describe(self) -> str:
        """``1.200-1.299 s (100)``, or ``1.200 s (1)`` for a single sample."""
        span = f"{self.start:.3f} s" if self.samples == 1 else f"{self.start:.3f}-{self.end:.3f} s"
        return f"{span} ({self.samples})"


#: Gaps listed one by one in a note; the rest are counted.
GAPS_LISTED = 5


def describe_gaps(gaps: tuple[Gap, ...]) -> str:
    """``: 2 gaps, at 1.200-1.299 s (100), 1.500 s (1)`` (empty without gaps)."""
    if not gaps:
        return ""
    listed = ", ".join(g.describe() for g in gaps[:GAPS_LISTED])
    more = f" and {len(gaps) - GAPS_LISTED} more" if len(gaps) > GAPS_LISTED else ""
    return f": {len(gaps)} gap{'s' if len(gaps) > 1 else ''}, at {listed}{more}"


def find_gaps(t: np.ndarray, present: np.ndarray) -> tuple[Gap, ...]:
    """Every run of False in ``present`` as a :class:`Gap` with the times ``t`` of its ends."""
    absent = np.concatenate(([False], ~np.asarray(present, dtype=bool), [False]))
    edges = np.flatnonzero(np.diff(absent.astype(np.int8)))
    return tuple(
        Gap(float(t[a]), float(t[b - 1]), int(b - a))
        for a, b in zip(edges[::2], edges[1::2], strict=True)
    )


def controller_title(name: str) -> str:
    """Short display name of a controller: ``"asmc"`` -> ``"ASMC"``."""
    return name.upper()


def run_label(controllers: tuple[str, ...], case: str | None, fallback: str) -> str:
    """``"ASMC nominal"``, ``"SMC+ASMC perturbed"``; ``fallback`` when the controller is unknown."""
    title = "+".join(controller_title(c) for c in controllers) if controllers else fallback
    return f"{title} {case}" if case else title


def name_tokens(path: Path) -> list[str]:
    """Lower-case words of a file or folder name (``asmc_nominal-1`` -> asmc, nominal, 1)."""
    stem = path.name[: -len(path.suffix)] if path.suffix else path.name
    return [t for t in re.split(r"[^0-9a-zA-Z]+", stem.lower()) if t]


def guess_case(path: Path) -> str | None:
    """The case named in the file or folder name, if exactly one is."""
    found = {t for t in name_tokens(path) if t in CASES}
    return found.pop() if len(found) == 1 else None


def guess_controller(path: Path) -> str | None:
    """The registered controller named in the file or folder name, if exactly one is."""
    from servo_control.registry import CONTROLLERS

    found = {t for t in name_tokens(path) if t in CONTROLLERS}
    return found.pop() if len(found) == 1 else None


def nice_period(period: float) -> float:
    """An inferred period rounded to 10 significant digits (1.0000000000010001e-05 -> 1e-05)."""
    return float(f"{period:.10g}") if math.isfinite(period) and period > 0 else period


def load_run(path: str | Path, label: str | None = None) -> LoadedRun:
    """Load a run from a rosbag2 folder or a ``simulate --csv`` file.

    Parameters
    ----------
    path : str or Path
        A bag folder (``metadata.yaml`` + ``.mcap``), its ``metadata.yaml``, or a CSV file.
    label : str, optional
        Overrides the label built from controller and case.

    Raises
    ------
    SilError
        The path does not exist or is neither a readable bag nor a run CSV; the message says what
        to do.
    """
    from servo_sil.bag.writer import METADATA_FILE

    path = Path(path)
    if not path.exists():
        raise SilError(f"{path}: no such bag folder or CSV file; {HOW_TO_GET_A_RUN}")
    if path.is_dir() and not (path / METADATA_FILE).exists() and not any(path.glob("*.mcap")):
        raise SilError(
            f"{path}: folder is not a rosbag2 bag (no {METADATA_FILE}); {HOW_TO_GET_A_RUN}"
        )
    if path.is_dir() or path.suffix == ".mcap" or path.name == METADATA_FILE:
        return load_bag(path, label)  # the bag reader locates it and says what is wrong
    return load_csv(path, label)


def load_csv(path: Path, label: str | None = None) -> LoadedRun:
    """Load a ``simulate --csv`` file; columns it lacks (eta, in_band, u_eq) are NaN."""
    required = ("t", "x", "v", "x_ref", "v_ref", "e1", "e2", "s", "u", "K")
    try:
        with path.open(encoding="utf-8") as stream:
            header = [name.strip() for name in stream.readline().split(",")]
    except (OSError, UnicodeDecodeError) as error:
        raise SilError(f"{path}: cannot read it ({error}); {HOW_TO_GET_A_RUN}") from None
    absent = [name for name in required if name not in header]
    if absent:
        raise SilError(
            f"{path}: not a run CSV, no column {', '.join(absent)} (expected the header of"
            f" `servo-sil simulate --csv`: {','.join(RUN_COLUMNS[:11])})"
        )
    try:
        log = read_csv(str(path))
        n = np.atleast_1d(log["t"]).size
    except (ValueError, OSError, KeyError, TypeError) as error:
        raise SilError(
            f"{path}: cannot read it as a run CSV ({error}); {HOW_TO_GET_A_RUN}"
        ) from None
    if n < 2:
        raise SilError(f"{path}: the CSV has {n} sample(s); a run needs at least 2")
    t = np.atleast_1d(log["t"]).astype(float)
    bad = np.flatnonzero(~np.isfinite(t))
    if len(bad):
        raise SilError(
            f"{path}: line {int(bad[0]) + 2} has no number in column t (text or empty?);"
            f" {HOW_TO_GET_A_RUN}"
        )
    backwards = np.flatnonzero(np.diff(t) <= 0)
    if len(backwards):
        raise SilError(
            f"{path}: time goes backwards or stands still at line {int(backwards[0]) + 3};"
            " a run CSV has one row per sample in time order"
        )
    columns = {
        name: np.atleast_1d(log.columns[name]).astype(float)
        if name in log.columns
        else np.full(n, np.nan)
        for name in RUN_COLUMNS
    }
    controller = guess_controller(path)
    case = guess_case(path)
    controllers = (controller,) if controller else ()
    return LoadedRun(
        log=RunLog(columns, nice_period(log.control_period)),
        label=label or run_label(controllers, case, path.stem),
        controller=controller,
        controllers=controllers,
        case=case,
        source=path,
        kind="csv",
        active=np.full(n, controller or "", dtype=object),
        metadata={"source": str(path), "kind": "csv"},
        missing={},
        label_given=label is not None,
    )


def loaded_from_log(
    log: RunLog, controller: str, case: str, source: Path, label: str | None = None
) -> LoadedRun:
    """A run computed in this process (offline ``simulate``), ready to plot."""
    n = len(log)
    return LoadedRun(
        log=log,
        label=label or run_label((controller,), case, controller),
        controller=controller,
        controllers=(controller,),
        case=case,
        source=source,
        kind="offline",
        active=np.full(n, controller, dtype=object),
        metadata={"source": str(source), "kind": "offline"},
        label_given=label is not None,
        changes=log.changes,
    )


def parse_custom_data(custom: Mapping[str, str] | None) -> dict[str, Any]:
    """The run settings of a bag's custom data: JSON values decoded, JSON objects merged in."""
    settings: dict[str, Any] = {}
    nested: dict[str, Any] = {}
    for key, text in (custom or {}).items():
        try:
            value = json.loads(text)
        except (TypeError, ValueError):
            value = text
        if isinstance(value, dict):
            nested.update(value)
        else:
            settings[key] = value
    return {**nested, **settings}


def topic_controllers(topics: list[str], topic_of: Any) -> list[str]:
    """Controller names ``c`` for which ``topic_of(c)`` (a full name) is among ``topics``."""
    names = []
    for topic in topics:
        parts = topic.split("/")
        if len(parts) >= 3 and topic_of(parts[-2]) == topic:
            names.append(parts[-2])
    return sorted(set(names))


def bag_names(topics: list[str], settings: Mapping[str, Any], path: Path) -> interfaces.GraphNames:
    """The names of the graph a bag recorded: under the namespace its settings name, else the
    one whose topics it holds (SilError when it holds several graphs)."""
    recorded = settings.get("namespace")
    try:
        return interfaces.GraphNames.of_topics(
            topics, recorded if isinstance(recorded, str) else None
        )
    except ValueError as error:
        raise SilError(f"{path}: {error}") from None


def first(values: Any) -> float:
    """``values[0]`` as a float, NaN if the array is empty."""
    return float(values[0]) if len(values) else math.nan


class _Stream:
    """Header stamps (ns) and decoded values of one topic, in bag order."""

    def __init__(self) -> None:
        self.stamps: list[int] = []
        self.values: list[Any] = []

    def add(self, ns: int, value: Any) -> None:
        self.stamps.append(ns)
        self.values.append(value)


def load_bag(path: Path, label: str | None = None) -> LoadedRun:
    """Load a rosbag2 folder of a SIL run (see the module docstring for the alignment).

    ``path`` is the bag folder, its ``metadata.yaml`` or its ``.mcap`` file; a missing, cut-off
    or unreadable bag raises the bag reader's error (:mod:`servo_sil.bag.reader`). A damaged
    chunk is skipped with a note (``LoadedRun.notes``) naming the chunk and its log times; its
    samples are NaN like any missing message.
    """
    from servo_sil.bag.errors import BagError
    from servo_sil.bag.reader import BagReader

    damage: list[str] = []
    undecodable = 0
    try:
        with BagReader(path) as reader:
            path = reader.path
            settings = parse_custom_data(reader.custom_data)
            topics = sorted(reader.topics)
            names = bag_names(topics, settings, path)
            for needed in (names.joint_states, names.reference):
                if needed not in topics:
                    raise SilError(
                        f"{path}: the bag has no {needed} topic, so it is not a recording of the"
                        f" servo graph (topics: {', '.join(topics) or 'none'})"
                    )
            commanders = topic_controllers(topics, names.command)
            reporters = topic_controllers(topics, names.internals)
            wanted = {
                names.joint_states: "state",
                names.reference: "reference",
                names.applied_effort: "applied",
                **{names.internals(name): name for name in reporters},
            }
            streams = {key: _Stream() for key in wanted.values()}
            changes: list[AppliedChange] = []
            present = [t for t in reader.topics if t in wanted or t == names.parameter_changes]
            for raw in reader.messages(present, on_damage=damage.append):
                try:
                    message = reader.deserialize(raw)
                    if raw.topic == names.parameter_changes:
                        with contextlib.suppress(ValueError, KeyError, TypeError):
                            changes.append(AppliedChange.from_dict(json.loads(message.data)))
                        continue
                    _take(streams[wanted[raw.topic]], wanted[raw.topic], message)
                except (BagError, AttributeError, IndexError, TypeError, ValueError):
                    undecodable += 1
            duration_ns = int(reader.duration_ns)
    except BagError as error:
        raise SilError(str(error)) from None
    loaded = _assemble(path, label, settings, streams, commanders, reporters, duration_ns, names)
    loaded.metadata["damage"] = damage
    loaded.metadata["undecodable_messages"] = undecodable
    ordered = tuple(sorted(changes, key=lambda c: (c.step, c.node)))
    return dataclasses.replace(loaded, changes=ordered)


def _take(stream: _Stream, key: str, message: Any) -> None:
    """Add one decoded message to its stream."""
    ns = header_stamp_ns(message)
    if key == "state":
        stream.add(ns, (first(message.position), first(message.velocity), first(message.effort)))
    elif key == "reference":
        for point_ns, x_ref, v_ref, a_ref in interfaces.reference_points(message):
            stream.add(point_ns, (x_ref, v_ref, a_ref))
    elif key == "applied":
        for stamp, torque, source in interfaces.applied_samples(message):
            stream.add(stamp, (torque, source))
    else:
        for stamp, values in interfaces.internals_samples(message):
            stream.add(stamp, values)


@dataclass(frozen=True)
class _Grid:
    """The sample grid of a bag: ``t[k] = t0 + k Ts`` for k in [0, n)."""

    t0_ns: int
    period: float
    n: int

    @property
    def period_ns(self) -> float:
        return self.period * NANOSECONDS

    def indices(self, stream: _Stream) -> np.ndarray:
        """Grid index of each message of ``stream`` (nearest sample; may fall outside)."""
        ns = np.asarray(stream.stamps, dtype=np.int64)
        return np.rint((ns - self.t0_ns) / self.period_ns).astype(np.int64)

    def inside(self, stream: _Stream) -> tuple[np.ndarray, np.ndarray]:
        """Grid indices and the positions in ``stream`` of its messages that fall on the grid."""
        k = self.indices(stream)
        return k, np.flatnonzero((k >= 0) & (k < self.n))

    def place(self, stream: _Stream, width: int) -> tuple[np.ndarray, np.ndarray]:
        """Values on the grid (NaN where absent) and a mask of present samples."""
        grid = np.full((self.n, width), np.nan)
        present = np.zeros(self.n, dtype=bool)
        if stream.stamps:
            k = self.indices(stream)
            keep = (k >= 0) & (k < self.n)
            rows = np.asarray([stream.values[i][:width] for i in np.flatnonzero(keep)], dtype=float)
            if len(rows):
                grid[k[keep]] = rows.reshape(-1, width)
                present[k[keep]] = True
        return grid, present


def _sample_grid(path: Path, settings: Mapping[str, Any], state: _Stream, topic: str) -> _Grid:
    """The grid of the state's stamps: Ts from the settings, else the median stamp step."""
    if len(state.stamps) < 2:
        raise SilError(
            f"{path}: the bag has {len(state.stamps)} {topic} message(s);"
            " a run needs at least 2 (was the simulator running while it recorded?)"
        )
    state_ns = np.asarray(state.stamps, dtype=np.int64)
    period = settings.get("control_period")
    try:
        period = float(period) if period is not None else math.nan
    except (TypeError, ValueError):
        period = math.nan
    if not (math.isfinite(period) and period > 0):
        steps = np.diff(np.unique(state_ns)).astype(np.float64)
        period = nice_period(float(np.median(steps)) * 1e-9)
    t0_ns = int(state_ns.min())
    n = round((int(state_ns.max()) - t0_ns) / (period * NANOSECONDS)) + 1
    return _Grid(t0_ns, period, n)


def _applied_torque(
    grid: _Grid, applied: _Stream, state_effort: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Torque per sample and who applied it (the applied_effort frame_id).

    Where /servo/applied_effort has no message, the next state's effort (the torque of the
    period that ends at its stamp) fills in. Returns ``u``, whether /servo/applied_effort had
    the sample, the frame ids, and the samples filled from the state.
    """
    u = np.full(grid.n, np.nan)
    applied_present = np.zeros(grid.n, dtype=bool)
    frame_ids = np.full(grid.n, "", dtype=object)
    if applied.stamps:
        k, inside = grid.inside(applied)
        for i in inside:
            u[k[i]], frame_ids[k[i]] = applied.values[i]
            applied_present[k[i]] = True
    from_state = ~applied_present[:-1] & np.isfinite(state_effort[1:])
    u[:-1][from_state] = state_effort[1:][from_state]
    return u, applied_present, frame_ids, from_state


def _active_controllers(
    frame_ids: np.ndarray,
    configured: Any,
    commanders: list[str],
    reporters: list[str],
) -> np.ndarray:
    """Per sample, the controller whose internals describe it: the one whose command was
    applied last (before the first, the configured controller, else the first seen)."""
    controllers_seen = [c for c in dict.fromkeys(frame_ids) if c in commanders or c in reporters]
    pool = reporters or commanders
    if isinstance(configured, str) and (configured in pool or not pool):
        current = configured
    elif controllers_seen:
        current = controllers_seen[0]
    else:
        current = pool[0] if pool else ""
    active = np.empty(len(frame_ids), dtype=object)
    for k in range(len(frame_ids)):
        if frame_ids[k] in pool:
            current = frame_ids[k]
        active[k] = current
    return active


def _internals(
    grid: _Grid, streams: Mapping[str, _Stream], reporters: list[str], active: np.ndarray
) -> dict[str, np.ndarray]:
    """The columns of SIGNAL_COLUMNS: each sample from the internals of its active controller."""
    columns = {column: np.full(grid.n, np.nan) for column in SIGNAL_COLUMNS.values()}
    placed: dict[str, np.ndarray] = {}
    for name in reporters:
        stream = streams[name]
        values_grid = np.full((grid.n, len(SIGNAL_COLUMNS)), np.nan)
        if stream.stamps:
            k, inside = grid.inside(stream)
            for i in inside:
                values = stream.values[i]
                values_grid[k[i]] = [values.get(signal, math.nan) for signal in SIGNAL_COLUMNS]
        placed[name] = values_grid
    for name, values_grid in placed.items():
        rows = active == name
        for j, column in enumerate(SIGNAL_COLUMNS.values()):
            columns[column][rows] = values_grid[rows, j]
    return columns


def _assemble(
    path: Path,
    label: str | None,
    settings: dict[str, Any],
    streams: dict[str, _Stream],
    commanders: list[str],
    reporters: list[str],
    duration_ns: int,
    names: interfaces.GraphNames,
) -> LoadedRun:
    """Put the streams of a bag on the sample grid: grid, state and reference, torque, trailing
    samples cut, active controller, its internals, what is missing."""
    grid = _sample_grid(path, settings, streams["state"], names.joint_states)
    columns: dict[str, np.ndarray] = {"t": grid.t0_ns * 1e-9 + np.arange(grid.n) * grid.period}
    state_grid, state_present = grid.place(streams["state"], 3)
    columns["x"], columns["v"] = state_grid[:, 0], state_grid[:, 1]
    reference_grid, reference_present = grid.place(streams["reference"], 3)
    columns["x_ref"], columns["v_ref"], columns["a_ref"] = reference_grid.T
    columns["e1"] = columns["x"] - columns["x_ref"]
    columns["e2"] = columns["v"] - columns["v_ref"]
    u, _, frame_ids, from_state = _applied_torque(grid, streams["applied"], state_grid[:, 2])
    columns["u"] = u

    # The simulator publishes the state that ends the run, but applies no torque after it.
    last_torque = np.flatnonzero(np.isfinite(u))
    keep = int(last_torque[-1]) + 1 if len(last_torque) else grid.n
    trailing = grid.n - keep
    if trailing:
        grid = dataclasses.replace(grid, n=keep)
        columns = {name: values[:keep] for name, values in columns.items()}
        u, frame_ids = u[:keep], frame_ids[:keep]
        state_present, reference_present = state_present[:keep], reference_present[:keep]
    n = grid.n

    active = _active_controllers(frame_ids, settings.get("controller"), commanders, reporters)
    controllers = tuple(dict.fromkeys(c for c in active if c))
    columns.update(_internals(grid, streams, reporters, active))

    present = {
        names.joint_states: state_present,
        names.reference: reference_present,
        names.applied_effort: np.isfinite(u),
        "controller internals": np.isfinite(columns["s"]),
    }
    missing = {stream: int(n - mask.sum()) for stream, mask in present.items()}
    gaps = {stream: find_gaps(columns["t"], mask) for stream, mask in present.items()}
    case = settings.get("case") if isinstance(settings.get("case"), str) else guess_case(path)
    metadata = {
        **settings,
        "source": str(path),
        "kind": "bag",
        "bag_duration": duration_ns * 1e-9,
        "applied_effort_from_joint_states": int(from_state.sum()),
        "trailing_samples_without_torque": trailing,
        "watchdog_samples": int(np.count_nonzero(np.isin(frame_ids, NO_CONTROLLER_IDS))),
    }
    log = RunLog({name: columns[name] for name in RUN_COLUMNS}, grid.period)
    return LoadedRun(
        log=log,
        label=label or run_label(controllers, case, path.name),
        controller=controllers[0] if controllers else None,
        controllers=controllers,
        case=case,
        source=path,
        kind="bag",
        active=active,
        metadata=metadata,
        missing=missing,
        label_given=label is not None,
        gaps={stream: found for stream, found in gaps.items() if found},
    )


def recorded_run(settings: Mapping[str, Any] | None) -> list[str]:
    """What a bag says about the run that recorded it (its spec, the versions): a line for what
    ran, one per value that differs from its case, one for the versions; empty for a bag that
    holds no spec (an older version)."""
    spec = (settings or {}).get("spec")
    if not isinstance(spec, dict):
        return []
    loop = spec.get("loop", {})
    simulation = loop.get("simulation", {})
    duration, period = simulation.get("duration", 0.0), simulation.get("control_period", 0.0)
    lines = [
        f"recorded run {spec.get('name')}: {'+'.join(loop.get('controllers', []))} on"
        f" {loop.get('case')} parameters, {spec.get('clock_mode')}, {spec.get('layout')} layout,"
        f" {duration:g} s at Ts = {period:g} s"
    ]
    lines += [
        f"  differs from config/: {Difference.from_json(d).label}"
        for d in loop.get("differences", [])
    ]
    versions = (settings or {}).get("versions") or {}
    if versions:
        lines.append("  ran on " + ", ".join(f"{k} {v}" for k, v in versions.items()))
    return lines
