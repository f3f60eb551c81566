"""`tvflow serve` with online calibration (its default): the reply time of every frame,
for a client whose beads do not move as predicted (issue 18, item 2).

The server runs as a new user starts it (`python -m tvflow serve --scenario FILE`, its
own process), with the issue's best-of-batch settings (batch 4096, max_candidates 20000,
v = 4, T = 1.67 s; `--period`, `--batch` to change) and `[model] calibrate` left at
serve's default, "online". One client sends a frame every period: 9 beads on a 10 µm
grid that barely move whatever is scanned (stuck, jittering by `--jitter` µm), so the
velocity estimate runs away and new step maps are asked for every few frames. They are
built in the background; the bar is that every frame gets `scan` or `idle` within the
period (`--calibrate off` gives the baseline on the same machine). The first frame
after "listening" is reported apart (it must be as fast as the
rest: every map was built before listening).

    python benchmarks/serve_calibration.py [--frames 40] [--json OUT]

Timings depend on the machine and its load (the JSON keeps the 1-minute load average).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import socket
import struct
import subprocess
import sys
import tempfile
import time

import numpy as np

SCENARIO = """
seed = 1
[flow]
velocity_factor = 4.0
[step]
duration = {period}
[controller]
method = "best-of-batch"
max_candidates = {cap}
batch = {batch}
window = [-60.0, -60.0, 60.0, 60.0]
[targets]
grid = {{ rows = 3, cols = 3, spacing = 10.0, centre = [0.0, 0.0] }}
[model]
calibrate = "{calibrate}"
"""


def _send(sock: socket.socket, msg: dict) -> None:
    body = json.dumps(msg).encode()
    sock.sendall(struct.pack(">I", len(body)) + body)


def _recv(sock: socket.socket) -> dict:
    def exact(n: int) -> bytes:
        buf = b""
        while len(buf) < n:
            chunk = sock.recv(n - len(buf))
            if not chunk:
                raise ConnectionError("the server closed the connection")
            buf += chunk
        return buf

    (size,) = struct.unpack(">I", exact(4))
    return json.loads(exact(size))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--period", type=float, default=1.67)
    ap.add_argument("--batch", type=int, default=4096)
    ap.add_argument("--cap", type=int, default=20000)
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--jitter", type=float, default=0.3)
    ap.add_argument(
        "--calibrate", default="online", choices=("online", "off"), help="off: the baseline"
    )
    ap.add_argument(
        "--no-rerun", action="store_true", help="serve without its default rerun recording"
    )
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    folder = tempfile.mkdtemp(prefix="tvflow-serve-bench-")
    cfg = os.path.join(folder, "serve.toml")
    with open(cfg, "w", encoding="utf-8") as fh:
        fh.write(
            SCENARIO.format(
                period=args.period, batch=args.batch, cap=args.cap, calibrate=args.calibrate
            )
        )
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    cmd = [sys.executable, "-m", "tvflow", "serve", "--port", "0", "--scenario", cfg]
    cmd += ["--json", os.path.join(folder, "summary.json")]
    if args.no_rerun:
        cmd.append("--no-rerun")
    load_before = os.getloadavg()[0]
    t_start = time.perf_counter()
    with subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True, env=env, cwd=folder) as proc:
        assert proc.stdout is not None
        line = ""
        while "listening on" not in line:
            line = proc.stdout.readline()
            if not line and proc.poll() is not None:
                raise SystemExit("serve exited before listening")
        ready_s = time.perf_counter() - t_start
        host, port = line.split("listening on ")[1].split()[0].rsplit(":", 1)
        rng = np.random.default_rng(0)
        side = np.arange(3) * 10.0 - 10.0
        beads = np.array([[x + 3.0, y - 2.0] for y in side for x in side])
        times, kinds = [], []
        with socket.create_connection((host, int(port)), timeout=60) as sock:
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            tick = time.perf_counter()
            for k in range(args.frames):
                pts = beads + rng.normal(0.0, args.jitter, beads.shape)
                t0 = time.perf_counter()
                _send(sock, {"type": "positions", "frame": k, "positions": pts.tolist()})
                reply = _recv(sock)
                times.append(time.perf_counter() - t0)
                kinds.append(reply["type"])
                print(f"frame {k:3d}: {reply['type']:5s} {1e3 * times[-1]:8.1f} ms", flush=True)
                tick += args.period
                time.sleep(max(0.0, tick - time.perf_counter()))
        # SIGTERM, not SIGINT: a shell starts background jobs with SIGINT ignored, and
        # serve writes its summary on either.
        proc.send_signal(15)
        proc.wait(60)
    with open(os.path.join(folder, "summary.json"), encoding="utf-8") as fh:
        summary = json.load(fh)
    ms = 1e3 * np.array(times)
    within = int(np.sum(np.array(times) <= args.period))
    answered = sum(k in ("scan", "idle") for k in kinds)
    out = {
        "period_s": args.period,
        "calibrate": args.calibrate,
        "rerun": not args.no_rerun,
        "batch": args.batch,
        "frames": args.frames,
        "answered_scan_or_idle": answered,
        "within_period": within,
        "first_frame_ms": float(ms[0]),
        "median_ms_after_first": float(np.median(ms[1:])) if len(ms) > 1 else math.nan,
        "max_ms": float(ms.max()),
        "velocity_factor_final": summary.get("velocity_factor_final"),
        "ready_s": ready_s,
        "load_average_1min": [load_before, os.getloadavg()[0]],
        "date_utc": time.strftime("%Y-%m-%d %H:%M", time.gmtime()),
    }
    print(json.dumps(out, indent=2))
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump(out, fh, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
