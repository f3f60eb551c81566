"""Hypothesis strategies and invariant checks for fuzzing the bridge (tests and benchmarks).

`frames()` draws whole client frames: grammar-built messages (right and wrong types,
huge integers, NaN, deep nesting, wrong shapes, extra keys) encoded as JSON, plus raw
mutations (truncations, flipped bytes, random bytes). `check_session` sends some frames and
then a sentinel, and checks the invariants: the server stays up, the sentinel is answered
(or the connection is closed after an `error`, a documented close), every `error` is at
most 1 KiB, and no `scan` names a path outside the safe field.
"""

from __future__ import annotations

import json
import math
import socket
import struct
import time

import numpy as np
from hypothesis import strategies as st
from tvflow.hardware._protocol import MAX_ERROR_BYTES, recv_exact

SAFE = 50.0
"""The fuzzed server's safe field is ±SAFE µm."""

SENTINEL = 987_654_321
TARGETS = [[0.0, 0.0], [10.0, 0.0]]

_numbers = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(min_value=-60.0, max_value=60.0),
    st.integers(min_value=-(10**30), max_value=10**30),
    st.integers(min_value=-5, max_value=5),
    st.just(10**400),
    st.booleans(),
    st.none(),
    st.text(max_size=8),
)
_pair = st.one_of(
    st.lists(_numbers, min_size=2, max_size=2),
    st.lists(_numbers, max_size=4),
    _numbers,
    st.dictionaries(st.text(max_size=3), _numbers, max_size=2),
)
_points = st.one_of(
    st.lists(st.lists(st.floats(-100.0, 100.0), min_size=2, max_size=2), max_size=4),
    st.lists(_pair, max_size=6),
    _numbers,
    st.integers(0, 3).map(lambda k: [[0.0, 0.0]] * (10**k + 1)),  # 2 to 1001 points
)
_json = st.recursive(
    st.one_of(st.none(), st.booleans(), st.floats(), st.integers(), st.text(max_size=10)),
    lambda inner: st.one_of(
        st.lists(inner, max_size=3), st.dictionaries(st.text(max_size=5), inner, max_size=3)
    ),
    max_leaves=12,
)


@st.composite
def messages(draw) -> dict:
    """One client message from the protocol's grammar, often subtly wrong."""
    kind = draw(
        st.one_of(
            st.sampled_from(["targets", "positions", "heartbeat"]),
            st.sampled_from(["scan", "idle", "error", "", "POSITIONS"]),
            _numbers,
        )
    )
    msg: dict = {}
    if draw(st.booleans()) or kind in ("targets", "positions"):
        msg["type"] = kind
    if draw(st.integers(0, 4)):
        msg["positions"] = draw(_points)
    if draw(st.integers(0, 3)):
        msg["frame"] = draw(st.one_of(st.integers(-(2**70), 2**70), _numbers))
    if draw(st.integers(0, 3)) == 0:
        msg["time"] = draw(_numbers)
    if draw(st.integers(0, 4)) == 0:
        msg[draw(st.text(max_size=6))] = draw(_json)
    return msg


def _nested(depth: int) -> bytes:
    return b'{"type": "targets", "positions": ' + b"[" * depth + b"]" * depth + b"}"


@st.composite
def bodies(draw) -> bytes:
    """One frame body: a grammar message as JSON, or a mutation of one, or noise."""
    how = draw(st.integers(0, 9))
    text = json.dumps(draw(messages()), allow_nan=True).encode()
    if how <= 4:
        return text
    if how == 5:  # truncated
        return text[: draw(st.integers(0, max(0, len(text) - 1)))]
    if how == 6:  # flipped bytes
        data = bytearray(text)
        for _ in range(draw(st.integers(1, 4))):
            if data:
                i = draw(st.integers(0, len(data) - 1))
                data[i] = draw(st.integers(0, 255))
        return bytes(data)
    if how == 7:
        return draw(st.binary(max_size=64))
    if how == 8:
        return _nested(draw(st.sampled_from([3, 31, 33, 999, 1000, 5000])))
    return b'{"type": "positions", "frame": ' + b"9" * draw(st.integers(18, 500)) + b"}"


def frame(body: bytes, *, delta: int = 0) -> bytes:
    """body with its header; `delta` makes the header lie by that many bytes."""
    return struct.pack(">I", max(0, len(body) + delta)) + body


def _good(frame_no: int) -> bytes:
    return frame(
        json.dumps(
            {"type": "positions", "frame": frame_no, "positions": [[-30.0, 20.0], [35.0, -25.0]]}
        ).encode()
    )


def sentinel_frames(repeat: int = 1) -> bytes:
    """Good targets then a good positions message (frame SENTINEL), `repeat` times."""
    targets = frame(json.dumps({"type": "targets", "positions": TARGETS}).encode())
    return (targets + _good(SENTINEL)) * repeat


def recv_reply(sock: socket.socket) -> tuple[int, dict | None]:
    header = recv_exact(sock, 4)
    if header is None:
        return 0, None
    (n,) = struct.unpack(">I", header)
    body = recv_exact(sock, n)
    if body is None:
        return 0, None
    return 4 + n, json.loads(body)


def check_reply(size: int, reply: dict) -> None:
    """Invariants of any one reply."""
    kind = reply["type"]
    assert kind in ("scan", "idle", "error"), reply
    if kind == "error":
        assert size <= MAX_ERROR_BYTES, size
        assert isinstance(reply["message"], str) and reply["message"]
    if kind == "scan":
        half, a = 0.5 * reply["length"], reply["angle"]
        for s in (-half, half):
            x = reply["centre"][0] + s * math.cos(a)
            y = reply["centre"][1] + s * math.sin(a)
            assert -SAFE <= x <= SAFE and -SAFE <= y <= SAFE, reply


def _owner_left(server, timeout: float = 10.0) -> None:
    """Wait until the previous session's connection has let go of the targets."""
    deadline = time.monotonic() + timeout
    while server.owner is not None:
        assert time.monotonic() < deadline, "the previous client still owns the targets"
        time.sleep(0.002)


def check_session(server, payload: bytes, *, timeout: float = 10.0) -> str:
    """Send `payload` then sentinel frames on one connection; check every reply.

    Returns "answered" (the sentinel got its reply) or "closed" (the server closed the
    connection after an `error`, as documented for a missed deadline or lost framing).
    """
    _owner_left(server)
    with socket.create_connection(server.address, timeout=timeout) as sock:
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        try:
            sock.sendall(payload + sentinel_frames(3))
        except OSError:
            pass  # closed while we were still sending: the replies tell why
        last_error = None
        for _ in range(10_000):
            try:
                size, reply = recv_reply(sock)
            except ConnectionResetError:
                size, reply = 0, None
            if reply is None:
                assert last_error is not None, "closed without an error reply"
                return "closed"
            check_reply(size, reply)
            if reply["type"] == "error":
                last_error = reply
            if reply.get("frame") == SENTINEL:
                return "answered"
        raise AssertionError("no end of replies")


def make_server(*, message_timeout: float = 0.5):
    """A started loopback server with a ±1000 µm controller and a ±SAFE µm safe field."""
    from hardware_fakes import FakeDecision, driven
    from tvflow.hardware import BridgeServer, SafeField

    class Wide:
        def __init__(self) -> None:
            self.rng = np.random.default_rng(0)

        def propose(self, positions, targets, **_):
            if len(positions) != len(targets):
                raise ValueError(f"{len(positions)} positions but {len(targets)} targets")
            cx, cy = self.rng.uniform(-1000.0, 1000.0, 2)
            if self.rng.random() < 0.5:
                cx, cy = self.rng.uniform(-SAFE, SAFE, 2)
            return FakeDecision(np.array([cx, cy, self.rng.uniform(0.0, 7.0)]), 0.5)

    service = driven(Wide(), safe_field=SafeField(-SAFE, -SAFE, SAFE, SAFE), decision_budget=2.0)
    # One connection per example, closed at once: a cap well above what a busy machine
    # leaves lingering keeps the connection cap (tested on its own) out of the way.
    return BridgeServer(
        service,
        message_timeout=message_timeout,
        resync_timeout=0.1,
        client_timeout=5.0,
        max_connections=256,
    ).start()


def good_client_served(server) -> None:
    """A fresh connection's positions message is answered."""
    _owner_left(server)
    with socket.create_connection(server.address, timeout=10.0) as sock:
        sock.sendall(sentinel_frames(1))
        while True:
            size, reply = recv_reply(sock)
            assert reply is not None, "a good client got no reply"
            check_reply(size, reply)
            if reply.get("frame") == SENTINEL:
                return
