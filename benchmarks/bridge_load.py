"""Load test of the LabVIEW bridge: one authenticated client sends `positions` every 50 ms
while storms of clients connect at once; its round-trip latency against a quiet baseline.

    python benchmarks/bridge_load.py [--storm 200] [--frames 400] [--out FILE]

Prints a table and writes JSON (default benchmarks/results/bridge-load.json). The server
runs in its own process (as `tvflow serve` does), with a token, the default connection cap
(8) and an instant controller, so that the numbers are the bridge's, not a model's. Each
storm client connects, sends a token-less `positions` message and reads its answer.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import socket
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
TOKEN = "bench-token-0123456789"

SERVER = """
import sys
sys.path.insert(0, {tests!r})
from hardware_fakes import FakeController, driven
from tvflow.hardware import BridgeServer
srv = BridgeServer(driven(FakeController(), targets=[[0.0, 0.0], [10.0, 0.0]]),
                   token={token!r})
print(srv.address[1], flush=True)
srv.start()
sys.stdin.read()
srv.stop()
print(srv.clients_served, srv.refused, srv.errors, flush=True)
"""


def _frame(msg: dict) -> bytes:
    body = json.dumps(msg).encode()
    return struct.pack(">I", len(body)) + body


def _recv(sock: socket.socket) -> dict | None:
    def exact(n):
        buf = b""
        while len(buf) < n:
            chunk = sock.recv(n - len(buf))
            if not chunk:
                return None
            buf += chunk
        return buf

    h = exact(4)
    if h is None:
        return None
    body = exact(struct.unpack(">I", h)[0])
    return None if body is None else json.loads(body)


def _owner_run(port: int, frames: int, period: float) -> tuple[list[float], int]:
    """Round trips [ms] of `frames` positions messages sent every `period` s."""
    times, missing = [], 0
    with socket.create_connection(("127.0.0.1", port), timeout=10.0) as s:
        s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        s.sendall(_frame({"type": "heartbeat", "token": TOKEN}))
        t_next = time.perf_counter()
        for k in range(frames):
            t0 = time.perf_counter()
            s.sendall(_frame({"type": "positions", "frame": k, "positions": [[-5, 3], [14, -2]]}))
            reply = _recv(s)
            times.append((time.perf_counter() - t0) * 1e3)
            if reply is None or reply.get("frame") != k:
                missing += 1
            t_next += period
            time.sleep(max(0.0, t_next - time.perf_counter()))
    return times, missing


def _storm(port: int, clients: int, stop: threading.Event, answers: dict) -> None:
    """Waves of `clients` simultaneous connects until `stop`."""

    def one():
        kind = "no answer"
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=10.0) as s:
                s.sendall(_frame({"type": "positions", "frame": 1, "positions": [[0, 0]]}))
                reply = _recv(s)
                kind = "closed" if reply is None else reply["type"]
        except OSError as exc:
            kind = type(exc).__name__
        with lock:
            answers[kind] = answers.get(kind, 0) + 1

    lock = threading.Lock()
    while not stop.is_set():
        threads = [threading.Thread(target=one) for _ in range(clients)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(30)


def _stats(ms: list[float]) -> dict:
    a = np.asarray(ms)
    return {
        "median_ms": float(np.median(a)),
        "p99_ms": float(np.percentile(a, 99)),
        "max_ms": float(a.max()),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--storm", type=int, default=200, help="clients per wave")
    ap.add_argument("--frames", type=int, default=400, help="owner frames per phase")
    ap.add_argument("--period", type=float, default=0.05, help="owner period [s]")
    ap.add_argument("--out", default=str(HERE / "results" / "bridge-load.json"))
    args = ap.parse_args(argv)
    code = SERVER.format(tests=str(HERE.parent / "tests"), token=TOKEN)
    proc = subprocess.Popen(
        [sys.executable, "-c", code], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True
    )
    try:
        assert proc.stdout is not None
        port = int(proc.stdout.readline())
        quiet, quiet_missing = _owner_run(port, args.frames, args.period)
        stop = threading.Event()
        answers: dict[str, int] = {}
        storm = threading.Thread(target=_storm, args=(port, args.storm, stop, answers))
        storm.start()
        time.sleep(0.2)
        loaded, loaded_missing = _owner_run(port, args.frames, args.period)
        stop.set()
        storm.join(60)
        alive = proc.poll() is None
    finally:
        out, _ = proc.communicate("", timeout=60)
    served, refused, errors = (int(v) for v in out.split())
    result = {
        "machine": f"{platform.machine()} {os.cpu_count()} cores, {platform.python_version()}",
        "load_note": "shared with other jobs unless rerun on a quiet machine",
        "storm_clients_per_wave": args.storm,
        "owner_period_s": args.period,
        "frames_per_phase": args.frames,
        "baseline": {**_stats(quiet), "missing_replies": quiet_missing},
        "under_storm": {**_stats(loaded), "missing_replies": loaded_missing},
        "storm_answers": answers,
        "server": {"alive": alive, "clients_served": served, "refused": refused, "errors": errors},
    }
    print(f"{'phase':<14}{'median ms':>11}{'p99 ms':>9}{'max ms':>9}{'missing':>9}")
    for name in ("baseline", "under_storm"):
        r = result[name]
        print(
            f"{name:<14}{r['median_ms']:>11.3f}{r['p99_ms']:>9.3f}{r['max_ms']:>9.2f}"
            f"{r['missing_replies']:>9d}"
        )
    print(f"storm clients' answers: {answers}; server alive: {alive}, refused {refused}")
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.out}")
    return 0 if alive and not loaded_missing else 1


if __name__ == "__main__":
    sys.exit(main())
