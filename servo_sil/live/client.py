"""A small Foxglove WebSocket protocol client (``foxglove.websocket.v1``), as the app speaks it.

Used by ``servo-sil live probe``, the benchmark and the tests: it connects, keeps the server info,
the advertised channels and every message of the channels it subscribed to, and sends
``getParameters`` / ``setParameters`` requests. Synchronous API; one receiver thread.
"""

from __future__ import annotations

import contextlib
import itertools
import json
import struct
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any

from servo_sil.live.core import SUBPROTOCOLS

MESSAGE_DATA = 0x01
TIME = 0x02
_MESSAGE_HEADER = struct.Struct("<BIQ")
_TIME = struct.Struct("<BQ")


@dataclass(frozen=True)
class Received:
    """One message data frame: the channel's topic, its log time (ns), the payload bytes and
    the client's monotonic receive time (ns)."""

    topic: str
    log_time_ns: int
    data: bytes
    received_ns: int


class LiveClient:
    """Connect to ``url`` (``ws://host:port``) and start receiving.

    Raises ``OSError`` or a ``websockets`` exception if the server cannot be reached.
    """

    def __init__(self, url: str, timeout: float = 10.0, keep: bool = True) -> None:
        from websockets.sync.client import connect
        from websockets.typing import Subprotocol

        self.url = url
        self.timeout = timeout
        self.keep = keep
        self._stack = contextlib.ExitStack()
        self.ws = self._stack.enter_context(
            connect(
                url,
                subprotocols=[Subprotocol(p) for p in SUBPROTOCOLS],
                open_timeout=timeout,
                max_size=None,
                proxy=None,
            )
        )
        self.server_info: dict[str, Any] | None = None
        self.channels: dict[int, dict[str, Any]] = {}
        self.messages: list[Received] = []
        self.counts: dict[str, int] = {}
        self.statuses: list[dict[str, Any]] = []
        self.parameter_updates: list[dict[str, Any]] = []
        self.time_ns: int | None = None
        self._answers: dict[str, list[dict[str, Any]]] = {}
        self._subscriptions: dict[int, str] = {}
        self._ids = itertools.count(1)
        self._changed = threading.Condition()
        self._closed = False
        self._thread = threading.Thread(target=self._receive, name="live_client", daemon=True)
        self._thread.start()

    # -- receiving --------------------------------------------------------------------------
    def _receive(self) -> None:
        try:
            for frame in self.ws:
                if isinstance(frame, bytes):
                    self._binary(frame)
                else:
                    self._text(json.loads(frame))
                with self._changed:
                    self._changed.notify_all()
        except Exception:  # closed by either side
            pass
        finally:
            with self._changed:
                self._closed = True
                self._changed.notify_all()

    def _text(self, message: dict[str, Any]) -> None:
        op = message.get("op")
        if op == "serverInfo":
            self.server_info = message
        elif op == "advertise":
            for channel in message.get("channels", []):
                self.channels[int(channel["id"])] = channel
        elif op == "unadvertise":
            for cid in message.get("channelIds", []):
                self.channels.pop(int(cid), None)
        elif op == "parameterValues":
            if message.get("id") is not None:
                self._answers[str(message["id"])] = list(message.get("parameters", []))
            else:
                self.parameter_updates.extend(message.get("parameters", []))
        elif op == "status":
            self.statuses.append(message)

    def _binary(self, frame: bytes) -> None:
        if frame[0] == MESSAGE_DATA and len(frame) >= _MESSAGE_HEADER.size:
            _op, sub, log_time = _MESSAGE_HEADER.unpack_from(frame)
            topic = self._subscriptions.get(sub, "?")
            self.counts[topic] = self.counts.get(topic, 0) + 1
            if self.keep:
                payload = bytes(frame[_MESSAGE_HEADER.size :])
                self.messages.append(Received(topic, log_time, payload, time.monotonic_ns()))
        elif frame[0] == TIME and len(frame) >= _TIME.size:
            self.time_ns = _TIME.unpack_from(frame)[1]

    def wait_for(self, condition: Callable[[], bool], timeout: float | None = None) -> bool:
        """Wait until ``condition()`` holds (re-checked on every frame); False on timeout."""
        deadline = time.monotonic() + (self.timeout if timeout is None else timeout)
        with self._changed:
            while not condition():
                left = deadline - time.monotonic()
                if left <= 0 or self._closed:
                    return condition()
                self._changed.wait(min(left, 0.1))
        return True

    # -- requests ---------------------------------------------------------------------------
    def send(self, message: dict[str, Any] | bytes | str) -> None:
        """Send a JSON message (dict), or raw text or bytes as they are."""
        self.ws.send(json.dumps(message) if isinstance(message, dict) else message)

    def topics(self) -> dict[str, dict[str, Any]]:
        """Advertised channels by topic."""
        return {c["topic"]: c for c in list(self.channels.values())}

    def subscribe(self, topics: Iterable[str]) -> list[int]:
        """Subscribe to the channels of ``topics`` (KeyError for one not advertised)."""
        by_topic = self.topics()
        subscriptions = []
        for topic in topics:
            sid = next(self._ids)
            self._subscriptions[sid] = topic
            subscriptions.append({"id": sid, "channelId": int(by_topic[topic]["id"])})
        self.send({"op": "subscribe", "subscriptions": subscriptions})
        return [s["id"] for s in subscriptions]

    def _request(self, message: dict[str, Any], timeout: float | None) -> list[dict[str, Any]]:
        rid = f"servo_sil-{next(self._ids)}"
        self.send({**message, "id": rid})
        if not self.wait_for(lambda: rid in self._answers, timeout):
            raise TimeoutError(f"no answer to {message['op']} within {timeout or self.timeout} s")
        return self._answers.pop(rid)

    def get_parameters(
        self, names: Sequence[str] = (), timeout: float | None = None
    ) -> dict[str, Any]:
        """``{name: value}`` of ``names`` (every parameter if empty)."""
        answer = self._request({"op": "getParameters", "parameterNames": list(names)}, timeout)
        return {p["name"]: p.get("value") for p in answer}

    def set_parameters(
        self, values: dict[str, Any], timeout: float | None = None
    ) -> dict[str, Any]:
        """Send ``setParameters``; returns the values the server reports afterwards."""
        parameters = [
            {"name": k, "value": v, **({"type": "float64"} if isinstance(v, float) else {})}
            for k, v in values.items()
        ]
        answer = self._request({"op": "setParameters", "parameters": parameters}, timeout)
        return {p["name"]: p.get("value") for p in answer}

    def subscribe_parameter_updates(self, names: Sequence[str] = ()) -> None:
        self.send({"op": "subscribeParameterUpdates", "parameterNames": list(names)})

    def close(self) -> None:
        self._stack.close()
        self._thread.join(timeout=2.0)

    def __enter__(self) -> LiveClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
