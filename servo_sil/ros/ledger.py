"""What each node process published, per topic, in a file that outlives the process.

Every process of a run keeps its publish counts in a small memory-mapped file of the run folder
(``published/<process>.<pid>.ledger``, the topics of its slots beside it in ``.topics.json``).
A count is a store into the mapping, so it is in the file the moment it is made, whatever ends
the process, SIGKILL included (the kernel keeps a shared file mapping's pages): the launcher and
the recorder read what a killed node published, and tell a dead node from a foreign graph.

Each topic has two counters: ``attempted`` is raised before the rcl publish call and ``done``
after it, so a process killed inside a publish published between ``done`` and ``attempted``
messages of that topic (:class:`PublishCount`).

No rclpy here: the launcher reads ledgers without a ROS context.
"""

from __future__ import annotations

import json
import mmap
import os
from dataclasses import dataclass
from pathlib import Path

MAGIC = b"SILLEDG1"
#: Topics one process can count (two 8-byte counters each).
SLOTS = 64
_HEADER = len(MAGIC)
_SIZE = _HEADER + 16 * SLOTS
LEDGER_SUFFIX = ".ledger"
TOPICS_SUFFIX = ".topics.json"


@dataclass(frozen=True)
class PublishCount:
    """Messages of one topic: at least ``done``, at most ``attempted`` went out."""

    done: int
    attempted: int

    def __add__(self, other: PublishCount) -> PublishCount:
        return PublishCount(self.done + other.done, self.attempted + other.attempted)


@dataclass(frozen=True)
class ProcessLedger:
    """The counts one process left: its name, pid and ``{topic: PublishCount}``."""

    process: str
    pid: int
    counts: dict[str, PublishCount]


class PublishLedger:
    """The counters of this process (in a file of ``folder``, or in memory without one).

    :meth:`slot` gives a topic its counters; a publisher raises ``counters[2 * slot]``
    (attempted) before it publishes and ``counters[2 * slot + 1]`` (done) after.
    """

    def __init__(self, folder: str | os.PathLike[str] | None, process: str) -> None:
        self.topics: list[str] = []
        self._topics_path: Path | None = None
        if folder:
            base = Path(folder) / f"{process}.{os.getpid()}"
            base.parent.mkdir(parents=True, exist_ok=True)
            path = base.with_name(base.name + LEDGER_SUFFIX)
            with open(path, "w+b") as file:
                file.write(MAGIC + bytes(_SIZE - _HEADER))
                file.flush()
                self._buffer: mmap.mmap | bytearray = mmap.mmap(file.fileno(), _SIZE)
            self._topics_path = base.with_name(base.name + TOPICS_SUFFIX)
            self._write_topics()
        else:
            self._buffer = bytearray(MAGIC + bytes(_SIZE - _HEADER))
        #: ``attempted, done`` of slot i at ``2 i, 2 i + 1``.
        self.counters = memoryview(self._buffer)[_HEADER:].cast("Q")

    def slot(self, topic: str) -> int:
        """The slot of ``topic`` (made on first use)."""
        if topic in self.topics:
            return self.topics.index(topic)
        if len(self.topics) == SLOTS:
            raise ValueError(f"a process counts at most {SLOTS} topics ({topic})")
        self.topics.append(topic)
        self._write_topics()
        return len(self.topics) - 1

    def counts(self) -> dict[str, PublishCount]:
        """``{topic: PublishCount}`` so far."""
        c = self.counters
        return {t: PublishCount(c[2 * i + 1], c[2 * i]) for i, t in enumerate(self.topics)}

    def _write_topics(self) -> None:
        if self._topics_path is None:
            return
        tmp = self._topics_path.with_name(self._topics_path.name + ".tmp")
        tmp.write_text(json.dumps(self.topics))
        tmp.replace(self._topics_path)


_LEDGER: PublishLedger | None = None


def process_ledger(folder: str | os.PathLike[str] | None, process: str) -> PublishLedger:
    """The ledger of this process (the first call decides its folder and name)."""
    global _LEDGER
    if _LEDGER is None:
        _LEDGER = PublishLedger(folder, process)
    return _LEDGER


def read_ledgers(folder: str | os.PathLike[str] | None) -> list[ProcessLedger]:
    """Every process ledger in ``folder`` (none without a folder), in name order."""
    if not folder or not Path(folder).is_dir():
        return []
    found = []
    for topics_path in sorted(Path(folder).glob("*" + TOPICS_SUFFIX)):
        base = topics_path.name[: -len(TOPICS_SUFFIX)]
        process, _, pid = base.rpartition(".")
        try:
            topics = json.loads(topics_path.read_text())
            data = (topics_path.parent / (base + LEDGER_SUFFIX)).read_bytes()
        except (OSError, ValueError):
            continue
        if len(data) != _SIZE or not data.startswith(MAGIC) or not isinstance(topics, list):
            continue
        c = memoryview(data)[_HEADER:].cast("Q")
        counts = {str(t): PublishCount(c[2 * i + 1], c[2 * i]) for i, t in enumerate(topics)}
        found.append(ProcessLedger(process, int(pid) if pid.isdigit() else 0, counts))
    return found


def totals(ledgers: list[ProcessLedger]) -> dict[str, PublishCount]:
    """``{topic: PublishCount}`` summed over processes."""
    summed: dict[str, PublishCount] = {}
    for ledger in ledgers:
        for topic, count in ledger.counts.items():
            summed[topic] = summed.get(topic, PublishCount(0, 0)) + count
    return summed
