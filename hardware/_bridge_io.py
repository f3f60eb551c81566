"""The bridge's plumbing: deadline-bound framed reads, polite closes, time-bounded calls.

- `FrameReader` reads frames from one socket against a *total* deadline per message (not
  per read), and resynchronises on `FRAME_START` after the framing is lost.
- `Closer` sends a refused connection its `error`, half-closes it and lets the peer read
  the reply before the socket is closed (a bounded number at a time).
"""

from __future__ import annotations

import logging
import selectors
import socket
import threading
import time

from ._protocol import FRAME_START, HEADER

log = logging.getLogger("tvflow.hardware.bridge")


class PeerClosed(Exception):
    """The peer closed the connection (cleanly, or part way through a message)."""


class FrameReader:
    """Buffered reads of one connection; every wait is bounded by a deadline."""

    def __init__(self, sock: socket.socket) -> None:
        self.sock = sock
        self.buf = bytearray()

    def _fill(self, deadline: float | None) -> None:
        if deadline is None:
            self.sock.settimeout(None)
        else:
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError
            self.sock.settimeout(left)
        chunk = self.sock.recv(1 << 16)
        if not chunk:
            raise PeerClosed
        self.buf += chunk

    def wait_for_data(self, timeout: float | None) -> None:
        """Until at least one byte is buffered: TimeoutError after `timeout` [s] (None:
        forever), PeerClosed at EOF."""
        if not self.buf:
            self._fill(None if timeout is None else time.monotonic() + timeout)

    def read(self, n: int, deadline: float) -> bytes:
        """Exactly n bytes by `deadline` (monotonic s): TimeoutError, PeerClosed."""
        while len(self.buf) < n:
            self._fill(deadline)
        out = bytes(self.buf[:n])
        del self.buf[:n]
        return out

    def unread(self, data: bytes) -> None:
        self.buf[:0] = data

    def hunt(self, deadline: float, quiet: float) -> bool:
        """Discard bytes until a plausible frame start (`FRAME_START`) heads the buffer.

        Returns True when one does, or when the stream stayed quiet for `quiet` s (the
        buffer is then dropped and the next byte read as a header). TimeoutError at
        `deadline`, PeerClosed at EOF.
        """
        while True:
            m = FRAME_START.search(self.buf)
            if m is not None:
                del self.buf[: m.start()]
                return True
            keep = HEADER.size  # a frame start may straddle the next chunk
            if len(self.buf) > keep:
                del self.buf[: len(self.buf) - keep]
            try:
                self._fill(min(deadline, time.monotonic() + quiet))
            except TimeoutError:
                if time.monotonic() >= deadline:
                    raise
                self.buf.clear()
                return True


class Closer:
    """Closes refused connections politely: reply, half-close, drain, close.

    At most `capacity` sockets wait at a time (each for at most `linger` s); beyond that
    the oldest is closed at once, so refusing a storm never exhausts descriptors.
    """

    def __init__(self, *, linger: float = 1.0, capacity: int = 64) -> None:
        self.linger = linger
        self.capacity = capacity
        self._sel = selectors.DefaultSelector()
        self._deadlines: dict[socket.socket, float] = {}
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="tvflow-bridge-closer", daemon=True)
        self._thread.start()

    def refuse(self, conn: socket.socket, frame: bytes) -> None:
        """Send `frame` (small) without blocking, half-close, and close after the peer."""
        try:
            conn.setblocking(False)
            conn.send(frame)
            conn.shutdown(socket.SHUT_WR)
        except OSError:
            _close(conn)
            return
        with self._lock:
            if self._stop.is_set():
                _close(conn)
                return
            while len(self._deadlines) >= self.capacity:
                oldest = next(iter(self._deadlines))
                self._drop(oldest)
            self._deadlines[conn] = time.monotonic() + self.linger
            self._sel.register(conn, selectors.EVENT_READ)
        self._wake.set()

    def _drop(self, conn: socket.socket) -> None:
        self._deadlines.pop(conn, None)
        try:
            self._sel.unregister(conn)
        except (KeyError, ValueError, OSError):
            pass
        _close(conn)

    def _loop(self) -> None:
        while not self._stop.is_set():
            with self._lock:
                empty = not self._deadlines
            if empty:
                self._wake.wait(0.5)
                self._wake.clear()
                continue
            try:
                events = self._sel.select(timeout=0.05)
            except (OSError, ValueError):
                events = []
            with self._lock:
                for key, _ in events:
                    conn = key.fileobj
                    assert isinstance(conn, socket.socket)
                    try:
                        data = conn.recv(1 << 16)
                    except BlockingIOError:
                        continue
                    except OSError:
                        data = b""
                    if not data:
                        self._drop(conn)
                now = time.monotonic()
                for conn in [c for c, t in self._deadlines.items() if t <= now]:
                    self._drop(conn)

    def close(self) -> None:
        self._stop.set()
        self._wake.set()
        self._thread.join(2.0)
        with self._lock:
            for conn in list(self._deadlines):
                self._drop(conn)
        self._sel.close()


def _close(conn: socket.socket) -> None:
    try:
        conn.close()
    except OSError:
        pass
