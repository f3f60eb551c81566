"""The bridge against hostile and unlucky peers: bounds, framing faults, load, descriptors.

Each bar of issue 14 is one test: after the attack the server is alive and a good client
gets its reply. Waits are bounded by socket timeouts (liveness), never asserted as timings.
"""

from __future__ import annotations

import json
import logging
import os
import re
import socket
import struct
import subprocess
import sys
import textwrap
import threading
import time

import numpy as np
import pytest
from hardware_fakes import FakeController, FakeLabVIEW, driven
from tvflow.core import COORDINATE_LIMIT_UM
from tvflow.hardware import BridgeServer, HardwareValueError
from tvflow.hardware._protocol import MAX_ERROR_BYTES, MAX_MESSAGE_BYTES, recv_exact

TARGETS = [[0.0, 0.0], [10.0, 0.0]]
FAR = [[-5.0, 3.0], [14.0, -2.0]]


def _positions(frame, pts=FAR):
    return {"type": "positions", "frame": frame, "positions": pts}


class AssigningController(FakeController):
    """The fake, but every decision first runs the paper's munkres assignment: the code
    path that looped forever on 1e13 µm coordinates."""

    def propose(self, positions, targets, **_):
        from tvflow.engine._assignment import assign

        p, t = np.asarray(positions, float), np.asarray(targets, float)
        if len(p) == len(t):
            t = t[assign(p, t, solver="munkres")]
        return super().propose(p, t)


@pytest.fixture
def server():
    srv = BridgeServer(
        driven(AssigningController(duration=0.4), decision_budget=2.0),
        client_timeout=10.0,
        message_timeout=1.0,
        resync_timeout=0.2,
    ).start()
    yield srv
    srv.stop()


@pytest.fixture
def owner(server):
    with FakeLabVIEW(server.address, timeout=5.0) as c:
        c.send({"type": "targets", "positions": TARGETS})
        assert c.ask(_positions(0))["type"] == "scan"
        yield c


def recv_frame(c: FakeLabVIEW) -> tuple[int, dict | None]:
    """(framed size in bytes, decoded reply), or (0, None) when the server closed."""
    header = recv_exact(c.sock, 4)
    if header is None:
        return 0, None
    (n,) = struct.unpack(">I", header)
    body = recv_exact(c.sock, n)
    assert body is not None
    return 4 + n, json.loads(body)


def assert_good_client_served(c: FakeLabVIEW, frame: int = 99) -> None:
    reply = c.ask(_positions(frame))
    assert reply is not None and reply["type"] == "scan" and reply["frame"] == frame, reply


# -- 1. bounded inputs -------------------------------------------------------------------
@pytest.mark.parametrize(
    ("message", "match"),
    [
        (
            {"type": "targets", "positions": [[1e13, 0.0], [0.0, 0.0]]},
            r"^positions\[0\]\[0\] must be in \[-5000, 5000\] µm, got 10000000000000\.0$",
        ),
        (
            _positions(1, [[1e200, 0.0], [0.0, -1e200]]),
            r"^positions\[0\]\[0\] must be in \[-5000, 5000\] µm, got 1e\+200$",
        ),
        ({"type": "targets", "positions": [[float(i), 0.0] for i in range(10_000)]}, "at most"),
        (_positions(2, [[0.0, 0.0]] * 101), "at most 100"),
    ],
    ids=["targets-1e13", "positions-1e200", "targets-10000", "positions-101"],
)
def test_out_of_range_inputs_get_an_error_and_the_server_answers_next(owner, message, match):
    owner.send(message)
    size, reply = recv_frame(owner)
    assert reply["type"] == "error" and re.search(match, reply["message"]), reply
    assert size <= MAX_ERROR_BYTES
    assert_good_client_served(owner)  # the targets were kept: FAR still gets a scan


def test_the_api_bounds_targets_too():
    service = driven(FakeController(), max_points=3)
    with pytest.raises(HardwareValueError, match="±5000"):
        service.set_targets([[1e13, 0.0]])
    with pytest.raises(HardwareValueError, match=r"^targets must have at most 3 row\(s\), got 4$"):
        service.set_targets([[0.0, 0.0]] * 4)
    reply = service.reply_to(1, [[COORDINATE_LIMIT_UM * 2, 0.0]])
    assert reply["type"] == "error"


class _Blocking:
    """A controller whose decisions hang until released (a stand-in for a runaway one)."""

    def __init__(self):
        self.release = threading.Event()

    def propose(self, positions, targets, **_):
        self.release.wait(30)
        return FakeController().propose(positions, targets)


def test_a_runaway_decision_answers_error_and_never_blocks_the_server():
    ctl = _Blocking()
    service = driven(ctl, targets=TARGETS, decision_budget=0.3, cold_budget=0.3)
    with BridgeServer(service, message_timeout=1.0) as srv, FakeLabVIEW(srv.address) as c:
        reply = c.ask(_positions(1))
        assert reply["type"] == "error" and "budget" in reply["message"]
        # while it runs on, later decisions are refused at once instead of queueing
        reply = c.ask(_positions(2))
        assert reply["type"] == "error" and "still running past" in reply["message"]
        ctl.release.set()
        for _ in range(50):
            reply = c.ask(_positions(3))
            if reply["type"] == "scan":
                break
            time.sleep(0.05)
        assert reply["type"] == "scan" and reply["frame"] == 3
    assert service.overruns >= 2


# -- 2. defect-4 messages: an error each, the connection goes on -------------------------
DEFECT_BODIES = {
    "int-400-digits-frame": b'{"type": "positions", "frame": ' + b"9" * 400 + b', "positions": []}',
    "int-400-digits-coordinate": b'{"type": "targets", "positions": [[' + b"1" * 400 + b", 0]]}",
    "int-400-digits-time": b'{"type": "positions", "frame": 1, "time": -'
    + b"7" * 400
    + b', "positions": []}',
    "nesting-1000": b'{"type": "targets", "positions": ' + b"[" * 1000 + b"]" * 1000 + b"}",
    "nesting-100000": b"[" * 100_000 + b"]" * 100_000,
    "echo-over-1-MiB": b'{"type": "' + b"x" * (MAX_MESSAGE_BYTES - 100) + b'"}',
    "echo-huge-pair": b'{"type": "targets", "positions": [["'
    + b"y" * (MAX_MESSAGE_BYTES // 2)
    + b'", 0, 1]]}',
    "escape-heavy": b'{"type": "' + b"\\ud83d\\ude00" * 40_000 + b'"}',
}


@pytest.mark.parametrize("name", DEFECT_BODIES)
def test_defect_messages_get_a_small_error_and_the_connection_goes_on(owner, name):
    owner.send_body(DEFECT_BODIES[name])
    size, reply = recv_frame(owner)
    assert reply is not None and reply["type"] == "error", reply
    assert size <= MAX_ERROR_BYTES
    assert_good_client_served(owner)


def test_header_desync_undercount_is_one_error_then_the_next_frame(owner):
    good = json.dumps(_positions(7)).encode()
    first = json.dumps(_positions(6)).encode()
    # header promises 10 bytes more than the body: the next frame's start is swallowed
    owner.send_raw(struct.pack(">I", len(first) + 10) + first)
    owner.send_raw(struct.pack(">I", len(good)) + good)
    _, reply = recv_frame(owner)
    assert reply["type"] == "error" and "framing lost" in reply["message"], reply
    _, reply = recv_frame(owner)
    assert reply["type"] == "scan" and reply["frame"] == 7, reply  # resynchronised
    assert_good_client_served(owner)


def test_header_desync_overcount_with_garbage_header_resynchronises(owner):
    first = json.dumps(_positions(6)).encode()
    # header promises fewer bytes than the body: the rest is read as a (huge) header
    owner.send_raw(struct.pack(">I", 20) + first)
    replies = [recv_frame(owner)[1] for _ in range(2)]
    assert all(r["type"] == "error" for r in replies), replies
    assert_good_client_served(owner)


def test_long_bad_messages_write_short_log_lines(owner, caplog):
    with caplog.at_level(logging.INFO, logger="tvflow.hardware.bridge"):
        owner.send_body(b'{"type": "' + b"z" * 800_000 + b'"}')
        assert recv_frame(owner)[1]["type"] == "error"
        assert_good_client_served(owner)
    assert caplog.records
    assert max(len(r.getMessage()) for r in caplog.records) < 400


def test_error_replies_are_logged_at_a_bounded_rate(owner, caplog, monkeypatch):
    from tvflow.hardware import _bridge

    monkeypatch.setattr(_bridge, "LOG_RATE", 3)  # 3 a second: 60 errors always exceed it
    with caplog.at_level(logging.WARNING, logger="tvflow.hardware.bridge"):
        for _ in range(60):
            owner.send_body(b"{junk")
        for _ in range(60):  # every one is still answered
            assert recv_frame(owner)[1]["type"] == "error"
        time.sleep(1.05)
        owner.send_body(b"{junk")
        assert recv_frame(owner)[1]["type"] == "error"
    lines = [r.getMessage() for r in caplog.records if "error reply" in r.getMessage()]
    assert 3 < len(lines) < 60
    assert "more error replies not logged" in lines[-1]


# -- 2. slow and idle peers, connection cap, descriptors ----------------------------------
def test_a_one_byte_per_second_client_is_closed_at_the_message_deadline(server, owner):
    body = json.dumps(_positions(5)).encode()
    data = struct.pack(">I", len(body)) + body
    got: list = []

    def slow():
        with FakeLabVIEW(server.address, timeout=10.0) as s:
            for b in data[:3]:
                try:
                    s.send_raw(bytes([b]))
                except OSError:  # the server hung up at the deadline
                    break
                time.sleep(1.0)
            got.append(recv_frame(s)[1])
            try:
                got.append(recv_frame(s)[1])
            except ConnectionResetError:
                got.append(None)

    t = threading.Thread(target=slow)
    t.start()
    time.sleep(0.2)
    assert_good_client_served(owner, 11)  # served while the slow client dribbles
    t.join(15)
    assert got[0]["type"] == "error" and "incomplete" in got[0]["message"]
    assert got[1] is None  # closed after the deadline of the whole message
    assert_good_client_served(owner, 12)


def test_over_the_cap_the_newcomer_or_a_silent_connection_gets_an_error():
    service = driven(FakeController(), targets=TARGETS)
    with BridgeServer(service, max_connections=2, message_timeout=1.0) as srv:
        with FakeLabVIEW(srv.address) as a, FakeLabVIEW(srv.address) as silent:
            assert a.ask(_positions(1))["type"] == "scan"  # a owns; `silent` sends nothing
            time.sleep(0.1)
            with FakeLabVIEW(srv.address) as b:
                # the silent connection made room
                _, reply = recv_frame(silent)
                assert reply["type"] == "error" and "limit of 2" in reply["message"]
                assert recv_frame(silent) == (0, None)
                b.send({"type": "heartbeat"})
                time.sleep(0.1)
                with FakeLabVIEW(srv.address) as c:  # a and b both spoke: c is refused
                    _, reply = recv_frame(c)
                    assert reply["type"] == "error" and "limit of 2" in reply["message"]
                    assert recv_frame(c) == (0, None)
                assert a.ask(_positions(2))["type"] == "scan"
        assert srv.refused == 2


_SERVER = textwrap.dedent(
    """
    import resource, sys, time
    sys.path.insert(0, {tests!r})
    resource.setrlimit(resource.RLIMIT_NOFILE, ({nofile}, {nofile}))
    from hardware_fakes import FakeController, driven
    from tvflow.hardware import BridgeServer
    srv = BridgeServer(driven(FakeController(), targets={targets!r}),
                       max_connections={cap}, client_timeout=30.0, message_timeout=2.0)
    print(srv.address[1], flush=True)
    srv.start()
    sys.stdin.read()  # until the test closes our stdin
    srv.stop()
    print("stopped", srv.clients_served, srv.refused, flush=True)
    """
)


def _raise_own_fd_limit(need: int) -> None:
    import resource

    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    if soft < need:
        if hard != resource.RLIM_INFINITY and hard < need:
            pytest.skip(f"needs {need} file descriptors, the hard limit is {hard}")
        resource.setrlimit(resource.RLIMIT_NOFILE, (need, hard))


@pytest.mark.parametrize(
    ("nofile", "cap", "idle"),
    [(1024, 8, 1100), (64, 500, 200)],
    ids=["1100-idle-ulimit-1024", "descriptors-exhausted-ulimit-64"],
)
def test_idle_connections_and_descriptor_exhaustion_never_stop_the_server(nofile, cap, idle):
    _raise_own_fd_limit(idle + 200)
    code = _SERVER.format(tests=os.path.dirname(__file__), nofile=nofile, cap=cap, targets=TARGETS)
    proc = subprocess.Popen(
        [sys.executable, "-c", code],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    socks: list[socket.socket] = []
    try:
        port = int(proc.stdout.readline())
        for _ in range(idle):
            try:
                socks.append(socket.create_connection(("127.0.0.1", port), timeout=5.0))
            except OSError:
                pass  # a full backlog may refuse: that is the kernel's answer, not a crash
        time.sleep(0.3)
        assert proc.poll() is None, "the server died"
        if cap > nofile:  # exhausted: a newcomer is refused with an error, not dropped
            with FakeLabVIEW(("127.0.0.1", port), timeout=5.0) as c:
                reply = c.recv()
                assert reply is None or reply["type"] == "error"
            for s in socks:
                s.close()
            socks.clear()
            time.sleep(0.5)
        with FakeLabVIEW(("127.0.0.1", port), timeout=5.0) as c:
            assert_good_client_served(c)
        assert proc.poll() is None
    finally:
        for s in socks:
            s.close()
        out, _ = proc.communicate("", timeout=30)
    assert proc.returncode == 0 and "stopped" in out
    _served, refused = (int(v) for v in out.split("stopped")[1].split())
    assert refused > 0  # over the cap, or out of descriptors: refused, and still serving


def test_a_storm_of_200_connects_while_the_owner_sends_positions_every_50_ms(server, owner):
    replies: list = []
    lock = threading.Lock()

    def storm_client(k):
        try:
            with FakeLabVIEW(server.address, timeout=10.0) as c:
                c.send(_positions(1000 + k))
                reply = c.recv()
        except OSError as exc:  # reset after the error reply: a documented close
            reply = {"type": "closed", "message": str(exc)}
        with lock:
            replies.append(reply)

    threads = [threading.Thread(target=storm_client, args=(k,)) for k in range(200)]
    for t in threads:
        t.start()
    frames = []
    for k in range(40):
        reply = owner.ask(_positions(k))
        frames.append(reply["frame"])
        time.sleep(0.05)
    for t in threads:
        t.join(20)
    assert frames == list(range(40))  # every reply came, in order
    assert len(replies) == 200
    # each got an answer: refused at the cap, not the owner, or (rarely) reset after it
    assert all(r is None or r["type"] in ("error", "closed") for r in replies), replies[:3]
    assert_good_client_served(owner)
