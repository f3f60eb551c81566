"""The LabVIEW TCP bridge: tvflow serves decisions; LabVIEW keeps camera and AOD.

`BridgeServer` accepts clients (one thread each, at most `max_connections` at once) on
127.0.0.1 by default, reads framed messages (`_protocol`), and answers every `positions`
message with one reply from a `BridgePlant`, which the engine's `Runner` drives like any
plant (`_bridge_plant.py`). No peer can hang, crash or steer it:

- every input is bounded (coordinates within ±5 mm, at most `max_points` points, 1 MiB per
  message, 32 levels of nesting, 20-digit integers) and every decision runs against a time
  budget (the client thread waits at most that long for the `Runner`), so no message can
  hold the server;
- each message has a total deadline (`message_timeout`, header to last byte); a client
  that misses it gets an `error` and is closed;
- a malformed message gets an `error` of at most 1 KiB and the connection goes on; after
  a lost framing (an oversized or desynchronised header) the server resynchronises on the
  next plausible frame start (`FRAME_START`);
- over the connection cap, the longest-waiting connection that has sent no complete
  message yet (else the newcomer) gets an `error` and is closed; running out of file
  descriptors refuses connections, it never stops the server;
- binding anything but loopback requires a shared token, carried by the first message of
  each connection (`"token"`) and compared in constant time;
- one client owns the targets: the first authenticated one, until it disconnects, then
  for `owner_grace` s only a client from the same host may take over. Others get `error`
  for `targets` and `positions`;
- no reply names a path outside the safe field (`SafeField`): such a decision is answered
  `idle` with a reason.
"""

from __future__ import annotations

import errno
import logging
import os
import socket
import threading
import time

from ._bridge_access import Client, check_host, check_token, token_matches
from ._bridge_io import Closer, FrameReader, PeerClosed
from ._bridge_plant import BridgePlant
from ._errors import HardwareValueError, ProtocolError
from ._protocol import (
    FRAME_START,
    HEADER,
    MAX_MESSAGE_BYTES,
    HeartbeatMessage,
    PositionsMessage,
    TargetsMessage,
    clip,
    decode_json,
    encode,
    error_reply,
    parse_client_message,
)
from ._validate import at_least, count, positive

log = logging.getLogger("tvflow.hardware.bridge")

LOG_LIMIT = 200
"""Longest text of any client-derived value in a log line [characters]."""

LOG_RATE = 20
"""Most `error` replies logged per second; the rest are counted in the next line."""

DEFAULT_MAX_CONNECTIONS = 8
"""Concurrent connections a server accepts unless told otherwise."""

DEFAULT_BACKLOG = 512
"""Listen backlog: a storm of hundreds of simultaneous connects waits in the kernel."""


class BridgeServer:
    """TCP server for the LabVIEW protocol.

    Args:
        plant: the `BridgePlant` that answers positions (a `Runner` drives it); `stop()`
            closes it.
        host: interface to bind; 127.0.0.1 (loopback only) unless widened on purpose,
            which needs `token`. An empty host is refused.
        port: TCP port, 0..65535; 0 picks a free one (see `address`).
        token: shared secret the first message of each connection must carry as
            `"token"`; required for a non-loopback host.
        client_timeout: a silent client is dropped after this long [s] (heartbeats keep
            it alive); None waits forever.
        message_timeout: total deadline of one message, from its first byte to its last,
            and of sending one reply [s].
        resync_timeout: after a lost framing, a stream quiet this long [s] counts as
            resynchronised.
        max_connections: most connections served at once.
        backlog: listen backlog (connections waiting for `accept`).
        owner_grace: after the owner disconnects, only its host may take the targets over
            for this long [s].
    """

    def __init__(
        self,
        plant: BridgePlant,
        *,
        host: str = "127.0.0.1",
        port: int = 0,
        token: str | None = None,
        client_timeout: float | None = 60.0,
        message_timeout: float = 5.0,
        resync_timeout: float = 0.5,
        max_connections: int = DEFAULT_MAX_CONNECTIONS,
        backlog: int = DEFAULT_BACKLOG,
        owner_grace: float = 10.0,
    ) -> None:
        self.plant = plant
        self.token = check_token(token)
        host = check_host(host, token=self.token)
        port = count(port, "port", maximum=65535)
        self.client_timeout = (
            None if client_timeout is None else positive(client_timeout, "client_timeout")
        )
        self.message_timeout = positive(message_timeout, "message_timeout")
        self.resync_timeout = positive(resync_timeout, "resync_timeout")
        self.max_connections = count(max_connections, "max_connections", minimum=1)
        self.owner_grace = at_least(owner_grace, "owner_grace", 0.0, unit="s")
        backlog = count(backlog, "backlog", minimum=1)
        try:
            self._sock = socket.create_server((host, port), backlog=backlog)
        except OSError as exc:
            raise HardwareValueError(
                f"cannot listen on {host}:{port}: {exc.strerror or exc}"
            ) from None
        self._sock.settimeout(0.1)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._clients: dict[Client, threading.Thread] = {}
        self._lock = threading.Lock()
        self._owner: Client | None = None
        self._owner_host: str | None = None
        self._grace_until = 0.0
        self._closer = Closer()
        self._reserve_fd: int | None = self._open_reserve()
        self._last_fd_warning = 0.0
        self._log_window = 0.0
        self._logged = 0
        self._suppressed = 0
        self.clients_served = 0
        self.refused = 0
        self.messages = 0
        self.errors = 0

    @property
    def address(self) -> tuple[str, int]:
        """(host, port) actually bound."""
        host, port = self._sock.getsockname()[:2]
        return host, port

    @property
    def owner(self) -> str | None:
        """The owning client's "host:port", or None."""
        with self._lock:
            return None if self._owner is None else self._owner.name

    @property
    def connections(self) -> int:
        """Connections being served now."""
        with self._lock:
            return sum(not c.evicted for c in self._clients)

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
                except OSError as exc:
                    if self._stop.is_set():
                        break
                    self._accept_failed(exc)
                    continue
                self._admit(conn, peer)
        finally:
            self._close_all()

    def stop(self, timeout: float = 5.0) -> None:
        """Stop accepting, close every connection and the plant, and join the threads."""
        self._stop.set()
        self.plant.close()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout)
        self._close_all()
        with self._lock:
            threads = list(self._clients.values())
        for t in threads:
            t.join(timeout)
        self._closer.close()
        if self._reserve_fd is not None:
            os.close(self._reserve_fd)
            self._reserve_fd = None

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
            clients = list(self._clients)
        for c in clients:
            try:
                c.conn.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass

    # -- admission -------------------------------------------------------------------
    @staticmethod
    def _open_reserve() -> int | None:
        try:
            return os.open(os.devnull, os.O_RDONLY)
        except OSError:
            return None

    def _accept_failed(self, exc: OSError) -> None:
        """accept() failed: out of descriptors (refuse one politely) or a transient error."""
        if exc.errno not in (errno.EMFILE, errno.ENFILE, errno.ENOBUFS, errno.ENOMEM):
            log.info("accept failed: %s", exc)
            time.sleep(0.01)
            return
        now = time.monotonic()
        if now - self._last_fd_warning > 5.0:
            log.warning("out of file descriptors (%s): refusing connections", exc.strerror)
            self._last_fd_warning = now
        if self._reserve_fd is not None:
            os.close(self._reserve_fd)  # one descriptor to accept and refuse with
            self._reserve_fd = None
            try:
                conn, _ = self._sock.accept()
            except OSError:
                conn = None
            if conn is not None:
                self.refused += 1
                try:
                    conn.setblocking(False)
                    conn.send(encode(error_reply("server out of file descriptors: try later")))
                except OSError:
                    pass
                conn.close()
            self._reserve_fd = self._open_reserve()
            if conn is not None:
                return
        time.sleep(0.02)

    def _admit(self, conn: socket.socket, peer) -> None:
        client = Client(conn, peer)
        evict: Client | None = None
        refuse = False
        with self._lock:
            live = [c for c in self._clients if not c.evicted]
            if len(live) >= self.max_connections:
                self.refused += 1
                waiting = [c for c in live if c.pending and c is not self._owner]
                if waiting:
                    evict = min(waiting, key=lambda c: c.since)
                    evict.evicted = True
                else:
                    refuse = True
        limit = f"the server's limit of {self.max_connections} connections"
        if refuse:
            log.info("connection from %s:%d refused: %s", peer[0], peer[1], limit)
            self._closer.refuse(conn, encode(error_reply(f"connection refused: {limit}")))
            return
        if evict is not None:
            log.info("connection %s closed to make room (no message yet)", evict.name)
            try:
                self._send(
                    evict, error_reply(f"connection closed: {limit}, and this one sent no message")
                )
            except OSError:
                pass
            try:
                evict.conn.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
        t = threading.Thread(
            target=self._serve_client, args=(client,), name=f"tvflow-bridge-{peer[1]}", daemon=True
        )
        with self._lock:
            self._clients[client] = t
            self.clients_served += 1
        t.start()

    # -- ownership -------------------------------------------------------------------
    def _claim(self, client: Client) -> bool:
        """Whether `client` owns the targets (taking them when they are free)."""
        with self._lock:
            if self._owner is client:
                return True
            if self._owner is not None:
                return False
            if time.monotonic() < self._grace_until and client.host != self._owner_host:
                return False
            self._owner, self._owner_host = client, client.host
            log.info("client %s owns the targets", client.name)
            return True

    def _release(self, client: Client) -> None:
        with self._lock:
            if self._owner is client:
                self._owner = None
                self._grace_until = time.monotonic() + self.owner_grace

    # -- one client ------------------------------------------------------------------
    def _serve_client(self, client: Client) -> None:
        log.info("client %s connected", client.name)
        reader = FrameReader(client.conn)
        try:
            with client.conn:
                client.conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                while not self._stop.is_set() and not client.evicted:
                    if not self._serve_one(client, reader):
                        break
        except (OSError, PeerClosed, ProtocolError) as exc:
            log.info(
                "client %s dropped: %s",
                client.name,
                clip(str(exc) or type(exc).__name__, LOG_LIMIT),
            )
        finally:
            self._release(client)
            with self._lock:
                self._clients.pop(client, None)
            log.info("client %s disconnected", client.name)

    def _serve_one(self, client: Client, reader: FrameReader) -> bool:
        """Read one message and answer it; False when the connection should end."""
        try:
            reader.wait_for_data(self.client_timeout)
        except TimeoutError:
            log.info("client %s silent for %s s: closing", client.name, self.client_timeout)
            return False
        except PeerClosed:
            return False
        deadline = time.monotonic() + self.message_timeout
        try:
            (length,) = HEADER.unpack(reader.read(HEADER.size, deadline))
            with self._lock:
                self.messages += 1
            if length > MAX_MESSAGE_BYTES:
                self._reply(
                    client,
                    error_reply(
                        f"message of {length} bytes refused: the limit is "
                        f"{MAX_MESSAGE_BYTES} bytes (1 MiB)"
                    ),
                )
                return self._resync(client, reader)
            body = reader.read(length, deadline) if length else b""
        except TimeoutError:
            self._reply(
                client,
                error_reply(
                    f"incomplete message: not received within {self.message_timeout:g} s "
                    "(the deadline of a whole message): closing"
                ),
            )
            return False
        except PeerClosed:
            return False
        with self._lock:
            if client.evicted:
                return False
            client.pending = False
        reply, keep = self._handle(client, body, reader)
        if reply is not None:
            self._reply(client, reply)
        return keep

    def _resync(self, client: Client, reader: FrameReader) -> bool:
        try:
            return reader.hunt(time.monotonic() + self.message_timeout, self.resync_timeout)
        except TimeoutError:
            self._reply(client, error_reply("framing lost and not regained in time: closing"))
            return False
        except PeerClosed:
            return False

    def _handle(self, client: Client, body: bytes, reader: FrameReader) -> tuple[dict | None, bool]:
        """(reply or None, keep the connection)."""
        try:
            obj = decode_json(body)
        except ProtocolError as exc:
            m = FRAME_START.search(body, 1)
            if m is not None:  # the header undercounted: the next frame starts inside
                reader.unread(body[m.start() :])
                return error_reply(f"{exc} (framing lost: resynchronised on the next frame)"), True
            return error_reply(str(exc)), True
        if not client.authenticated:
            if self.token is not None and not token_matches(obj.get("token"), self.token):
                log.warning("client %s: authentication failed", client.name)
                return error_reply(
                    "authentication failed: the first message must carry the server's token"
                ), False
            client.authenticated = True
            self._claim(client)
        try:
            msg = parse_client_message(obj, max_points=self.plant.max_points)
        except ProtocolError as exc:
            return error_reply(str(exc)), True
        if isinstance(msg, HeartbeatMessage):
            return None, True
        if not self._claim(client):
            return error_reply(
                f"the targets belong to another client: this connection may not send "
                f"{'targets' if isinstance(msg, TargetsMessage) else 'positions'}"
            ), True
        if isinstance(msg, TargetsMessage):
            try:
                self.plant.set_targets(msg.positions, msg.goal, msg.keys)
            except HardwareValueError as exc:
                return error_reply(str(exc)), True
            return None, True
        assert isinstance(msg, PositionsMessage)
        return self.plant.reply_to(msg.frame, msg.positions), True

    def _send(self, client: Client, reply: dict) -> None:
        """Send one reply within `message_timeout` (OSError if the peer does not take it)."""
        data = encode(reply)
        with client.send_lock:
            client.conn.settimeout(self.message_timeout)
            client.conn.sendall(data)

    def _reply(self, client: Client, reply: dict) -> None:
        if reply["type"] == "error":
            with self._lock:
                self.errors += 1
                now = time.monotonic()
                if now - self._log_window >= 1.0:
                    self._log_window, self._logged = now, 0
                self._logged += 1
                loud = self._logged <= LOG_RATE
                suppressed = 0
                if loud:
                    suppressed, self._suppressed = self._suppressed, 0
                else:
                    self._suppressed += 1
            if loud:
                more = f" ({suppressed} more error replies not logged)" if suppressed else ""
                text = clip(reply["message"], LOG_LIMIT)
                log.warning("error reply to %s: %s%s", client.name, text, more)
        self._send(client, reply)
