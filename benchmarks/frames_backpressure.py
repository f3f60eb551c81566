"""The frames writer's back-pressure bar (issue 21): a real-clock 100-step sim-rig run at
T = 0.2 s with `[hardware.sim.faults] slow_writer_s = 0.5` (every frame write 0.5 s), with
and without the slow disk in the same run of this script: overruns (≤ 1 % wanted) and
frames_dropped (> 0 wanted). Prints a table; writes benchmarks/results/frames_backpressure.json.

    python benchmarks/frames_backpressure.py [--steps 100]
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
from pathlib import Path

from tvflow._cli import main as tvflow
from tvflow._latency import SIM_CONFIG

# the latency bench's small real-clock scenario, with a slow disk
CONFIG = SIM_CONFIG + "[hardware.sim.faults]\nslow_writer_s = {delay}\n"


def one(delay: float, steps: int, folder: Path) -> dict:
    cfg = folder / f"bp-{delay}.toml"
    cfg.write_text(CONFIG.replace("{delay}", str(delay)))
    out = folder / f"bp-{delay}.json"
    argv = ["run", str(cfg), "--quiet", "--no-rerun", "--max-steps", str(steps)]
    argv += ["--frames", str(folder / f"bp-{delay}.zarr"), "--json", str(out)]
    assert tvflow(argv) == 0
    s = json.loads(out.read_text())
    return {
        "slow_writer_s": delay,
        "steps": s["steps"],
        "overruns": s["overruns"],
        "overrun_fraction": s["overruns"] / max(1, s["steps"]),
        "frames_written": s["frames_written"],
        "frames_dropped": s["frames_dropped"],
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--steps", type=int, default=100)
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        rows = [one(d, args.steps, Path(tmp)) for d in (0.0, 0.5)]
    load = os.getloadavg()[0]
    print(f"\nframes back-pressure, T = 0.2 s, real clock, {args.steps} steps (load {load:.1f})")
    print(f"  {'slow_writer_s':>13} {'overruns':>9} {'written':>8} {'dropped':>8}")
    for r in rows:
        print(
            f"  {r['slow_writer_s']:>13g} {r['overruns']:>4} ({100 * r['overrun_fraction']:.0f} %)"
            f" {r['frames_written']:>8} {r['frames_dropped']:>8}"
        )
    results = Path(__file__).resolve().with_name("results")
    results.mkdir(exist_ok=True)
    (results / "frames_backpressure.json").write_text(
        json.dumps({"load_1min": load, "rows": rows}, indent=2) + "\n"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
