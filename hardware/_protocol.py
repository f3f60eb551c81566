"""The LabVIEW TCP protocol: framing, and validated messages in both directions.

Framing: a 4-byte big-endian unsigned length, then that many bytes of UTF-8 JSON holding
one object. Messages over `MAX_MESSAGE_BYTES` (1 MiB) are refused.

Bounds (each breach is an `error` naming the field, never a crash): coordinates finite and
within ±`COORDINATE_LIMIT_UM` (5 mm); at most `MAX_POINT_COUNT` positions or targets per
message (configurable per server); integers of at most `MAX_INT_DIGITS` digits; JSON nested
at most `MAX_NESTING` deep; every `error` reply frame at most `MAX_ERROR_BYTES` (1 KiB).
A connection's first message may carry `"token": "..."` (required where the server has
a token); it is ignored otherwise.

Client -> server:
    {"type": "targets",   "positions": [[x, y], ...]}                        µm
        optionally with the goal keys of a scenario (docs/objectives.md): "placement",
        "anchor", "anchor_weight", "path", "assign", "contact", "apart", "stages",
        "zones" ("positions" may then be left out), validated by `tvflow.core`'s
        `goal_from_dict` exactly as the scenario keys are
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
import re
import reprlib
import socket
import struct
from dataclasses import dataclass, field

import numpy as np
from tvflow.core import (
    COORDINATE_LIMIT_UM,
    GOAL_MESSAGE_KEYS,
    Goal,
    count,
    finite_real,
    goal_from_message,
)

from ._errors import ProtocolError

MAX_MESSAGE_BYTES = 1 << 20
"""Largest accepted message body [bytes] (1 MiB)."""

MAX_ERROR_BYTES = 1024
"""Largest `error` reply, header included [bytes]: an error never echoes a whole input."""

MAX_POINT_COUNT = 100
"""Default cap on positions / targets per message (a server may set its own)."""

MAX_NESTING = 32
"""Deepest accepted JSON nesting (the protocol itself needs 3)."""

MAX_INT_DIGITS = 20
"""Longest accepted JSON integer [digits] (a 64-bit frame counter needs 20)."""

HEADER = struct.Struct(">I")

FRAME_START = re.compile(rb"\x00[\x00-\x10][\x00-\xff]{2}\{")
"""Where a frame may begin in a stream: a header whose length is at most 1 MiB, then '{'.

A valid JSON body never holds a NUL byte, so inside one this pattern cannot match: a
server that lost the framing resynchronises on it."""

_short = reprlib.Repr()
_short.maxlevel, _short.maxlist, _short.maxdict = 2, 4, 4
_short.maxstring, _short.maxother, _short.maxlong = 40, 40, 24


def short_repr(value) -> str:
    """A bounded repr for messages and logs (deep, long or huge values are elided)."""
    try:
        return _short.repr(value)
    except RecursionError:  # pragma: no cover - reprlib bounds the depth itself
        return f"<{type(value).__name__}>"


def clip(text: str, limit: int = 200) -> str:
    """`text` cut to at most `limit` characters, marking the cut."""
    if len(text) <= limit:
        return text
    tail = f"... [{len(text)} chars]"
    return text[: max(0, limit - len(tail))] + tail


class ClientMessageType(str, enum.Enum):
    """The ``type`` of a message a bridge client sends (docs/bridge.md)."""

    TARGETS = "targets"
    """The client's target positions (and goal keys); no reply unless invalid."""
    POSITIONS = "positions"
    """One frame's bead positions; answered by exactly one `scan`, `idle` or `error`."""
    HEARTBEAT = "heartbeat"
    """Nothing to say: keeps a quiet client from timing out."""


class ServerMessageType(str, enum.Enum):
    """The ``type`` of the bridge's reply (docs/bridge.md)."""

    SCAN = "scan"
    """Sweep the path (or each segment in turn) for its duration, then blank."""
    IDLE = "idle"
    """No path is worth applying: keep the laser off this period."""
    ERROR = "error"
    """The message was invalid or no decision could be made; the connection stays open."""


@dataclass(frozen=True, eq=False)
class TargetsMessage:
    positions: np.ndarray | None  # (M, 2) µm; None: the goal keys alone give the goal
    goal: Goal | None = None  # placement, pairs, paths, stages, zones (tvflow.core)
    keys: dict = field(default_factory=dict)  # the goal keys as sent (JSON), {} without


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


def _bounded_int(text: str) -> int:
    digits = len(text.lstrip("-"))
    if digits > MAX_INT_DIGITS:
        raise ValueError(f"an integer of {digits} digits (at most {MAX_INT_DIGITS})")
    return int(text)


_STRING = re.compile(rb'"(?:[^"\\]|\\.)*"', re.DOTALL)
_DEPTH = np.zeros(256, dtype=np.int8)
_DEPTH[[ord("["), ord("{")]] = 1
_DEPTH[[ord("]"), ord("}")]] = -1


def nesting_depth(body: bytes) -> int:
    """Deepest bracket nesting of a JSON text, strings skipped (fast: C regex + numpy)."""
    bare = _STRING.sub(b"", body)
    if not bare:
        return 0
    steps = _DEPTH[np.frombuffer(bare, dtype=np.uint8)].astype(np.int32)
    return int(np.cumsum(steps).max(initial=0))


def decode_json(body: bytes) -> dict:
    """UTF-8 JSON object -> dict (NaN, Infinity, huge integers and deep nesting refused)."""
    try:
        text = body.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ProtocolError(f"message is not valid UTF-8: {exc}") from None
    depth = nesting_depth(body)
    if depth > MAX_NESTING:
        raise ProtocolError(f"message is nested {depth} deep (at most {MAX_NESTING})")
    try:
        obj = json.loads(text, parse_constant=_reject_constant, parse_int=_bounded_int)
    except (ValueError, RecursionError) as exc:
        raise ProtocolError(f"message is not valid JSON: {clip(str(exc), 160)}") from None
    if not isinstance(obj, dict):
        raise ProtocolError(f"message must be a JSON object, got {type(obj).__name__}")
    return obj


def _number(value, field: str, *, limit: float | None = None) -> float:
    """A finite number (not a boolean), within ±`limit` µm where given."""
    if limit is None:
        return finite_real(field, value, error=ProtocolError)
    return finite_real(field, value, lo=-limit, hi=limit, unit="µm", error=ProtocolError)


def _points(
    value,
    field: str,
    *,
    allow_empty: bool,
    max_points: int = MAX_POINT_COUNT,
    limit: float = COORDINATE_LIMIT_UM,
) -> np.ndarray:
    if not isinstance(value, list):
        raise ProtocolError(f"{field} must be a list of [x, y] pairs, got {type(value).__name__}")
    if not value and not allow_empty:
        raise ProtocolError(f"{field} must not be empty")
    if len(value) > max_points:
        raise ProtocolError(f"{field} has {len(value)} points (at most {max_points})")
    out = np.empty((len(value), 2))
    for i, p in enumerate(value):
        if not isinstance(p, list) or len(p) != 2:
            raise ProtocolError(f"{field}[{i}] must be an [x, y] pair, got {short_repr(p)}")
        out[i, 0] = _number(p[0], f"{field}[{i}][0]", limit=limit)
        out[i, 1] = _number(p[1], f"{field}[{i}][1]", limit=limit)
    return out


def parse_client_message(
    obj: dict,
    *,
    max_points: int = MAX_POINT_COUNT,
    coordinate_limit: float = COORDINATE_LIMIT_UM,
) -> TargetsMessage | PositionsMessage | HeartbeatMessage:
    """Validate one decoded client message.

    Args:
        obj: the decoded JSON object.
        max_points: most positions / targets accepted in one message.
        coordinate_limit: largest |x| or |y| accepted [µm].
    """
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
            f"unexpected message type {short_repr(obj['type'])} (expected {choices})"
        ) from None
    if kind is ClientMessageType.HEARTBEAT:
        return HeartbeatMessage()
    if kind is ClientMessageType.TARGETS:
        return _targets_message(obj, max_points=max_points, limit=coordinate_limit)
    if "positions" not in obj:
        raise ProtocolError(f"{kind.value} message has no 'positions'")
    if "frame" not in obj:
        raise ProtocolError("positions message has no 'frame'")
    frame = obj["frame"]
    frame = count("frame", frame, lo=-(2**63), hi=2**63 - 1, error=ProtocolError)  # 64 bits
    t = obj.get("time")
    time = None if t is None else _number(t, "time")
    positions = _points(
        obj["positions"],
        "positions",
        allow_empty=True,
        max_points=max_points,
        limit=coordinate_limit,
    )
    return PositionsMessage(frame, time, positions)


def _targets_message(obj: dict, *, max_points: int, limit: float) -> TargetsMessage:
    """A `targets` message: its positions and its goal keys, validated."""
    keys = {k: obj[k] for k in GOAL_MESSAGE_KEYS if k in obj}
    positions = None
    if "positions" in obj or not keys:
        if "positions" not in obj:
            raise ProtocolError("targets message has no 'positions'")
        positions = _points(
            obj["positions"], "positions", allow_empty=False, max_points=max_points, limit=limit
        )
    if not keys:
        return TargetsMessage(positions)
    assign = keys.get("assign", "hungarian")
    if assign not in ("hungarian", "fixed"):
        raise ProtocolError(f"assign must be 'hungarian' or 'fixed', got {short_repr(assign)}")
    try:
        goal = goal_from_message(keys, pattern=positions, stop_rms=TARGETS_STOP_RMS)
    except ValueError as exc:
        raise ProtocolError(clip(str(exc), 400)) from None
    return TargetsMessage(positions, goal, keys)


TARGETS_STOP_RMS = 0.5
"""[µm] A stage of a bridge goal counts as reached below this RMS unless it says."""


# -- server replies ------------------------------------------------------------------
def scan_reply(
    frame: int, centre, angle: float, length: float, duration: float, *, segments=None
) -> dict:
    """A `scan` reply. `segments`: the whole program, a list of {"centre", "angle",
    "length", "duration"}, applied in order; the top-level fields are its first segment
    (the whole program for one path). None = one segment, the top-level path."""
    reply = {
        "type": ServerMessageType.SCAN.value,
        "frame": int(frame),
        "centre": [float(centre[0]), float(centre[1])],
        "angle": float(angle),
        "length": float(length),
        "duration": float(duration),
    }
    if segments is None:
        segments = [{k: reply[k] for k in ("centre", "angle", "length", "duration")}]
    reply["segments"] = [
        {
            "centre": [float(s["centre"][0]), float(s["centre"][1])],
            "angle": float(s["angle"]),
            "length": float(s["length"]),
            "duration": float(s["duration"]),
        }
        for s in segments
    ]
    return reply


def idle_reply(frame: int, reason: str | None = None) -> dict:
    """`idle`; `reason` (optional key) says why a scan was withheld (budget, safe field)."""
    reply: dict = {"type": ServerMessageType.IDLE.value, "frame": int(frame)}
    if reason is not None:
        reply["reason"] = clip(str(reason), 300)
    return reply


def error_reply(message: str) -> dict:
    """`error` whose framed size is at most `MAX_ERROR_BYTES` (the message is cut to fit)."""
    text = clip(str(message), MAX_ERROR_BYTES)
    while True:
        reply = {"type": ServerMessageType.ERROR.value, "message": text}
        size = HEADER.size + len(json.dumps(reply, separators=(",", ":")).encode("utf-8"))
        if size <= MAX_ERROR_BYTES:
            return reply
        text = clip(text, max(24, len(text) - (size - MAX_ERROR_BYTES) - 16))
