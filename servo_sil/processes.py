"""Start and stop the graph's node processes: clean environment, own domain, no orphans."""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

from servo_sil.errors import SilError
from servo_sim.parameters import config_dir

#: Fast DDS profile of the graph's nodes, in config/ (writer heartbeat, see the file).
FASTDDS_PROFILES = "fastdds_profiles.xml"

#: Domain ids 1..101 map to distinct DDS port ranges on Linux (0 is the shared default).
DOMAIN_ID_RANGE = (1, 101)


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
    """A random ROS_DOMAIN_ID, so that parallel runs never see each other."""
    return random.SystemRandom().randint(*domain_id_range())


def ros_environment(
    domain_id: int | None = None,
    log_dir: str | Path | None = None,
    discovery_range: str = "LOCALHOST",
    base: Mapping[str, str] | None = None,
) -> dict[str, str]:
    """Environment for node processes: the parent's (it carries the wheels' library path),
    loopback-only discovery unless asked otherwise, its own domain id and log folder."""
    env = dict(os.environ if base is None else base)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = discovery_range
    env["ROS_DOMAIN_ID"] = str(fresh_domain_id() if domain_id is None else domain_id)
    if log_dir is not None:
        Path(log_dir).mkdir(parents=True, exist_ok=True)
        env["ROS_LOG_DIR"] = str(log_dir)
    env["PYTHONUNBUFFERED"] = "1"
    profiles = config_dir() / FASTDDS_PROFILES
    if profiles.is_file():
        env.setdefault("FASTRTPS_DEFAULT_PROFILES_FILE", str(profiles))
        env.setdefault("FASTDDS_DEFAULT_PROFILES_FILE", str(profiles))
    return env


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

    def __init__(self, env: Mapping[str, str], log_dir: str | Path | None = None) -> None:
        self.env = dict(env)
        self.log_dir = Path(log_dir) if log_dir is not None else None
        self.processes: list[ManagedProcess] = []

    def __enter__(self) -> ProcessGroup:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop_all()

    def start(self, name: str, command: Sequence[str]) -> ManagedProcess:
        """Start ``command`` as child ``name``; output goes to ``<log_dir>/<name>.log``."""
        log_path = None
        log_file = None
        if self.log_dir is not None:
            self.log_dir.mkdir(parents=True, exist_ok=True)
            log_path = self.log_dir / f"{name}.log"
            log_file = open(log_path, "wb")  # noqa: SIM115 - closed in stop()
        try:
            popen = subprocess.Popen(
                list(command),
                env=self.env,
                stdin=subprocess.DEVNULL,
                stdout=log_file if log_file is not None else subprocess.DEVNULL,
                stderr=subprocess.STDOUT if log_file is not None else subprocess.DEVNULL,
                start_new_session=True,
            )
        except OSError as error:
            if log_file is not None:
                log_file.close()
            raise SilError(f"could not start {name} ({command[0]}): {error}") from None
        process = ManagedProcess(name, popen, log_path, log_file)
        self.processes.append(process)
        return process

    def stop(self, process: ManagedProcess, grace: float = 5.0) -> int | None:
        """SIGINT, then SIGTERM, then SIGKILL, each after ``grace`` seconds; returns the status."""
        for sig, wait in ((signal.SIGINT, grace), (signal.SIGTERM, grace), (signal.SIGKILL, 5.0)):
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
        """Stop every child still running, newest first."""
        for process in reversed(self.processes):
            self.stop(process, grace)

    def wait_until(self, predicate: Callable[[], bool], timeout: float, poll: float = 0.05) -> bool:
        """Poll ``predicate()`` until true or ``timeout`` seconds pass; False on timeout."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if predicate():
                return True
            time.sleep(poll)
        return bool(predicate())
