"""Start and stop the graph's node processes: clean environment, own domain, no orphans."""

from __future__ import annotations

import contextlib
import os
import random
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, TypeVar

from servo_sil.errors import SilError
from servo_sil.locks import DomainInUseError, DomainLock, domain_is_free
from servo_sil.network.dds import Discovery

T = TypeVar("T")

#: Domain ids 1..101 map to distinct DDS port ranges on Linux (0 is the shared default).
DOMAIN_ID_RANGE = (1, 101)
#: ROS 2 domain ids: 0-232 map to valid DDS port ranges (101 and up only on some systems).
DOMAIN_ID_MAX = 232


#: Optional ``LO-HI`` override of the range, for developers who run several test suites at once.
DOMAIN_ID_RANGE_ENV = "SIL_DOMAIN_IDS"


def domain_id_range() -> tuple[int, int]:
    """The inclusive range default domain ids are drawn from (``SIL_DOMAIN_IDS`` narrows it)."""
    spec = os.environ.get(DOMAIN_ID_RANGE_ENV, "").strip()
    if not spec:
        return DOMAIN_ID_RANGE
    try:
        low, high = (int(part) for part in spec.split("-", 1))
    except ValueError:
        raise SilError(f"{DOMAIN_ID_RANGE_ENV} must be LO-HI (e.g. 21-40), got {spec!r}") from None
    if not DOMAIN_ID_RANGE[0] <= low <= high <= DOMAIN_ID_RANGE[1]:
        raise SilError(
            f"{DOMAIN_ID_RANGE_ENV} must lie within "
            f"{DOMAIN_ID_RANGE[0]}-{DOMAIN_ID_RANGE[1]}, got {spec!r}"
        )
    return low, high


def fresh_domain_id() -> int:
    """A random ROS_DOMAIN_ID that no servo-sil run holds now (any one if all are held)."""
    low, high = domain_id_range()
    ids = list(range(low, high + 1))
    random.SystemRandom().shuffle(ids)
    return next((i for i in ids if domain_is_free(i)), ids[0])


def exported_domain_id() -> int | None:
    """``$ROS_DOMAIN_ID`` as every ROS tool reads it: None when unset or empty, SilError when it
    is not a domain id."""
    text = os.environ.get("ROS_DOMAIN_ID", "").strip()
    if not text:
        return None
    try:
        value = int(text)
    except ValueError:
        value = -1
    if not 0 <= value <= DOMAIN_ID_MAX:
        raise SilError(
            f"ROS_DOMAIN_ID={text!r} is not a ROS domain id (a whole number 0-{DOMAIN_ID_MAX}):"
            " export another, or unset it to get a free one"
        )
    return value


def reserve_domain(requested: int | None, owner: str, namespace: str = "") -> DomainLock:
    """Lock ``requested`` (or a free id of the range) under ``namespace`` for a run; SilError
    if another run holds it.

    Two runs on one domain and namespace see each other's topics: each bag then holds both
    graphs and both trajectories are wrong, so a domain another run holds is refused, saying by
    whom. A free id is one no run holds under any namespace.
    """
    if requested is not None:
        try:
            return DomainLock(requested, namespace=namespace).acquire(owner)
        except DomainInUseError as error:
            where = f"ROS_DOMAIN_ID={requested}" + (
                f" (namespace {namespace})" if namespace else ""
            )
            raise SilError(
                f"{where} is in use by {describe_owner(error.owner)}: two graphs on one domain"
                " and namespace mix their messages. Stop that run, choose another --domain-id"
                " (or --namespace), or leave --domain-id out and unset ROS_DOMAIN_ID to get a"
                " free one"
            ) from None
    low, high = domain_id_range()
    ids = list(range(low, high + 1))
    random.SystemRandom().shuffle(ids)
    for domain in ids:
        if not domain_is_free(domain):
            continue
        try:
            return DomainLock(domain, namespace=namespace).acquire(owner)
        except DomainInUseError:
            continue
    raise SilError(
        f"every ROS_DOMAIN_ID of {low}-{high} is in use by another servo-sil run; stop one, or"
        f" widen the range ({DOMAIN_ID_RANGE_ENV}=LO-HI)"
    )


def describe_owner(owner: dict[str, object]) -> str:
    """``run NAME (pid N, started 21:30:05)`` of a domain lock's JSON, as far as it is known."""
    parts = []
    if owner.get("pid"):
        parts.append(f"pid {owner['pid']}")
    since = owner.get("since")
    if isinstance(since, (int, float)):
        parts.append("started " + time.strftime("%H:%M:%S", time.localtime(since)))
    name = f"run {owner['run']}" if owner.get("run") else "another servo-sil run"
    return name + (f" ({', '.join(parts)})" if parts else "")


#: Environment variable naming the file descriptor of the launcher's lifeline pipe in a node.
LIFELINE_ENV = "SERVO_SIL_LIFELINE_FD"

#: After the launcher died and SIGTERM was sent, a node still alive this long is killed.
LIFELINE_GRACE = 15.0


def watch_lifeline() -> None:
    """In a node process: stop (SIGTERM, as an orderly stop) when the launcher is gone.

    The launcher keeps the write end of a pipe whose read end each node inherits; when the
    launcher dies, however it dies (SIGKILL, its process group killed), the kernel closes the
    write end and the read below returns. Nothing happens outside a launcher (no variable set).
    """
    text = os.environ.pop(LIFELINE_ENV, "")
    if not text:
        return
    try:
        fd = int(text)
        os.fstat(fd)
    except (ValueError, OSError):
        return

    def watch() -> None:
        try:
            while os.read(fd, 64):
                pass
        except OSError:
            pass
        os.write(2, b"[servo_sil] the launcher is gone: stopping\n")
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(LIFELINE_GRACE)
        os.write(2, b"[servo_sil] still running after SIGTERM: killing this process\n")
        os.kill(os.getpid(), signal.SIGKILL)

    threading.Thread(target=watch, name="servo_sil-lifeline", daemon=True).start()


class StopRequestedError(Exception):
    """A stop signal (SIGINT, SIGTERM, SIGHUP) arrived while the run was going."""

    def __init__(self, signum: int) -> None:
        super().__init__(signum)
        self.signum = signum

    @property
    def status(self) -> int:
        return 128 + self.signum


class ForcedStopError(Exception):
    """The third stop signal: stop every process at once, without order."""


_Scope = TypeVar("_Scope", bound="SignalScope")


class SignalScope:
    """SIGINT, SIGTERM and SIGHUP go to :meth:`_handle` inside the ``with`` block, and the
    handlers from before are back at its end (main thread only: elsewhere the block is inert,
    as Python lets only the main thread set handlers)."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)

    def __init__(self) -> None:
        self._previous: dict[int, object] = {}
        self.active = threading.current_thread() is threading.main_thread()

    def __enter__(self: _Scope) -> _Scope:
        if self.active:
            for sig in self.SIGNALS:
                self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(self, *exc: object) -> None:
        for sig, previous in self._previous.items():
            signal.signal(sig, previous)  # type: ignore[arg-type]
        self._previous.clear()

    def _handle(self, signum: int, _frame: object) -> None:
        raise NotImplementedError


class StopSignals(SignalScope):
    """SIGINT, SIGTERM and SIGHUP handling of a launcher (main thread only; else inert).

    The first signal raises :class:`StopRequestedError` in the main loop; from then on (or once
    :meth:`stopping` was called) signals only count: the second says the stop is under way, the
    third raises :class:`ForcedStopError`. Inside :meth:`deferred` a first signal waits for the
    block's end (so a child is never started without being registered).
    """

    FORCE_AT = 3

    def __init__(self, say: Callable[[str], None] | None = None) -> None:
        super().__init__()
        self.say = say or (lambda text: os.write(2, (text + "\n").encode()) and None)
        self.count = 0
        self.first: int | None = None
        self._stopping = False
        self._deferring = 0
        self._pending: int | None = None

    def _handle(self, signum: int, _frame: object) -> None:
        self.count += 1
        name = signal.Signals(signum).name
        if self.first is None:
            self.first = signum
        if not self._stopping:
            if self._deferring:
                self._pending = signum
                return
            self._stopping = True
            raise StopRequestedError(signum)
        if self.count >= self.FORCE_AT:
            self.say(f"{name} again: forcing the stop (SIGKILL to every node still running)")
            raise ForcedStopError
        self.say(f"{name}: already stopping the graph in order; once more forces it")

    def stopping(self) -> None:
        """From now on signals only count (the stop in order is under way)."""
        self._stopping = True

    @contextlib.contextmanager
    def deferred(self) -> Iterator[None]:
        """Hold a first stop signal until the end of the block, then raise it."""
        self._deferring += 1
        try:
            yield
        finally:
            self._deferring -= 1
            pending, self._pending = self._pending, None
            if pending is not None and not self._deferring and not self._stopping:
                self._stopping = True
                raise StopRequestedError(pending)


def ros_environment(
    domain_id: int | None = None,
    log_dir: str | Path | None = None,
    discovery_range: str = "LOCALHOST",
    base: Mapping[str, str] | None = None,
    peers: Sequence[str] = (),
) -> dict[str, str]:
    """Environment for node processes: the parent's (it carries the wheels' library path),
    loopback only unless asked otherwise (:class:`servo_sil.network.dds.Discovery`), its own domain
    id and log folder."""
    env = dict(os.environ if base is None else base)
    Discovery(discovery_range, tuple(peers)).apply(env)
    env["ROS_DOMAIN_ID"] = str(fresh_domain_id() if domain_id is None else domain_id)
    if log_dir is not None:
        Path(log_dir).mkdir(parents=True, exist_ok=True)
        env["ROS_LOG_DIR"] = str(log_dir)
    env["PYTHONUNBUFFERED"] = "1"
    return env


def wait_for_file(
    path: str | os.PathLike[str],
    parse: Callable[[str], T],
    timeout: float,
    process: Any,
    what: str,
    late: str,
    poll: float = 0.02,
) -> T:
    """Block until ``path`` holds what ``parse`` reads (an ``OSError``, ``ValueError`` or
    ``KeyError`` of it means: not yet); a :class:`SilError` once ``process`` (a
    ``ManagedProcess`` or ``Popen``) exits, "``what`` exited (status N) before it was ready",
    or after ``timeout`` s, ``late``; both with the tail of its log where it has one."""
    popen = getattr(process, "popen", process)
    deadline = time.monotonic() + timeout
    while True:
        try:
            return parse(Path(path).read_text())
        except (OSError, ValueError, KeyError):
            pass  # not written yet, or being replaced
        tail = getattr(process, "log_tail", lambda: "")
        if popen is not None and popen.poll() is not None:
            text = tail()
            raise SilError(
                f"{what} exited (status {popen.returncode}) before it was ready"
                + (f":\n{text}" if text else "")
            )
        if time.monotonic() > deadline:
            text = tail()
            raise SilError(late + (f"\n{text}" if text else ""))
        time.sleep(poll)


def node_command(module: str, ros_args: Sequence[str] = (), python: str | None = None) -> list[str]:
    """Command line that runs ``python -m module --ros-args ...`` with this interpreter."""
    command = [python or sys.executable, "-m", module]
    if ros_args:
        command += ["--ros-args", *ros_args]
    return command


@dataclass
class ManagedProcess:
    """A child process of the graph with a name for messages and its log file."""

    name: str
    popen: subprocess.Popen[bytes]
    log_path: Path | None = None
    _log_file: IO[bytes] | None = field(default=None, repr=False)

    @property
    def pid(self) -> int:
        return self.popen.pid

    def alive(self) -> bool:
        return self.popen.poll() is None

    def log_tail(self, lines: int = 15) -> str:
        """The last lines the process printed (for error messages)."""
        if self.log_path is None or not self.log_path.exists():
            return ""
        return "\n".join(self.log_path.read_text(errors="replace").splitlines()[-lines:])


class ProcessGroup:
    """Owns child processes; on exit (normal, error or signal) stops every one still running.

    Each child gets its own session so a terminal Ctrl-C reaches only this parent, which then
    stops the children in the order they were started, newest first unless told otherwise.
    """

    def __init__(
        self,
        env: Mapping[str, str],
        log_dir: str | Path | None = None,
        inherit_fds: Sequence[int] = (),
    ) -> None:
        self.env = dict(env)
        self.log_dir = Path(log_dir) if log_dir is not None else None
        self.processes: list[ManagedProcess] = []
        #: File descriptors every child inherits (e.g. a domain lock, held until they all exit).
        self.inherit_fds = tuple(inherit_fds)
        # The lifeline: children hold the read end; they stop when this process is gone.
        self._lifeline_read = self._lifeline_write = -1

    def __enter__(self) -> ProcessGroup:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop_all()

    def close(self) -> None:
        """Close the lifeline (children still running then stop on their own)."""
        for fd in (self._lifeline_read, self._lifeline_write):
            with contextlib.suppress(OSError):
                os.close(fd)
        self._lifeline_read = self._lifeline_write = -1

    def kill_all(self) -> list[str]:
        """SIGKILL every child still running (a forced stop); returns their names."""
        killed = []
        for process in self.processes:
            if process.alive():
                with contextlib.suppress(ProcessLookupError):
                    process.popen.kill()
                killed.append(process.name)
        for process in self.processes:
            with contextlib.suppress(subprocess.TimeoutExpired):
                process.popen.wait(timeout=5.0)
        return killed

    def start(self, name: str, command: Sequence[str]) -> ManagedProcess:
        """Start ``command`` as child ``name``; output goes to ``<log_dir>/<name>.log``."""
        if self._lifeline_write < 0:
            self._lifeline_read, self._lifeline_write = os.pipe()
        env = {**self.env, LIFELINE_ENV: str(self._lifeline_read)}
        log_path = None
        log_file = None
        if self.log_dir is not None:
            self.log_dir.mkdir(parents=True, exist_ok=True)
            log_path = self.log_dir / f"{name}.log"
            log_file = open(log_path, "wb")  # noqa: SIM115 - closed in stop()
        try:
            popen = subprocess.Popen(
                list(command),
                env=env,
                stdin=subprocess.DEVNULL,
                stdout=log_file if log_file is not None else subprocess.DEVNULL,
                stderr=subprocess.STDOUT if log_file is not None else subprocess.DEVNULL,
                start_new_session=True,
                pass_fds=(self._lifeline_read, *self.inherit_fds),
            )
        except OSError as error:
            if log_file is not None:
                log_file.close()
            raise SilError(f"could not start {name} ({command[0]}): {error}") from None
        process = ManagedProcess(name, popen, log_path, log_file)
        self.processes.append(process)
        return process

    def stop(
        self, process: ManagedProcess, grace: float = 5.0, term_grace: float | None = None
    ) -> int | None:
        """SIGINT, then SIGTERM after ``grace`` seconds, then SIGKILL after ``term_grace`` more
        (default: ``grace``); returns the status."""
        after_term = grace if term_grace is None else term_grace
        steps = ((signal.SIGINT, grace), (signal.SIGTERM, after_term), (signal.SIGKILL, 5.0))
        for sig, wait in steps:
            if process.popen.poll() is not None:
                break
            try:
                process.popen.send_signal(sig)
            except ProcessLookupError:
                break
            try:
                process.popen.wait(timeout=wait)
            except subprocess.TimeoutExpired:
                continue
        if process._log_file is not None and not process._log_file.closed:
            process._log_file.close()
        return process.popen.poll()

    def stop_all(self, grace: float = 5.0) -> None:
        """Stop every child still running, newest first, then close the lifeline."""
        for process in reversed(self.processes):
            self.stop(process, grace)
        self.close()

    def wait_until(self, predicate: Callable[[], bool], timeout: float, poll: float = 0.05) -> bool:
        """Poll ``predicate()`` until true or ``timeout`` seconds pass; False on timeout."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if predicate():
                return True
            time.sleep(poll)
        return bool(predicate())
