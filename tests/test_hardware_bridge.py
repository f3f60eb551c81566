"""The LabVIEW TCP bridge over loopback, with a fake LabVIEW client.

Every loop is bounded and every socket read has a timeout, so a server bug fails a test
instead of hanging it.
"""

from __future__ import annotations

import argparse
import json
import socket
import struct
import threading
import time

import numpy as np
import pytest
from hardware_fakes import FakeController, FakeLabVIEW, driven
from tvflow import _cmd_serve
from tvflow.hardware import BridgeServer, ProtocolError
from tvflow.hardware._protocol import MAX_MESSAGE_BYTES

TARGETS = [[0.0, 0.0], [10.0, 0.0]]
FAR = [[-5.0, 3.0], [14.0, -2.0]]


@pytest.fixture
def server():
    srv = BridgeServer(
        driven(FakeController(duration=0.4)),
        client_timeout=10.0,
        message_timeout=1.0,
        resync_timeout=0.3,
    ).start()
    yield srv
    srv.stop()


@pytest.fixture
def client(server):
    with FakeLabVIEW(server.address, timeout=5.0) as c:
        c.send({"type": "targets", "positions": TARGETS})
        yield c


def _positions(frame, pts=FAR, **extra):
    return {"type": "positions", "frame": frame, "time": 0.1 * frame, "positions": pts, **extra}


def _no_more_replies(c: FakeLabVIEW, wait: float = 0.2) -> None:
    c.sock.settimeout(wait)
    try:
        data = c.sock.recv(1, socket.MSG_PEEK)
    except TimeoutError:
        data = b""
    finally:
        c.sock.settimeout(5.0)
    assert data == b"", "the server sent a reply nobody asked for"


def test_binds_loopback_by_default(server):
    host, port = server.address
    assert host == "127.0.0.1" and port > 0


def test_scan_reply_is_the_contract(client):
    reply = client.ask(_positions(7))
    assert set(reply) == {"type", "frame", "centre", "angle", "length", "duration", "segments"}
    assert reply["type"] == "scan" and reply["frame"] == 7
    # Issue 11: one path is a one-segment program equal to the top-level fields.
    assert reply["segments"] == [{k: reply[k] for k in ("centre", "angle", "length", "duration")}]
    assert isinstance(reply["centre"], list) and len(reply["centre"]) == 2
    assert all(
        isinstance(v, float)
        for v in (*reply["centre"], reply["angle"], reply["length"], reply["duration"])
    )
    assert reply["length"] == 15.54 and reply["duration"] == 0.4
    assert 0.0 <= reply["angle"] < 2 * np.pi
    # The fake pushes the worst particle: the path sits on it.
    assert np.allclose(reply["centre"], FAR[0]) or np.allclose(reply["centre"], FAR[1])


def test_scan_reply_carries_every_segment_of_a_program():
    from types import SimpleNamespace

    from tvflow.core import ScanSegment

    segs = (
        ScanSegment(np.array([1.0, 2.0, 0.5]), 0.25, 500),
        ScanSegment(np.array([-3.0, 4.0, 7.0]), 0.125, 250),
    )
    decision = SimpleNamespace(path=segs[0].path, duration=0.375, segments=segs)
    controller = SimpleNamespace(propose=lambda positions, targets, **_: decision)
    service = driven(controller, scan_length=15.54, default_duration=1.0)
    service.set_targets(np.zeros((1, 2)))
    reply = service.reply_to(3, np.zeros((1, 2)))
    assert reply["type"] == "scan" and len(reply["segments"]) == 2
    assert reply["segments"][1] == {
        "centre": [-3.0, 4.0],
        "angle": pytest.approx(7.0 - 2 * np.pi),
        "length": 15.54,
        "duration": 0.125,
    }
    # The top-level fields are the first segment, with its own duration.
    assert reply["centre"] == [1.0, 2.0] and reply["duration"] == 0.25
    service.close()


def test_idle_when_there_is_nothing_worth_scanning(client):
    reply = client.ask(_positions(3, TARGETS))
    assert reply == {"type": "idle", "frame": 3}


def test_exactly_one_reply_per_positions_and_none_for_heartbeats_or_targets(client):
    for k in range(5):
        client.send({"type": "heartbeat"})
        client.send({"type": "targets", "positions": TARGETS})
        client.send(_positions(k))
    frames = [client.recv()["frame"] for _ in range(5)]
    assert frames == list(range(5))
    _no_more_replies(client)


def test_positions_without_targets_is_an_error(server):
    with FakeLabVIEW(server.address) as c:
        reply = c.ask(_positions(0))
        assert reply["type"] == "error" and "targets" in reply["message"]
        assert set(reply) == {"type", "message"}


@pytest.mark.parametrize(
    ("body", "match"),
    [
        (b"{not json", "not valid JSON"),
        (b"\xff\xfe{}", "UTF-8"),
        (b"", "not valid JSON"),
        (b"[1, 2]", "JSON object"),
        (b'"positions"', "JSON object"),
        (b'{"type": "positions", "frame": 1, "positions": [[NaN, 0]]}', "NaN"),
        (b'{"frame": 1}', "no 'type'"),
        (b'{"type": 5}', "type must be a string"),
        (b'{"type": "scan", "frame": 1}', "unexpected message type 'scan'"),
        (b'{"type": "hello"}', "unexpected message type"),
        (b'{"type": "positions", "positions": [[0, 0]]}', "no 'frame'"),
        (b'{"type": "positions", "frame": 1.5, "positions": [[0, 0]]}', "frame must be an integer"),
        (
            b'{"type": "positions", "frame": true, "positions": [[0, 0]]}',
            "frame must be an integer",
        ),
        (b'{"type": "positions", "frame": 1}', "no 'positions'"),
        (b'{"type": "positions", "frame": 1, "positions": [[0, "a"]]}', r"positions\[0\]\[1\]"),
        (b'{"type": "positions", "frame": 1, "positions": [[0, 1, 2]]}', r"positions\[0\]"),
        (b'{"type": "positions", "frame": 1, "positions": {"x": 1}}', "list of"),
        (b'{"type": "positions", "frame": 1, "time": "now", "positions": [[0, 0]]}', "time"),
        (b'{"type": "targets", "positions": []}', "must not be empty"),
        (b'{"type": "targets", "positions": [[0, 1e999]]}', "finite"),
    ],
    ids=lambda v: v[:40] if isinstance(v, bytes) else None,
)
def test_bad_messages_get_an_error_and_the_connection_goes_on(client, body, match):
    client.send_body(body)
    reply = client.recv()
    assert reply["type"] == "error"
    import re

    assert re.search(match, reply["message"]), reply["message"]
    assert client.ask(_positions(42))["frame"] == 42


def test_controller_errors_are_error_replies(client):
    reply = client.ask(_positions(1, [[0.0, 0.0]]))  # 1 position, 2 targets
    assert reply["type"] == "error" and "1 positions but 2 targets" in reply["message"]
    assert client.ask(_positions(2))["type"] == "scan"


def test_a_message_of_exactly_1_mib_is_accepted(client):
    msg = json.dumps({"type": "heartbeat"}).encode()
    body = msg + b" " * (MAX_MESSAGE_BYTES - len(msg))
    assert len(body) == MAX_MESSAGE_BYTES
    client.send_body(body)
    assert client.ask(_positions(5))["frame"] == 5
    _no_more_replies(client)


def test_oversized_with_its_body_is_refused_and_skipped(client):
    body = b'{"type": "heartbeat", "pad": "' + b"x" * MAX_MESSAGE_BYTES + b'"}'
    sender = threading.Thread(target=client.send_body, args=(body,))
    sender.start()
    reply = client.recv()
    sender.join(10)
    assert reply["type"] == "error" and "1 MiB" in reply["message"]
    assert client.ask(_positions(6))["frame"] == 6
    _no_more_replies(client)


def test_oversized_header_alone_is_refused_and_the_next_message_served(client):
    client.send_raw(struct.pack(">I", 0xFFFFFFFF))
    reply = client.recv()
    assert reply["type"] == "error" and str(0xFFFFFFFF) in reply["message"]
    assert client.ask(_positions(8))["frame"] == 8
    # Also when the next message follows at once, before the error was read.
    client.send_raw(struct.pack(">I", MAX_MESSAGE_BYTES + 1))
    client.send(_positions(9))
    assert client.recv()["type"] == "error"
    assert client.recv()["frame"] == 9


def _until(predicate, timeout: float = 5.0) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        assert time.monotonic() < deadline, "condition not reached in time"
        time.sleep(0.01)


def test_dropped_clients_leave_the_server_ready(server):
    drops = [
        b"\x00\x00",  # half a header
        struct.pack(">I", 100) + b'{"type": "pos',  # half a body
        struct.pack(">I", 2 * MAX_MESSAGE_BYTES),  # oversized, then gone
    ]
    for raw in drops:
        with FakeLabVIEW(server.address) as c:
            c.send_raw(raw)
    with FakeLabVIEW(server.address) as c:  # sets targets, asks, then vanishes unread
        c.send({"type": "targets", "positions": TARGETS})
        c.send(_positions(0))
    # That client owned the targets: wait until the server has seen it go (its queued
    # messages are processed first), instead of racing it with the next client.
    _until(lambda: server.clients_served == 4 and server.owner is None and not server.connections)
    with FakeLabVIEW(server.address) as c:  # same host: takes over within the grace
        assert c.ask(_positions(1))["type"] == "scan"  # the targets are kept
    _until(lambda: server.clients_served == 5)


def test_a_slow_sender_mid_message_is_dropped_with_an_error():
    srv = BridgeServer(driven(FakeController(), targets=TARGETS), message_timeout=0.2)
    with srv, FakeLabVIEW(srv.address) as c:
        c.send_raw(struct.pack(">I", 50) + b'{"type":')
        reply = c.recv()
        assert reply["type"] == "error" and "incomplete" in reply["message"]
        assert c.recv() is None  # closed
        with FakeLabVIEW(srv.address) as c2:
            assert c2.ask(_positions(1))["type"] == "scan"


def test_silent_clients_time_out_and_heartbeats_keep_them():
    srv = BridgeServer(driven(FakeController(), targets=TARGETS), client_timeout=0.3)
    with srv:
        with FakeLabVIEW(srv.address) as c:
            for _ in range(4):
                time.sleep(0.15)
                c.send({"type": "heartbeat"})
            assert c.ask(_positions(1))["type"] == "scan"
            time.sleep(0.6)
            assert c.recv() is None  # the server hung up


def test_two_clients_at_once_one_owns_the_targets(server):
    with FakeLabVIEW(server.address) as a, FakeLabVIEW(server.address) as b:
        a.send({"type": "targets", "positions": TARGETS})
        # targets get no reply: a's own round trip guarantees they were taken before b asks
        assert a.ask(_positions(2))["frame"] == 2
        reply = b.ask(_positions(1))
        assert reply["type"] == "error" and "another client" in reply["message"]
        b.send({"type": "heartbeat"})  # heartbeats are fine
        assert a.ask(_positions(3))["frame"] == 3
        _no_more_replies(b)


def test_client_helpers_refuse_oversized():
    from tvflow.hardware._protocol import encode

    with pytest.raises(ProtocolError, match="exceeds"):
        encode({"type": "heartbeat", "pad": "x" * MAX_MESSAGE_BYTES})


def test_round_trip_latency(client):
    times = []
    for k in range(300):
        t0 = time.perf_counter()
        reply = client.ask(_positions(k))
        times.append(time.perf_counter() - t0)
        assert reply["frame"] == k
    ms = np.array(times) * 1e3
    # Reported, not asserted: timings are not a test.
    print(
        "\nbridge round trip over loopback (instant fake controller): "
        f"median {np.median(ms):.3f} ms, p99 {np.percentile(ms, 99):.3f} ms"
    )


def test_serve_arguments_default_to_loopback():
    parser = argparse.ArgumentParser()
    _cmd_serve.add_arguments(parser)
    args = parser.parse_args(["--port", "6000"])
    assert (args.port, args.host, args.scenario) == (6000, "127.0.0.1", None)
    args = parser.parse_args(["--port", "6000", "--host", "0.0.0.0", "--scenario", "x.toml"])
    assert (args.host, args.scenario) == ("0.0.0.0", "x.toml")


def test_warm_up_makes_one_throw_away_decision_with_or_without_targets():
    """`tvflow serve` warms a twin of the served controller (same scenario and seed), so
    the served one's random stream starts untouched (the record/replay test checks that)."""
    controller = FakeController()
    _cmd_serve._warm_up(controller, None)  # no targets yet: one bead near the origin
    assert controller.calls == 1
    _cmd_serve._warm_up(controller, np.array(TARGETS))
    assert controller.calls == 2
