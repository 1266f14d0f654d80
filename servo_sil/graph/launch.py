"""Start, watch and stop the SIL graph: the Python replacement for ``ros2 launch``.

A run goes through its phases in order, each a unit of its own:

1. resolve: the options become a checked :class:`~servo_sil.graph.spec.RunSpec`
   (:func:`servo_sil.graph.spec.resolve`); nothing starts if anything is wrong;
2. prepare: the run folder, each node's parameters, the commands and their environment
   (:mod:`servo_sil.graph.prepare`);
3. start: one process per node, or the composed process (:meth:`Supervisor.start`);
4. wait until ready: until the simulator reports that it steps
   (:meth:`Supervisor.wait_until_ready`);
5. supervise: deaths, respawns, progress, the deadline (:meth:`Supervisor.supervise`);
6. stop: simulator first, recorder last so the bag holds everything (:mod:`servo_sil.graph.stop`);
7. collect: statistics, failures, the bag's accounting (:mod:`servo_sil.graph.collect`).

Every process gets a clean environment (loopback discovery unless asked, the run's own
ROS_DOMAIN_ID, logs and events under the run folder) and stops when this process dies.
"""

from __future__ import annotations

import shutil
import time
from collections.abc import Callable

from servo_sil import interfaces
from servo_sil.graph.claim import claim_run_folder
from servo_sil.graph.collect import RunOutcome, collect
from servo_sil.graph.externals import external_instructions
from servo_sil.graph.prepare import node_commands, run_environment, write_run_folder
from servo_sil.graph.processes import (
    ManagedProcess,
    ProcessGroup,
    StopRequestedError,
    StopSignals,
    reserve_domain,
)
from servo_sil.graph.spec import GraphRun, RunSpec, resolve
from servo_sil.graph.stop import stop_graph
from servo_sil.graph.supervise import Supervisor, banner, live_banner
from servo_sil.network import shm

#: ``on_started(processes)``: called once every process of the graph was started.
OnStarted = Callable[[dict[str, ManagedProcess]], None]


def launch(
    run: GraphRun | RunSpec, say: Callable[[str], None] = print, on_started: OnStarted | None = None
) -> RunOutcome:
    """Run the graph to completion (or Ctrl-C / SIGTERM / SIGHUP) and return what it reported.

    ``run`` is resolved first (a :class:`GraphRun`) or taken as it is (a :class:`RunSpec`).
    ``on_started(processes)`` is called once every node process has been started (tests use it
    to inject faults); the PIDs are also in ``<run dir>/pids.json``. The run's folder is claimed
    first (``servo_sil.graph.claim``: a name in use is refused, ``overwrite`` replaces a finished
    run), then its domain id is locked (``servo_sil.locks``); this process and its nodes hold
    both until the last of them exits; every node stops when this process dies
    (``processes.watch_lifeline``).
    """
    spec = run if isinstance(run, RunSpec) else resolve(run)
    claim = claim_run_folder(spec.run_dir, spec.bag_dir, spec.overwrite)
    try:
        domain = reserve_domain(spec.domain_id, spec.name, spec.namespace)
    except BaseException:
        claim.release()
        shutil.rmtree(spec.run_dir, ignore_errors=True)  # nothing ran: the name is free again
        raise
    try:
        return run_graph(spec, domain.domain_id, (domain.fd, claim.fd), say, on_started)
    finally:
        domain.release()
        claim.release()


def run_graph(
    spec: RunSpec,
    domain_id: int,
    inherit_fds: tuple[int | None, ...],
    say: Callable[[str], None],
    on_started: OnStarted | None = None,
) -> RunOutcome:
    """Phases 2 to 7 of a resolved run on a reserved domain (see the module docstring);
    ``inherit_fds``: the locks every node process holds (the domain's, the run folder's)."""
    started = time.monotonic()
    write_run_folder(spec, domain_id)
    commands = node_commands(spec)
    inherit = tuple(fd for fd in inherit_fds if fd is not None)
    env = run_environment(spec, domain_id)
    group = ProcessGroup(env, log_dir=spec.folder.logs, inherit_fds=inherit)
    # Shared memory a killed earlier run on this domain left behind (this run holds its lock).
    shm.clean(shm.recorded(shm.registry(domain_id)), domain_id)
    with StopSignals() as signals:
        supervisor = Supervisor(spec, group, domain_id, say, signals)
        try:
            say(banner(spec, domain_id))
            if (warning := spec.discovery.warning()) is not None:
                say(warning)
            for line in external_instructions(spec, domain_id):
                say(line)
            processes = supervisor.start(commands)
            if spec.live is not None:
                say(live_banner(spec, processes[interfaces.LIVE_NODE]))
            if on_started is not None:
                on_started(processes)
            supervisor.wait_until_ready()
            supervisor.supervise()
        except StopRequestedError as stop:
            supervisor.stopped_by(stop.signum)
        finally:
            signals.stopping()
            report = stop_graph(spec, group, supervisor.record, say)
    return collect(supervisor, report, time.monotonic() - started)
