"""Test doubles for the hardware tests: an analytic controller, a LabVIEW-like client, and
`driven`, a `BridgePlant` that the engine's `Runner` drives on a thread."""

from __future__ import annotations

import math
import socket
import struct
import threading
import time
from dataclasses import dataclass

import numpy as np
from tvflow.hardware import BridgePlant
from tvflow.hardware._protocol import read_message, send_message


@dataclass(frozen=True)
class FakeDecision:
    path: np.ndarray | None
    duration: float
    scan_count: int = 0
    decision_ms: float = 0.0


class FakeController:
    """Pushes the worst-placed particle towards its target (no assignment, no model).

    On the path the net flow runs against the scan direction, so the path is centred on
    the particle and points away from where it should go. Stops (path None) once every
    particle is within `tolerance` µm.
    """

    def __init__(self, *, duration: float = 0.5, tolerance: float = 0.5, delay: float = 0.0):
        self.duration = duration
        self.tolerance = tolerance
        self.delay = delay
        self.calls = 0

    def propose(self, positions, targets, *, assignment=None):
        self.calls += 1
        p = np.asarray(positions, dtype=float)
        t = np.asarray(targets, dtype=float)
        if p.shape != t.shape:
            raise ValueError(f"{len(p)} positions but {len(t)} targets")
        if self.delay:
            time.sleep(self.delay)
        err = t - p
        dist = np.linalg.norm(err, axis=1)
        if len(p) == 0 or dist.max() < self.tolerance:
            return FakeDecision(None, 0.0)
        i = int(np.argmax(dist))
        angle = math.atan2(-err[i, 1], -err[i, 0])
        return FakeDecision(
            np.array([p[i, 0], p[i, 1], angle]), self.duration, round(2000 * self.duration)
        )


class FakeLabVIEW:
    """A blocking TCP client speaking the bridge protocol, with a timeout on every read."""

    def __init__(self, address, *, timeout: float = 5.0):
        self.sock = socket.create_connection(address, timeout=timeout)
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)

    def send(self, message: dict) -> None:
        send_message(self.sock, message)

    def send_raw(self, data: bytes) -> None:
        self.sock.sendall(data)

    def send_body(self, body: bytes) -> None:
        self.sock.sendall(struct.pack(">I", len(body)) + body)

    def recv(self) -> dict | None:
        return read_message(self.sock)

    def ask(self, message: dict) -> dict | None:
        self.send(message)
        return self.recv()

    def close(self) -> None:
        self.sock.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def driven(controller, *, period: float = 1.0, **options) -> BridgePlant:
    """A `BridgePlant` (`options` are its own) that the one engine `Runner` drives with
    `controller` on a daemon thread, as `tvflow serve` does on its main thread, until the
    plant is closed (`BridgeServer.stop()` closes it). The `Runner` is `plant.runner`."""
    from tvflow.engine import MEASURED, Runner, RunParams

    plant = BridgePlant(period=period, **options)
    params = RunParams(max_steps=2**62, stop_rms=0.0, max_stalled_steps=0, decision_time=MEASURED)
    runner = Runner(plant, controller, None, params=params)
    plant.runner = runner  # type: ignore[attr-defined]
    threading.Thread(target=_run_quietly, args=(runner,), daemon=True).start()
    return plant


def _run_quietly(runner) -> None:
    try:
        runner.run()
    except Exception:  # a test's controller that raises: the test sees the replies
        pass


def ctrl_c_as_in_a_terminal() -> None:
    """`subprocess.Popen(preexec_fn=...)` for a child that a test stops with SIGINT: the
    default handler, as a terminal gives it. A shell starts background jobs (nohup, ``&``
    without job control) with SIGINT ignored, and their children inherit that, so that
    the test's Ctrl-C would otherwise never arrive."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_DFL)
