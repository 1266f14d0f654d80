"""Every shell command of README.md and docs/*.md runs as written (issue 16).

What is read
    Each line of a fenced code block (```` ``` ````, no language or ``sh``/``bash``/``shell``) of
    ``README.md`` and ``docs/*.md`` that starts with ``servo-sil `` or ``./sil `` is a command, as
    a user pastes it into a shell in the repository's folder after ``./sil demo`` and ``source
    .venv/bin/activate``; its ``# comment`` is dropped. Other lines (text, ``#`` comments,
    indented continuations) are not commands. The example lines of every command's ``--help``
    (lines of the help text that start with ``servo-sil ``) are read the same way.

Marks in the Markdown (the one convention, also in README "Development")
    ``# not run (REASON): ...``
        a comment that starts with ``not run``: the command is not run here (two hosts, minutes
        of work, this suite itself); REASON says why and which test covers it, if one does.
    ``-> TEXT (exit status N)``
        on the line after a command: it must print TEXT (``...`` matches anything) and exit
        with N (0 when no status is given). Without such a line a command must exit 0;
        ``servo-sil live`` (serves until Ctrl-C) gets SIGINT 2 s after it says it serves
        (``live view on ws://...``) and must then stop with 0. No command may print a
        traceback.

How it runs
    Each chain of commands runs in a fresh copy of the repository's files (``git ls-files``) in
    a temporary folder, so ``runs/`` and ``bags/`` never land in the checkout: a command that
    reads what an earlier command of its file wrote (``bags/<name>``, ``bags/demo/...``,
    ``runs/tune/...``) runs after it in the same copy, everything else in a copy of its own,
    chains in parallel threads; commands written the same way in several places run once.
    ``servo-sil`` is this venv's (PATH as after ``activate``), ``./sil`` uses this venv
    (``SIL_VENV``). Every process has ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and domain ids
    of ``SIL_DOMAIN_IDS``, its own process group and a time limit, and is stopped at the end
    even when the test fails. The fixture prints each command's wall time (``-s``) and keeps
    them in ``timings.txt`` of its temporary folder.

What is substituted (nothing else is)
    - ``--domain-id N``, the address of ``live probe``, the port of ``servo-sil live``: the one
      live graph the test starts (real time at a 10 ms period, normal priority, ASMC with SMC
      on standby, live view on a free port) and shares between every command that needs one;
      it stops when the last of them is done. ``bags/<name>``: the bag that the last ``run``
      before the command (in its file) wrote.
    - Where a command would run long: ``run``/``demo`` ``--duration`` over 2 s -> 1 s,
      ``demo`` 0.3 s per run, ``topic hz`` 1 s, ``live probe`` 2 s, ``simulate --paper``
      0.02 s, ``sweep`` 100 plants, ``tune`` a tiny search; ``--live`` gets a free port.
"""

from __future__ import annotations

import contextlib
import itertools
import os
import re
import resource
import shlex
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import pytest

from servo_sil.events import SimulationStarted, read_events

REPO = Path(__file__).resolve().parents[1]
if not (REPO / "README.md").is_file():  # e.g. the package's copy that colcon test runs
    pytest.skip("README.md is not beside this copy of the tests", allow_module_level=True)
DOCUMENTS = ("README.md", *sorted(f"docs/{p.name}" for p in (REPO / "docs").glob("*.md")))
PROGRAMS = ("servo-sil", "./sil")
SHELL_LANGUAGES = ("", "sh", "bash", "shell")
NOT_RUN = "not run"
EXPECT = "->"

#: Wall-time limit of one command (they take 2-30 s on the loaded 2-core machine).
COMMAND_TIMEOUT = 240.0
#: ``servo-sil live`` serves until Ctrl-C: it gets SIGINT this long after it printed SERVING.
SERVE_SECONDS = 2.0
SERVING = "live view on ws://"
#: Parallel chains (most of a command's time is start-up and discovery, not CPU).
WORKERS = 4


@dataclass
class Command:
    """One command line of a document (or of a ``--help`` text)."""

    source: str  # "README.md:47"
    text: str  # the command as written, without its comment
    comment: str = ""
    expect_text: str | None = None
    expect_status: int = 0

    @property
    def words(self) -> list[str]:
        return shlex.split(self.text)

    @property
    def not_run(self) -> str | None:
        """Why the command is not run (None: it is run)."""
        if self.comment.startswith(NOT_RUN):
            return self.comment[len(NOT_RUN) :].lstrip(" :") or "(no reason given)"
        return None

    @property
    def verb(self) -> list[str]:
        """The servo-sil command and its verb, e.g. ``["topic", "hz"]``."""
        words = self.words[1:]
        return [w for w in words[:2] if not w.startswith("-")]


def split_comment(line: str) -> tuple[str, str]:
    """``(command, comment)`` of a line: the comment starts at the first `` #``."""
    match = re.search(r"\s#\s?", line)
    if match is None:
        return line.rstrip(), ""
    return line[: match.start()].rstrip(), line[match.end() :].strip()


EXPECT_LINE = re.compile(r"^\s*->\s*(?P<text>.*?)\s*(\(exit status (?P<status>\d+)\))?\s*$")


def commands_of_markdown(text: str, name: str) -> list[Command]:
    """The commands of the fenced shell blocks of a Markdown text, in order."""
    found: list[Command] = []
    fence: str | None = None
    for number, line in enumerate(text.splitlines(), start=1):
        stripped = line.strip()
        if fence is None:
            match = re.match(r"^(```+|~~~+)\s*([\w+-]*)", stripped)
            if match:
                fence = match.group(1) if match.group(2).lower() in SHELL_LANGUAGES else "skip"
                fence = fence if fence != "skip" else "skip:" + match.group(1)
            continue
        if stripped.startswith(fence.removeprefix("skip:")) and not stripped.strip("`~"):
            fence = None
            continue
        if fence.startswith("skip:"):
            continue
        expect = EXPECT_LINE.match(line)
        if expect and found and line.lstrip().startswith(EXPECT):
            found[-1].expect_text = expect.group("text")
            found[-1].expect_status = int(expect.group("status") or 0)
            continue
        if any(line.startswith(p + " ") for p in PROGRAMS):
            command, comment = split_comment(line)
            found.append(Command(f"{name}:{number}", command, comment))
    return found


def commands_of_help(help_text: str, name: str) -> list[Command]:
    """The example lines of a ``--help`` text (lines that start with ``servo-sil ``)."""
    found = []
    for line in help_text.splitlines():
        stripped = line.strip().removeprefix("$ ")
        if stripped.startswith("servo-sil "):
            command, comment = split_comment(stripped)
            found.append(Command(f"{name}:{len(found) + 1}", command, comment))
    return found


def help_texts() -> dict[str, str]:
    """``servo-sil CMD [VERB] --help`` -> its text, for every command and verb."""
    import argparse

    from servo_sil.cli import build_parser

    texts: dict[str, str] = {}

    def walk(parser: argparse.ArgumentParser, prefix: str) -> None:
        texts[f"{prefix} --help"] = parser.format_help()
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                for name, sub in action.choices.items():
                    walk(sub, f"{prefix} {name}")

    walk(build_parser(), "servo-sil")
    return texts


def all_commands() -> list[Command]:
    commands = []
    for name in DOCUMENTS:
        commands += commands_of_markdown((REPO / name).read_text(), name)
    for name, text in help_texts().items():
        commands += commands_of_help(text, name)
    return commands


# ---------------------------------------------------------------------------------------------
# The extraction itself (offline, fast)

SAMPLE = """
Text `servo-sil inline` is prose.

```
./sil demo     # set it up
./sil test     # not run: it is the suite
servo-sil param set a b -5 --domain-id N
  -> Setting parameter failed: ... got -5 (exit status 1)
# a comment line
servo-sil bag info bags/<name>
                # continuation of a comment
```

```python
servo-sil in python
```
"""


def test_commands_are_read_with_their_marks() -> None:
    found = commands_of_markdown(SAMPLE, "sample.md")
    assert [c.text for c in found] == [
        "./sil demo",
        "./sil test",
        "servo-sil param set a b -5 --domain-id N",
        "servo-sil bag info bags/<name>",
    ]
    assert [c.not_run for c in found] == [None, "it is the suite", None, None]
    assert found[2].expect_text == "Setting parameter failed: ... got -5"
    assert found[2].expect_status == 1
    assert found[0].expect_text is None and found[0].expect_status == 0
    assert found[0].source == "sample.md:5"


def test_help_examples_are_read() -> None:
    text = "usage: servo-sil x\n\nexamples:\n  servo-sil x --y 1   # one\n  $ servo-sil x -z\n"
    assert [c.text for c in commands_of_help(text, "h")] == ["servo-sil x --y 1", "servo-sil x -z"]


def test_every_document_command_is_run_or_says_why_not() -> None:
    commands = all_commands()
    assert len([c for c in commands if c.source.startswith("README.md")]) >= 20
    assert any(c.source.startswith("servo-sil ") for c in commands), "no --help has examples"
    for command in commands:
        assert command.words[0] in PROGRAMS, command
        assert "..." not in command.words, f"{command.source}: `...` is not a command"
        if command.not_run is None:
            unknown = [w for w in command.words if "<" in w and w != "bags/<name>"]
            assert not unknown, f"{command.source}: placeholder {unknown} the test cannot fill"


# ---------------------------------------------------------------------------------------------
# Running them


def option_value(words: list[str], option: str) -> str | None:
    if option in words[:-1]:
        return words[words.index(option) + 1]
    return None


def set_option(words: list[str], option: str, value: str) -> list[str]:
    if option in words[:-1]:
        words = list(words)
        words[words.index(option) + 1] = value
        return words
    return [*words, option, value]


def cap_option(words: list[str], option: str, cap: float) -> list[str]:
    value = option_value(words, option)
    if value is not None and float(value) > cap:
        return set_option(words, option, f"{cap:g}")
    return words


def needs_graph(command: Command) -> bool:
    """Whether the command talks to a live graph (the shared one)."""
    words = command.words
    return option_value(words, "--domain-id") == "N" or command.verb == ["live", "probe"]


def serves_until_stopped(command: Command) -> bool:
    return command.verb[:1] == ["live"] and command.verb != ["live", "probe"]


@dataclass
class LiveGraph:
    domain_id: int
    url: str


def substitute(command: Command, graph: LiveGraph | None, bag: str | None) -> list[str]:
    """The words to run: placeholders filled, long runs made short (see the module)."""
    words = command.words
    verb = command.verb
    if option_value(words, "--domain-id") == "N":
        assert graph is not None
        words = set_option(words, "--domain-id", str(graph.domain_id))
    if any("<name>" in w for w in words):
        assert bag is not None, f"{command.source}: no earlier run wrote bags/<name>"
        words = [bag if w == "bags/<name>" else w for w in words]
    if verb[:1] in (["run"], ["demo"]):
        words = cap_option(words, "--duration", 1.0)
        if verb == ["demo"] and "--duration" not in words:
            words = [*words, "--duration", "0.3"]
    if "--live" in words:
        at = words.index("--live")
        if at + 1 == len(words) or not words[at + 1].isdigit():
            words = [*words[: at + 1], "0", *words[at + 1 :]]
    if verb == ["topic", "hz"]:
        words = cap_option(words, "--duration", 1.0)
    if verb == ["live", "probe"]:
        assert graph is not None
        words = set_option(cap_option(words, "--duration", 2.0), "--url", graph.url)
    elif serves_until_stopped(command) and "--port" not in words:
        words = [*words, "--port", "0"]
    if verb[:1] == ["simulate"] and "--paper" in words:
        words = set_option(words, "--duration", "0.02")
    if verb == ["sweep"]:
        words = cap_option(words, "--samples", 100)
    if verb == ["tune"]:
        words = [*words, "--quick", "--samples", "20", "--check-samples", "20", "--iterations", "1"]
    return words


@dataclass
class Result:
    words: list[str]
    status: int | None
    output: str
    seconds: float


#: Commands that start a graph: they take the exported ROS_DOMAIN_ID, a free one without it.
GRAPH_LAUNCHERS = ("run", "demo", "bench")


def graph_launcher(words: list[str]) -> bool:
    """True for ``servo-sil run/demo/bench ...``: run in parallel, each needs a domain of its
    own, so they run without the suite's ROS_DOMAIN_ID (the others keep it, off domain 0)."""
    verbs = [words[i + 1] for i, word in enumerate(words[:-1]) if word == "servo-sil"]
    return any(verb in GRAPH_LAUNCHERS for verb in verbs)


class Runner:
    """Runs commands in their own process groups; kills whatever is left at :meth:`close`."""

    def __init__(self, env: dict[str, str]) -> None:
        self.env = env
        self.popens: list[subprocess.Popen[bytes]] = []
        self.lock = threading.Lock()
        self.closed = False

    def start(self, words: list[str], cwd: Path, log: Path) -> subprocess.Popen:
        with self.lock:
            if self.closed:
                raise RuntimeError("the test is stopping: no more commands")
        env = self.env
        if graph_launcher(words):  # a free domain of its own, as in a shell without one
            env = {k: v for k, v in env.items() if k != "ROS_DOMAIN_ID"}
        with open(log, "wb") as out:
            popen = subprocess.Popen(
                ["bash", "-c", shlex.join(words)],
                cwd=cwd,
                env=env,
                stdin=subprocess.DEVNULL,
                stdout=out,
                stderr=subprocess.STDOUT,
                start_new_session=True,
            )
        with self.lock:
            self.popens.append(popen)
        return popen

    def run(self, words: list[str], cwd: Path, log: Path, serving: str | None = None) -> Result:
        """Run to the end (``serving``: until it prints that text, then Ctrl-C it)."""
        started = time.monotonic()
        popen = self.start(words, cwd, log)
        finished = True
        if serving is not None:
            deadline = started + COMMAND_TIMEOUT
            while popen.poll() is None and time.monotonic() < deadline:
                if serving in log.read_text(errors="replace"):
                    time.sleep(SERVE_SECONDS)
                    self.signal(popen, signal.SIGINT)
                    break
                time.sleep(0.2)
        try:
            popen.wait(timeout=max(1.0, started + COMMAND_TIMEOUT - time.monotonic()))
        except subprocess.TimeoutExpired:
            finished = False
            self.signal(popen, signal.SIGINT)
            try:
                popen.wait(timeout=30.0)
            except subprocess.TimeoutExpired:
                self.signal(popen, signal.SIGKILL)
                popen.wait()
        text = log.read_text(errors="replace")
        status = popen.returncode if finished else None
        return Result(words, status, text, time.monotonic() - started)

    @staticmethod
    def signal(popen: subprocess.Popen, sig: int) -> None:
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(popen.pid, sig)

    def close(self) -> None:
        with self.lock:
            self.closed = True
            alive = [p for p in self.popens if p.poll() is None]
        for popen in alive:
            self.signal(popen, signal.SIGINT)
        deadline = time.monotonic() + 20.0
        for popen in alive:
            with contextlib.suppress(subprocess.TimeoutExpired):
                popen.wait(timeout=max(0.1, deadline - time.monotonic()))
        for popen in self.popens:
            self.signal(popen, signal.SIGKILL)  # the group: children of a stopped shell too
            with contextlib.suppress(subprocess.TimeoutExpired):
                popen.wait(timeout=5.0)


def repository_copy(target: Path) -> Path:
    """A fresh copy of the repository's files (tracked and new, not ignored) in ``target``."""
    listed = subprocess.run(
        ["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
        cwd=REPO,
        capture_output=True,
        check=True,
    ).stdout.decode()
    for name in filter(None, listed.split("\0")):
        source = REPO / name
        if source.is_file():
            (target / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(source, target / name)  # keeps times: ./sil sees an installed venv
    return target


def chains_of(commands: list[Command]) -> list[list[Command]]:
    """Commands grouped so that one reading an earlier one's output runs after it, in its folder."""
    chains: list[list[Command]] = []
    last_run: dict[str, list[Command]] = {}  # document -> chain of its latest `run`
    producers: list[tuple[str, str, list[Command]]] = []  # (document, path prefix, chain)
    for command in commands:
        document = command.source.split(":")[0]
        words = command.words
        chain: list[Command] | None = None
        if "bags/<name>" in words:
            chain = last_run.get(document)
        for doc, prefix, candidate in producers:
            if any(w.startswith(prefix) for w in words) and (doc == document or doc == "README.md"):
                chain = candidate
        if chain is None:
            chain = []
            chains.append(chain)
        chain.append(command)
        if command.verb == ["run"]:
            last_run[document] = chain
        if command.verb == ["demo"]:
            producers.append((document, "bags/demo/", chain))
        out = option_value(words, "--out")
        if out is not None and out.startswith("runs/"):
            producers.append((document, out.rstrip("/") + "/", chain))
    return chains


RUNNABLE = [c for c in all_commands() if c.not_run is None]


def key(command: Command) -> str:
    """Commands written the same way run once (unless they read the chain's bag)."""
    return command.source if "<name>" in command.text else command.text


def distinct(commands: list[Command]) -> list[Command]:
    seen: set[str] = set()
    return [c for c in commands if not (key(c) in seen or seen.add(key(c)))]  # type: ignore[func-returns-value]


@pytest.fixture(scope="module")
def results(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Result]]:
    """Every runnable command's result, run in parallel chains beside one shared live graph."""
    from servo_sil.graph.processes import fresh_domain_id, ros_environment

    base = tmp_path_factory.mktemp("docs_commands")
    prefix = Path(sys.prefix)
    stamp = prefix / ".servo-sil-installed"
    requirements = [REPO / n for n in ("requirements.lock", "pyproject.toml", "setup.py")]
    if any(not stamp.exists() or r.stat().st_mtime > stamp.stat().st_mtime for r in requirements):
        pytest.fail(f"{prefix} is older than requirements.lock: run ./sil once (it updates it)")
    graph_domain = fresh_domain_id()
    env = ros_environment(log_dir=base / "ros_log")
    for _ in range(100):  # replay and the like stay off the live graph's domain
        if env["ROS_DOMAIN_ID"] != str(graph_domain):
            break
        env["ROS_DOMAIN_ID"] = str(fresh_domain_id())
    for name in ("SERVO_SIL_RUNS_ROOT", "SERVO_SIL_BAGS_ROOT", "PYTHONPATH"):
        env.pop(name, None)
    env.update(
        PATH=f"{prefix / 'bin'}{os.pathsep}{env.get('PATH', '')}",
        VIRTUAL_ENV=str(prefix),
        SIL_VENV=str(prefix),
        ROS_LOG_DIR=str(base / "ros_log"),
    )
    runner = Runner(env)
    (base / "outputs").mkdir()
    numbers = itertools.count()
    found: dict[str, Result] = {}
    graph: LiveGraph | None = None
    graph_ready = threading.Event()
    pool: ThreadPoolExecutor | None = None
    try:
        # The live graph the commands with `--domain-id N` share (real time, normal priority).
        domain = graph_domain
        graph_dir = base / "live_graph"
        graph_dir.mkdir()
        graph_words = [
            "servo-sil",
            "run",
            "--controller",
            "asmc",
            "--standby",
            "smc",
            "--clock",
            "realtime",
            "--control-period",
            "0.01",
            "--rt-priority",
            "0",
            "--duration",
            "400",
            "--no-bag",
            "--live",
            "0",
            "--domain-id",
            str(domain),
            "--name",
            "docs_live_graph",
        ]
        graph_log = graph_dir / "graph.log"
        graph_process = runner.start(graph_words, graph_dir, log=graph_log)

        def wait_for_graph() -> None:
            nonlocal graph
            deadline = time.monotonic() + 120.0
            events = graph_dir / "runs" / "docs_live_graph" / "events"
            while time.monotonic() < deadline and graph_process.poll() is None:
                text = graph_log.read_text(errors="replace")
                url = re.search(r"live view: (ws://\S+)", text)
                started = any(isinstance(e, SimulationStarted) for e in read_events(events))
                if url and started:
                    graph = LiveGraph(domain, url.group(1))
                    break
                time.sleep(0.2)
            graph_ready.set()

        threading.Thread(target=wait_for_graph, daemon=True).start()

        def run_chain(chain: list[Command]) -> None:
            folder = repository_copy(base / f"chain_{next(numbers):03d}")
            bag: str | None = None
            for command in chain:
                current: LiveGraph | None = None
                if needs_graph(command):
                    graph_ready.wait()
                    current = graph
                    if current is None:
                        found[key(command)] = Result(
                            [], None, "the live graph did not start:\n" + graph_log.read_text(), 0.0
                        )
                        continue
                words = substitute(command, current, bag)
                serving = SERVING if serves_until_stopped(command) else None
                log = base / "outputs" / f"{next(numbers):03d}.log"
                result = runner.run(words, folder, log, serving=serving)
                found[key(command)] = result
                wrote = re.findall(r"^bag: (\S+)$", result.output, re.M)
                if wrote:
                    bag = os.path.relpath(wrote[-1], folder)

        chains = chains_of(distinct(RUNNABLE))
        graph_users = [c for chain in chains for c in chain if needs_graph(c)]

        def run_and_release(chain: list[Command]) -> None:
            try:
                run_chain(chain)
            finally:  # the live graph stops once the last command that needs it is done
                with runner.lock:
                    for command in chain:
                        if command in graph_users:
                            graph_users.remove(command)
                    last = not graph_users and any(needs_graph(c) for c in chain)
                if last:
                    runner.signal(graph_process, signal.SIGINT)

        # The demo (the longest chain) first, then what needs the live graph, then the rest.
        def rank(chain: list[Command]) -> int:
            if any(c.verb == ["demo"] for c in chain):
                return 0
            return 1 if any(needs_graph(c) for c in chain) else 2

        started = time.monotonic()
        cpu_before = resource.getrusage(resource.RUSAGE_CHILDREN)
        pool = ThreadPoolExecutor(max_workers=WORKERS)
        for future in [pool.submit(run_and_release, c) for c in sorted(chains, key=rank)]:
            future.result()
        with contextlib.suppress(subprocess.TimeoutExpired):
            graph_process.wait(timeout=30.0)
        cpu = resource.getrusage(resource.RUSAGE_CHILDREN)
        lines = [
            f"{r.seconds:7.1f} s  {shlex.join(r.words)}"
            for r in sorted(found.values(), key=lambda r: -r.seconds)
        ]
        lines.append(
            f"{time.monotonic() - started:7.1f} s  wall, all commands;"
            f" CPU of the commands and the live graph:"
            f" {cpu.ru_utime - cpu_before.ru_utime + cpu.ru_stime - cpu_before.ru_stime:.1f} s"
        )
        (base / "timings.txt").write_text("\n".join(lines) + "\n")
        print("\n" + "\n".join(lines))
        yield found
    finally:  # also on a timeout or Ctrl-C: stop every process, then let the threads end
        runner.close()
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)


def expected_pattern(text: str) -> re.Pattern[str]:
    return re.compile(".*?".join(re.escape(part.strip()) for part in text.split("...")))


@pytest.mark.ros
@pytest.mark.timeout(900)  # the first one runs them all (about 4 min on the loaded machine)
@pytest.mark.parametrize("command", RUNNABLE, ids=[f"{c.source} {c.text}" for c in RUNNABLE])
def test_command_runs_as_written(command: Command, results: dict[str, Result]) -> None:
    result = results[key(command)]
    shown = f"{command.source}: `{shlex.join(result.words)}`"
    assert result.status is not None, f"{shown} did not finish in {COMMAND_TIMEOUT:g} s"
    tail = "\n".join(result.output.splitlines()[-25:])
    assert result.status == command.expect_status, (
        f"{shown} exited {result.status}, the text says {command.expect_status}:\n{tail}"
    )
    assert "Traceback" not in result.output, f"{shown} printed a traceback:\n{tail}"
    if command.expect_text:
        assert expected_pattern(command.expect_text).search(result.output), (
            f"{shown} should print {command.expect_text!r}:\n{tail}"
        )
