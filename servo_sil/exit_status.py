"""The exit statuses of ``servo-sil`` commands, in one place (README.md lists them)."""

from __future__ import annotations

#: Everything ran and was judged good.
OK = 0
#: A run failed: a node died or refused to start, the bag lost messages or holds foreign ones,
#: a timeout; ``demo``: a run failed.
FAILED = 1
#: Bad input: an option, a parameter, a file, a run name; nothing was started.
BAD_INPUT = 2
#: The run ran to its end with every node, but its loop was not healthy: more zero-torque
#: (watchdog) steps or commands missing than the run's limits (``open_loop_limit``,
#: ``missing_limit``; in lockstep any).
LOOP_HEALTH = 3
#: A bug (an unforeseen exception), reported in one line.
INTERNAL_ERROR = 70
#: A stop signal N (SIGINT, SIGTERM, SIGHUP) ended the work: 128 + N, as a shell reports it.
SIGNAL_BASE = 128
#: A stop that had to be forced (the third stop signal: SIGKILL to every node).
FORCED = SIGNAL_BASE + 9
