"""The live view of a real run, through a WebSocket client speaking the Foxglove protocol: the
advertised channels and schemas, /joint_states as the exact bytes of the bag, parameters got,
refused (with the reason `servo-sil param set` prints) and set (the switch is in the bag), and
clients that vanish or send garbage leave the run unharmed."""

from __future__ import annotations

import json
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import pytest
from numpy.testing import assert_allclose

from servo_sil.bag.reader import BagReader
from servo_sil.bag.schemas import message_definition, typestore
from servo_sil.graph.launch import launch
from servo_sil.graph.spec import GraphRun, LiveOptions
from servo_sil.interfaces import GraphNames, graph_topics
from servo_sil.live.client import LiveClient

#: The graph's full topic names (root namespace).
APPLIED_EFFORT_TOPIC = GraphNames().applied_effort
JOINT_STATE_TOPIC = GraphNames().joint_states

pytestmark = [pytest.mark.ros, pytest.mark.slow, pytest.mark.timeout(300)]

NS = 1_000_000_000
ACTIVE = "/servo_simulator.active_controller"
VANISHING_CLIENT = """
import sys, time
from servo_sil.live.client import LiveClient
client = LiveClient(sys.argv[1])
client.wait_for(lambda: len(client.channels) >= 8, 10)
client.subscribe(list(client.topics()))
client.wait_for(lambda: sum(client.counts.values()) > 50, 10)
print("subscribed", flush=True)
time.sleep(60)
"""


def wait_for_file(path: Path, timeout: float) -> dict[str, Any]:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            return json.loads(path.read_text())
        except (OSError, ValueError):
            time.sleep(0.05)
    raise AssertionError(f"no {path} within {timeout} s")


def param_set_output(domain: int, node: str, name: str, value: str) -> str:
    """What `servo-sil param set` prints for the same request."""
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "servo_sil",
            "param",
            "--domain-id",
            str(domain),
            "set",
            node,
            name,
            value,
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    return out.stdout.strip()


def garbage(url: str) -> list[str]:
    """Send what no client should: returns what went wrong on the client side, if anything."""
    notes = []
    with LiveClient(url) as client:
        client.wait_for(lambda: len(client.channels) > 0, 10)
        for message in (
            b"\x00\xff\x13\x37 not a frame",
            b"\x01",  # a client message-data opcode without a channel
            "this is not JSON",
            json.dumps({"op": 5}),
            json.dumps({"op": "subscribe", "subscriptions": [{"id": 1, "channelId": 999999}]}),
            json.dumps({"op": "subscribe", "subscriptions": "all"}),
            json.dumps({"op": "unsubscribe", "subscriptionIds": [12345]}),
            json.dumps({"op": "setParameters", "parameters": [{"name": "/servo_simulator"}]}),
            json.dumps({"op": "getParameters", "parameterNames": ["nonsense"], "id": "g1"}),
            json.dumps({"op": "launchMissiles"}),
            "{" * 10_000,
        ):
            try:
                client.send(message)
            except Exception as error:  # the server may drop a client that misbehaves
                notes.append(f"{type(error).__name__}: {error}")
                break
        time.sleep(0.5)
    return notes


@pytest.fixture(scope="module")
def session(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """A 30 s lockstep run (SMC, DSMC on standby) with --live, and what clients saw of it."""
    root = tmp_path_factory.mktemp("live")
    # Separate processes and 30 s: long enough in wall time for every client action below
    # (the composed layout runs lockstep several times faster).
    run = GraphRun(
        controller="smc",
        standby=("dsmc",),
        duration=30.0,
        name="live",
        layout="separate",
        runs_root=root / "runs",
        bags_root=root / "bags",
        live=LiveOptions(port=0),
    )
    result: dict[str, Any] = {}
    runner = threading.Thread(target=lambda: result.update(outcome=launch(run)), daemon=True)
    runner.start()
    ready = wait_for_file(run.run_dir / "live.ready", 60)
    url = f"ws://127.0.0.1:{ready['port']}"
    domain = json.loads((run.run_dir / "settings.json").read_text())["ros_domain_id"]
    seen: dict[str, Any] = {"address": ready["address"], "domain": domain}
    expected = graph_topics(["smc", "dsmc"])
    with LiveClient(url) as client:
        assert client.wait_for(lambda: set(expected) <= set(client.topics()), 30)
        seen["server_info"] = client.server_info
        seen["channels"] = client.topics()
        client.subscribe([JOINT_STATE_TOPIC])
        assert client.wait_for(lambda: client.counts.get(JOINT_STATE_TOPIC, 0) >= 50, 30)
        seen["before"] = client.get_parameters([ACTIVE])
        seen["everything"] = client.get_parameters()
        client.subscribe_parameter_updates([ACTIVE])
        seen["refused"] = client.set_parameters({ACTIVE: "nope"})
        seen["refused_inertia"] = client.set_parameters({"/servo_simulator.inertia": -0.2})
        seen["statuses"] = list(client.statuses)
        seen["cli_refusals"] = [
            param_set_output(domain, "servo_simulator", "active_controller", "nope"),
            param_set_output(domain, "servo_simulator", "inertia", "-0.2"),
        ]
        # A client that subscribes to everything and vanishes (SIGKILL, no close handshake).
        ghost = subprocess.Popen(
            [sys.executable, "-c", VANISHING_CLIENT, url], stdout=subprocess.PIPE, text=True
        )
        seen["ghost"] = ghost.stdout.readline().strip()
        ghost.send_signal(signal.SIGKILL)
        ghost.wait(timeout=10)
        seen["garbage"] = garbage(url)
        # A raw TCP peer that is not even WebSocket.
        with socket.create_connection(("127.0.0.1", ready["port"]), timeout=5) as raw:
            raw.sendall(b"GET / HTTP/1.1\r\nHost: x\r\n\r\n" + bytes(range(256)))
            time.sleep(0.2)
        seen["gain"] = client.set_parameters({"/dsmc_controller.switching_gain": 250})
        seen["bad_gain"] = client.set_parameters({"/dsmc_controller.switching_gain": -1.0})
        seen["gain_refusals"] = [  # (statuses go to every client: the garbage's too)
            s["message"] for s in client.statuses if "switching_gain" in s["message"]
        ]
        seen["cli_gain_refusal"] = param_set_output(
            domain, "dsmc_controller", "switching_gain", "-1.0"
        )
        seen["switched"] = client.set_parameters({ACTIVE: "dsmc"})
        count = client.counts.get(JOINT_STATE_TOPIC, 0)
        assert client.wait_for(lambda: client.counts.get(JOINT_STATE_TOPIC, 0) >= count + 50, 30)
        seen["updates"] = list(client.parameter_updates)
        seen["messages"] = [m for m in client.messages if m.topic == JOINT_STATE_TOPIC]
    with LiveClient(url) as late:  # the bridge still serves after all of that
        assert late.wait_for(lambda: JOINT_STATE_TOPIC in late.topics(), 30)
        late.subscribe([JOINT_STATE_TOPIC])
        seen["late"] = late.wait_for(lambda: late.counts.get(JOINT_STATE_TOPIC, 0) >= 5, 30)
    runner.join(timeout=200)
    assert not runner.is_alive(), "the run did not end"
    seen["outcome"] = result["outcome"]
    return seen


def test_channels_and_schemas_are_advertised_as_foxglove_bridge_does(session) -> None:
    info = session["server_info"]
    assert {"parameters", "parametersSubscribe", "time"} <= set(info["capabilities"])
    assert session["address"] == "127.0.0.1"
    for topic, msgtype in graph_topics(["smc", "dsmc"]).items():
        channel = session["channels"][topic]
        assert channel["encoding"] == "cdr"
        assert channel["schemaEncoding"] == "ros2msg"
        assert channel["schemaName"] == msgtype
        assert channel["schema"] == message_definition(msgtype).text


def test_received_cdr_decodes_to_the_bag(session) -> None:
    outcome = session["outcome"]
    received = session["messages"]
    store = typestore()
    with BagReader(outcome.bag) as bag:
        recorded = {m.log_time_ns: m.data for m in bag.messages([JOINT_STATE_TOPIC])}
    assert len(received) >= 100
    for message in received:
        decoded = store.deserialize_cdr(message.data, "sensor_msgs/msg/JointState")
        stamp = decoded.header.stamp.sec * NS + decoded.header.stamp.nanosec
        assert message.log_time_ns == stamp  # on the simulation's timeline, like the bag
        assert message.data == recorded[stamp]  # the exact bytes
        in_bag = store.deserialize_cdr(recorded[stamp], "sensor_msgs/msg/JointState")
        assert_allclose(
            [decoded.position[0], decoded.velocity[0], decoded.effort[0]],
            [in_bag.position[0], in_bag.velocity[0], in_bag.effort[0]],
            rtol=0,
            atol=0,
        )
    stamps = [m.log_time_ns for m in received]
    assert stamps == sorted(stamps)
    # Thinned to at most 100 messages per second of wall time.
    span = (received[-1].received_ns - received[0].received_ns) / NS
    assert (len(received) - 1) / span <= 110.0


def test_parameters_get_refuse_and_set_like_param_set(session) -> None:
    assert session["before"] == {ACTIVE: "smc"}
    everything = session["everything"]
    assert everything[ACTIVE] == "smc"
    assert everything["/servo_simulator.controllers"] == ["smc", "dsmc"]
    assert any(name.startswith("/dsmc_controller.") for name in everything)
    assert not any(name.startswith("/live_bridge") for name in everything)
    # Refused: the node keeps its value and the client gets the node's reason, word for word
    # what `servo-sil param set` prints.
    assert session["refused"] == {ACTIVE: "smc"}
    assert session["refused_inertia"]["/servo_simulator.inertia"] == pytest.approx(0.2)
    errors = [s["message"] for s in session["statuses"] if s["level"] == 2]
    assert errors == session["cli_refusals"]
    assert "active_controller must be one of" in errors[0]
    assert "inertia" in errors[1]
    # A law's live-tunable gain, a whole number sent for a double (JSON has no 250.0).
    assert session["gain"] == {"/dsmc_controller.switching_gain": 250.0}
    assert session["bad_gain"] == {"/dsmc_controller.switching_gain": 250.0}
    assert session["gain_refusals"] == [session["cli_gain_refusal"]]
    assert session["switched"] == {ACTIVE: "dsmc"}
    assert {"name": ACTIVE, "value": "dsmc"} in session["updates"]


def test_the_switch_is_in_the_bag_and_the_run_is_unharmed(session) -> None:
    outcome = session["outcome"]
    assert session["ghost"] == "subscribed"
    assert session["late"]
    assert outcome.status == 0, outcome.failures
    assert outcome.failures == []
    assert outcome.messages_lost == 0
    (switch,) = outcome.stats["switches"]
    assert switch["to"] == "dsmc" and switch["reason"] == "set_parameters"
    with BagReader(outcome.bag) as bag:
        sources = [
            (m.header.stamp.sec * NS + m.header.stamp.nanosec, m.header.frame_id)
            for _, _, m in bag.decoded([APPLIED_EFFORT_TOPIC])
        ]
    switch_ns = round(switch["t"] * NS)
    assert {src for t, src in sources if t < switch_ns} == {"smc"}
    assert {src for t, src in sources if t >= switch_ns} == {"dsmc"}
