"""The layout of a run folder (``runs/<name>/``): every file the launcher writes and the nodes
fill, by name, in one place.

::

    runs/<name>/
        settings.json          what the run records (servo_sil.graph.prepare.run_settings)
        spec.json              the run's spec: servo-sil run --spec FILE runs it again
        launch_params.yaml     every node's parameters
        params_file.yaml       a copy of --params-file, when given
        composed.json          the nodes of the composed process
        simulator_stats.json   the simulator's statistics (servo_sim.run_statistics)
        simulator.ready        written by the simulator just before step 0 (its wall time)
        trace.npz              the simulator's per-step trace
        run.lock               locked by the launcher and its nodes while the run lives
                               (servo_sil.graph.claim)
        published/             what each node process published, per topic (a memory-mapped
                               ledger per process, servo_sil.ros.ledger)
        events/                what each process reported, one JSON-lines file per pid
                               (servo_sil.events)
        logs/                  one log per process (<process>.log)
        ros_log/               ROS_LOG_DIR of the nodes
        live.ready             the live bridge's address, once it listens
        pids.json              the node processes
        shm.json               shared-memory segments the nodes created
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from servo_sil.interfaces import GraphNames

#: The run folder's lock file (``servo_sil.graph.claim``).
LOCK_FILE = "run.lock"


@dataclass(frozen=True)
class RunFolder:
    """The files of one run folder."""

    path: Path

    @property
    def settings(self) -> Path:
        return self.path / "settings.json"

    @property
    def spec(self) -> Path:
        return self.path / "spec.json"

    @property
    def events(self) -> Path:
        return self.path / "events"

    @property
    def launch_params(self) -> Path:
        return self.path / "launch_params.yaml"

    @property
    def params_file(self) -> Path:
        return self.path / "params_file.yaml"

    @property
    def composed(self) -> Path:
        return self.path / "composed.json"

    @property
    def stats(self) -> Path:
        return self.path / "simulator_stats.json"

    @property
    def ready(self) -> Path:
        """The simulator's start signal: written just before step 0."""
        return self.path / "simulator.ready"

    @property
    def trace(self) -> Path:
        return self.path / "trace.npz"

    @property
    def published(self) -> Path:
        return self.path / "published"

    @property
    def logs(self) -> Path:
        return self.path / "logs"

    @property
    def ros_log(self) -> Path:
        return self.path / "ros_log"

    @property
    def live_ready(self) -> Path:
        return self.path / "live.ready"

    @property
    def lock(self) -> Path:
        """Locked while the run lives (``servo_sil.graph.claim``)."""
        return self.path / LOCK_FILE

    @property
    def pids(self) -> Path:
        return self.path / "pids.json"

    @property
    def shm(self) -> Path:
        return self.path / "shm.json"

    def log(self, process: str) -> Path:
        """The log of one process (``logs/<process>.log``)."""
        return self.logs / f"{process}.log"

    def read_settings(self) -> dict[str, Any]:
        """The run's settings (``settings.json``)."""
        settings: dict[str, Any] = json.loads(self.settings.read_text())
        return settings

    def read_stats(self) -> dict[str, Any] | None:
        """The simulator's statistics, None when it wrote none."""
        if not self.stats.exists():
            return None
        stats: dict[str, Any] = json.loads(self.stats.read_text())
        return stats

    def started(self) -> bool:
        """True once the simulator has signalled that it starts stepping."""
        return self.ready.exists()

    def states_published(self, names: GraphNames) -> int | None:
        """States the simulator published for sure (its ledger, which a killed simulator
        keeps), on ``names``' states topic; None before the first."""
        from servo_sil.ros.ledger import read_ledgers, totals

        count = totals(read_ledgers(self.published)).get(names.joint_states)
        return None if count is None or count.done == 0 else count.done
