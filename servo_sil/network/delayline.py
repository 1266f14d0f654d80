"""A user-space link with a one-way delay, for kernels without ``tc netem`` (the bench's fallback).

``python -m servo_sil.network.delayline TAP_A TAP_B DELAY_MS SECONDS`` creates two TAP devices,
prints ``ready`` and then forwards every Ethernet frame from one to the other ``DELAY_MS`` later (in
order), for at most ``SECONDS``. The caller moves the devices into its network namespaces (the
open file descriptors stay attached): a veth pair with a delay, at the cost of this process's own
forwarding time (measure it with ``DELAY_MS`` = 0). It asks for a real-time (SCHED_FIFO)
priority, so that the delay stays close to the one asked for on a busy machine. Linux only, needs
CAP_NET_ADMIN.
"""

from __future__ import annotations

import contextlib
import fcntl
import heapq
import os
import select
import struct
import sys
import time

TUNSETIFF = 0x400454CA
IFF_TAP = 0x0002
IFF_NO_PI = 0x1000


def open_tap(name: str) -> int:
    """A new TAP device ``name``; its file descriptor (the device lives while it is open)."""
    fd = os.open("/dev/net/tun", os.O_RDWR | os.O_NONBLOCK)
    fcntl.ioctl(fd, TUNSETIFF, struct.pack("16sH", name.encode(), IFF_TAP | IFF_NO_PI))
    return fd


def forward(a: int, b: int, delay: float, until: float) -> None:
    """Frames of ``a`` to ``b`` and back, each ``delay`` seconds after it arrived."""
    other = {a: b, b: a}
    queue: list[tuple[float, int, int, bytes]] = []
    sequence = 0
    while (now := time.perf_counter()) < until:
        wait = min(0.05, max(0.0, queue[0][0] - now)) if queue else 0.05
        ready, _, _ = select.select([a, b], [], [], wait)
        now = time.perf_counter()
        for fd in ready:
            while True:
                try:
                    frame = os.read(fd, 65536)
                except BlockingIOError:
                    break
                heapq.heappush(queue, (now + delay, sequence, other[fd], frame))
                sequence += 1
        while queue and queue[0][0] <= time.perf_counter():
            _, _, fd, frame = heapq.heappop(queue)
            with contextlib.suppress(OSError):  # a full queue drops it, as a congested link would
                os.write(fd, frame)


def main(argv: list[str] | None = None) -> int:
    """Console entry: ``TAP_A TAP_B DELAY_MS SECONDS``."""
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 4:
        print(__doc__, file=sys.stderr)
        return 2
    name_a, name_b, delay_ms, seconds = args[0], args[1], float(args[2]), float(args[3])
    a, b = open_tap(name_a), open_tap(name_b)
    # A link is not a process among others: a real-time priority keeps the delay close to the
    # one asked for on a busy machine (the loop always sleeps in select between frames).
    with contextlib.suppress(AttributeError, OSError):
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))
    print("ready", flush=True)
    with contextlib.suppress(KeyboardInterrupt):
        forward(a, b, delay_ms * 1e-3, time.perf_counter() + seconds)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
