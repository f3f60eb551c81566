"""The LabVIEW TCP bridge: tvflow serves decisions; LabVIEW keeps camera and AOD.

`BridgeServer` accepts clients (one thread each) on 127.0.0.1 by default, reads framed
messages (`_protocol`), and answers every `positions` message with one reply from a
`DecisionService`. Bad input never stops it: a malformed, oversized, wrong-typed or
unexpected message gets an `error` reply and the connection goes on; a client that
drops or stalls mid-message is closed and the server waits for the next.

After an oversized header the server replies with an error and resynchronises: if the
next bytes already look like a new frame (a small length, then '{'), it reads on from
there; otherwise it discards the announced body, stopping early if the stream goes quiet.
"""

from __future__ import annotations

import logging
import math
import socket
import threading
import time
from typing import Protocol

import numpy as np
from tvflow._validate import finite_real
from tvflow._validate import points as _points

from ._errors import HardwareValueError, ProtocolError
from ._protocol import (
    HEADER,
    MAX_MESSAGE_BYTES,
    HeartbeatMessage,
    PositionsMessage,
    TargetsMessage,
    decode_json,
    encode,
    error_reply,
    idle_reply,
    parse_client_message,
    recv_exact,
    scan_reply,
)
from ._validate import points

log = logging.getLogger("tvflow.hardware.bridge")


class Proposer(Protocol):
    """Anything with `propose(positions (N, 2), targets (M, 2))` returning an object with
    `.path` ((3,) [cx µm, cy µm, θ rad] or None for no scan) and `.duration` [s]."""

    def propose(self, positions, targets): ...


class DecisionService:
    """Targets plus a controller; turns reported positions into a reply. Thread-safe.

    Args:
        controller: a `Proposer` (e.g. a `tvflow.engine` controller).
        targets: initial targets [µm] (M, 2), or None until a `targets` message.
        scan_length: the path length put in `scan` replies [µm] (the controller's 2l).
        default_duration: used when a decision has no duration [s].
    """

    def __init__(
        self,
        controller: Proposer,
        *,
        targets=None,
        scan_length: float = 15.54,
        default_duration: float = 1.67,
    ) -> None:
        if not callable(getattr(controller, "propose", None)):
            raise HardwareValueError(
                f"controller must have propose(positions, targets), got {type(controller).__name__}"
            )
        self.controller = controller
        self.targets = None if targets is None else points(targets, "targets")
        self.scan_length = float(scan_length)
        self.default_duration = float(default_duration)
        self._lock = threading.Lock()
        self.decision_ms: list[float] = []
        """Wall time of every decision [ms], in order."""

    def warm_up(self) -> None:
        """One throw-away decision (kernel compilation, flow tables), so that the first
        real frame is answered at full speed. Errors are ignored; needs targets."""
        with self._lock:
            if self.targets is None:
                return
            near = self.targets + 1.0  # 1 µm off every target: something to decide
            try:
                self.controller.propose(near, self.targets)
            except Exception as exc:  # a warm-up must never stop the server
                log.info("warm-up decision failed: %s", exc)

    def set_targets(self, targets: np.ndarray) -> None:
        with self._lock:
            self.targets = points(targets, "targets")

    def decide(self, frame: int, positions: np.ndarray) -> dict:
        """The reply to one `positions` message (scan, idle or error)."""
        with self._lock:
            if self.targets is None:
                return error_reply("no targets yet: send a 'targets' message first")
            t0 = time.perf_counter()
            try:
                decision = self.controller.propose(positions, self.targets)
            except (ValueError, HardwareValueError) as exc:
                return error_reply(f"cannot decide on frame {frame}: {exc}")
            finally:
                self.decision_ms.append((time.perf_counter() - t0) * 1e3)
        path = getattr(decision, "path", None)
        if path is None:
            return idle_reply(frame)
        duration = getattr(decision, "duration", None) or self.default_duration
        try:
            cx, cy, angle = (float(v) for v in _points("path", path, shape=(3,), max_abs=None))
            duration = finite_real("duration", duration, lo=0, lo_open=True, unit="s")
        except ValueError as exc:
            return error_reply(f"controller returned an invalid path: {exc}")
        return scan_reply(frame, (cx, cy), angle % (2 * math.pi), self.scan_length, duration)


class BridgeServer:
    """TCP server for the LabVIEW protocol.

    Args:
        service: the `DecisionService` that answers positions.
        host: interface to bind; 127.0.0.1 (loopback only) unless widened on purpose.
        port: TCP port; 0 picks a free one (see `address`).
        client_timeout: a silent client is dropped after this long [s] (heartbeats keep
            it alive); None waits forever.
        message_timeout: longest wait for the rest of a message once its header came [s].
        resync_timeout: after an oversized header, how long the stream may stay quiet
            before discarding stops [s].
    """

    def __init__(
        self,
        service: DecisionService,
        *,
        host: str = "127.0.0.1",
        port: int = 0,
        client_timeout: float | None = 60.0,
        message_timeout: float = 5.0,
        resync_timeout: float = 0.5,
    ) -> None:
        self.service = service
        self.client_timeout = client_timeout
        self.message_timeout = message_timeout
        self.resync_timeout = resync_timeout
        self._sock = socket.create_server((host, int(port)), backlog=8)
        self._sock.settimeout(0.1)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._clients: set[threading.Thread] = set()
        self._conns: set[socket.socket] = set()
        self._lock = threading.Lock()
        self.clients_served = 0
        self.messages = 0
        self.errors = 0

    @property
    def address(self) -> tuple[str, int]:
        """(host, port) actually bound."""
        host, port = self._sock.getsockname()[:2]
        return host, port

    # -- life cycle ------------------------------------------------------------------
    def start(self) -> BridgeServer:
        """Serve in a background thread."""
        if self._thread is None:
            self._thread = threading.Thread(
                target=self.serve_forever, name="tvflow-bridge", daemon=True
            )
            self._thread.start()
        return self

    def serve_forever(self) -> None:
        """Accept clients until `stop()` (or Ctrl-C in the calling thread)."""
        log.info("bridge listening on %s:%d", *self.address)
        try:
            while not self._stop.is_set():
                try:
                    conn, peer = self._sock.accept()
                except TimeoutError:
                    continue
                except OSError:
                    if self._stop.is_set():
                        break
                    raise
                t = threading.Thread(
                    target=self._serve_client,
                    args=(conn, peer),
                    name=f"tvflow-bridge-{peer[1]}",
                    daemon=True,
                )
                with self._lock:
                    self._clients.add(t)
                    self._conns.add(conn)
                t.start()
        finally:
            self._close_all()

    def stop(self, timeout: float = 5.0) -> None:
        """Stop accepting, close every connection, and join the threads."""
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout)
        self._close_all()
        with self._lock:
            clients = list(self._clients)
        for t in clients:
            t.join(timeout)

    def __enter__(self) -> BridgeServer:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def _close_all(self) -> None:
        try:
            self._sock.close()
        except OSError:
            pass
        with self._lock:
            conns = list(self._conns)
        for c in conns:
            try:
                c.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass

    # -- one client ------------------------------------------------------------------
    def _serve_client(self, conn: socket.socket, peer) -> None:
        log.info("client %s:%d connected", *peer[:2])
        with self._lock:
            self.clients_served += 1
        try:
            with conn:
                conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                while not self._stop.is_set():
                    if not self._serve_one(conn):
                        break
        except (OSError, ProtocolError) as exc:
            log.info("client %s:%d dropped: %s", peer[0], peer[1], exc)
        finally:
            with self._lock:
                self._conns.discard(conn)
                self._clients.discard(threading.current_thread())
            log.info("client %s:%d disconnected", *peer[:2])

    def _serve_one(self, conn: socket.socket) -> bool:
        """Read one message and answer it; False when the client is gone."""
        conn.settimeout(self.client_timeout)
        try:
            header = recv_exact(conn, HEADER.size)
        except TimeoutError:
            log.info("client silent for %s s: closing", self.client_timeout)
            return False
        if header is None:
            return False
        (length,) = HEADER.unpack(header)
        self.messages += 1
        if length > MAX_MESSAGE_BYTES:
            self._reply(
                conn,
                error_reply(
                    f"message of {length} bytes refused: the limit is "
                    f"{MAX_MESSAGE_BYTES} bytes (1 MiB)"
                ),
            )
            self._resync(conn, length)
            return True
        conn.settimeout(self.message_timeout)
        try:
            body = recv_exact(conn, length) if length else b""
        except TimeoutError:
            self._reply(
                conn,
                error_reply(
                    f"incomplete message: {length} bytes announced, not received in "
                    f"{self.message_timeout:g} s"
                ),
            )
            return False
        if body is None:
            return False
        reply = self._handle(body)
        if reply is not None:
            self._reply(conn, reply)
        return True

    def _handle(self, body: bytes) -> dict | None:
        try:
            msg = parse_client_message(decode_json(body))
        except ProtocolError as exc:
            return error_reply(str(exc))
        if isinstance(msg, HeartbeatMessage):
            return None
        if isinstance(msg, TargetsMessage):
            self.service.set_targets(msg.positions)
            return None
        assert isinstance(msg, PositionsMessage)
        return self.service.decide(msg.frame, msg.positions)

    def _reply(self, conn: socket.socket, reply: dict) -> None:
        if reply["type"] == "error":
            self.errors += 1
            log.warning("error reply: %s", reply["message"])
        conn.settimeout(self.message_timeout)
        conn.sendall(encode(reply))

    def _resync(self, conn: socket.socket, announced: int) -> None:
        """After an oversized header: skip its body unless a new frame starts right away."""
        conn.settimeout(self.resync_timeout)
        deadline = time.monotonic() + self.resync_timeout
        head = b""
        try:
            while len(head) < HEADER.size + 1 and time.monotonic() < deadline:
                head = conn.recv(HEADER.size + 1, socket.MSG_PEEK)
                if not head:
                    return
                if len(head) < HEADER.size + 1:
                    time.sleep(0.005)
        except TimeoutError:
            return  # nothing followed: the client sent only the header
        if len(head) >= HEADER.size + 1:
            (n,) = HEADER.unpack(head[: HEADER.size])
            if n <= MAX_MESSAGE_BYTES and head[HEADER.size : HEADER.size + 1] in b"{ \t\r\n":
                return  # a new message begins here
        left = announced
        try:
            while left > 0:
                chunk = conn.recv(min(left, 1 << 16))
                if not chunk:
                    return
                left -= len(chunk)
        except TimeoutError:
            log.info(
                "stream quiet after %d of %d oversized bytes: resynchronised",
                announced - left,
                announced,
            )
