"""The LabVIEW TCP protocol: framing, and validated messages in both directions.

Framing: a 4-byte big-endian unsigned length, then that many bytes of UTF-8 JSON holding
one object. Messages over `MAX_MESSAGE_BYTES` (1 MiB) are refused.

Client -> server:
    {"type": "targets",   "positions": [[x, y], ...]}                        µm
    {"type": "positions", "frame": k, "time": s, "positions": [[x, y], ...]}  µm
    {"type": "heartbeat"}
Server -> client:
    {"type": "scan", "frame": k, "centre": [x, y], "angle": rad, "length": µm, "duration": s}
    {"type": "idle", "frame": k}
    {"type": "error", "message": "..."}

Every `positions` message gets exactly one reply (scan, idle or error); `targets` and
`heartbeat` get none unless they are invalid (then an error). Unknown extra keys are
ignored; a missing or wrong-typed field is an error naming it. "time" is optional.
"""

from __future__ import annotations

import enum
import json
import socket
import struct
from dataclasses import dataclass

import numpy as np
from tvflow._validate import finite_real, plain

from ._errors import ProtocolError

MAX_MESSAGE_BYTES = 1 << 20
"""Largest accepted message body [bytes] (1 MiB)."""

HEADER = struct.Struct(">I")


class ClientMessageType(str, enum.Enum):
    TARGETS = "targets"
    POSITIONS = "positions"
    HEARTBEAT = "heartbeat"


class ServerMessageType(str, enum.Enum):
    SCAN = "scan"
    IDLE = "idle"
    ERROR = "error"


@dataclass(frozen=True, eq=False)
class TargetsMessage:
    positions: np.ndarray  # (M, 2) µm


@dataclass(frozen=True, eq=False)
class PositionsMessage:
    frame: int
    time: float | None
    positions: np.ndarray  # (N, 2) µm


@dataclass(frozen=True)
class HeartbeatMessage:
    pass


# -- framing -------------------------------------------------------------------------
def encode(message: dict) -> bytes:
    """One framed message: length header + compact UTF-8 JSON."""
    body = json.dumps(message, separators=(",", ":"), allow_nan=False).encode("utf-8")
    if len(body) > MAX_MESSAGE_BYTES:
        raise ProtocolError(f"message of {len(body)} bytes exceeds {MAX_MESSAGE_BYTES} bytes")
    return HEADER.pack(len(body)) + body


def recv_exact(sock: socket.socket, n: int) -> bytes | None:
    """Exactly n bytes, or None if the peer closed before sending any; ProtocolError if it
    closed part way."""
    chunks, got = [], 0
    while got < n:
        chunk = sock.recv(min(n - got, 1 << 16))
        if not chunk:
            if got == 0:
                return None
            raise ProtocolError(f"connection closed after {got} of {n} bytes")
        chunks.append(chunk)
        got += len(chunk)
    return b"".join(chunks)


def read_message(sock: socket.socket) -> dict | None:
    """Read one framed message (a client-side helper; the server reads its own way)."""
    header = recv_exact(sock, HEADER.size)
    if header is None:
        return None
    (length,) = HEADER.unpack(header)
    if length > MAX_MESSAGE_BYTES:
        raise ProtocolError(f"message of {length} bytes exceeds {MAX_MESSAGE_BYTES} bytes")
    body = recv_exact(sock, length)
    if body is None:
        raise ProtocolError("connection closed before the message body")
    return decode_json(body)


def send_message(sock: socket.socket, message: dict) -> None:
    sock.sendall(encode(message))


# -- decoding and validation ---------------------------------------------------------
def _reject_constant(name: str):
    raise ValueError(f"{name} is not valid JSON")


def decode_json(body: bytes) -> dict:
    """UTF-8 JSON object -> dict (NaN and Infinity refused)."""
    try:
        text = body.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ProtocolError(f"message is not valid UTF-8: {exc}") from None
    try:
        obj = json.loads(text, parse_constant=_reject_constant)
    except ValueError as exc:
        raise ProtocolError(f"message is not valid JSON: {exc}") from None
    if not isinstance(obj, dict):
        raise ProtocolError(f"message must be a JSON object, got {type(obj).__name__}")
    return obj


def _number(value, field: str) -> float:
    return finite_real(field, value, error=ProtocolError)


def _points(value, field: str, *, allow_empty: bool) -> np.ndarray:
    if not isinstance(value, list):
        raise ProtocolError(f"{field} must be a list of [x, y] pairs, got {type(value).__name__}")
    if not value and not allow_empty:
        raise ProtocolError(f"{field} must not be empty")
    out = np.empty((len(value), 2))
    for i, p in enumerate(value):
        if not isinstance(p, list) or len(p) != 2:
            raise ProtocolError(f"{field}[{i}] must be an [x, y] pair, got {plain(p)}")
        out[i, 0] = _number(p[0], f"{field}[{i}][0]")
        out[i, 1] = _number(p[1], f"{field}[{i}][1]")
    return out


def parse_client_message(obj: dict) -> TargetsMessage | PositionsMessage | HeartbeatMessage:
    """Validate one decoded client message."""
    kind = obj.get("type")
    if "type" not in obj:
        raise ProtocolError("message has no 'type'")
    if not isinstance(kind, str):
        raise ProtocolError(f"type must be a string, got {kind!r}")
    try:
        kind = ClientMessageType(kind)
    except ValueError:
        choices = ", ".join(repr(t.value) for t in ClientMessageType)
        raise ProtocolError(
            f"unexpected message type {obj['type']!r} (expected {choices})"
        ) from None
    if kind is ClientMessageType.HEARTBEAT:
        return HeartbeatMessage()
    if "positions" not in obj:
        raise ProtocolError(f"{kind.value} message has no 'positions'")
    if kind is ClientMessageType.TARGETS:
        return TargetsMessage(_points(obj["positions"], "positions", allow_empty=False))
    if "frame" not in obj:
        raise ProtocolError("positions message has no 'frame'")
    frame = obj["frame"]
    if isinstance(frame, bool) or not isinstance(frame, int):
        raise ProtocolError(f"frame must be an integer, got {plain(frame)}")
    t = obj.get("time")
    time = None if t is None else _number(t, "time")
    return PositionsMessage(frame, time, _points(obj["positions"], "positions", allow_empty=True))


# -- server replies ------------------------------------------------------------------
def scan_reply(frame: int, centre, angle: float, length: float, duration: float) -> dict:
    return {
        "type": ServerMessageType.SCAN.value,
        "frame": int(frame),
        "centre": [float(centre[0]), float(centre[1])],
        "angle": float(angle),
        "length": float(length),
        "duration": float(duration),
    }


def idle_reply(frame: int) -> dict:
    return {"type": ServerMessageType.IDLE.value, "frame": int(frame)}


def error_reply(message: str) -> dict:
    return {"type": ServerMessageType.ERROR.value, "message": str(message)}
