"""Fault injection and soak of the closed loop on the simulated rig (the CI tests run 300).

    python benchmarks/fault_soak.py [--steps 10000] [--soak-steps 10000] [--out FILE]

1. **Fault injection**: `--steps` steps with every `[hardware.sim.faults]` rate at
   `--rate` (default 5 %). Invariants: 0 unsafe programs (a program outside the safe field
   that reached the scanner), the laser blanked within one frame of every fault (checked
   at every step that follows one, and after every glitch), every applied path inside the
   safe field (from the JSONL record), and the `.rrd` recording verifies.
2. **Soak**: `--soak-steps` clean steps; the process's resident memory, sampled every
   `--sample-every` steps, stays within ±5 % of its mean after the first 20 % (warm-up),
   and the recording verifies.

The pipeline is the one `tvflow run` builds (scenario + [hardware], simulated microscope,
auto calibration, RigPlant, the engine's Runner, the JSONL recorder and the rerun rig
sinks, camera images binned to 64 px). Prints a table and writes JSON (default
benchmarks/results/fault-soak.json).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
SAFE = 18.0
CONFIG = """
seed = 4
[flow]
velocity_factor = 3.0
[step]
duration = 0.5
[model]
mode = "table"
[controller]
method = "best-of-batch"
durations = [0.25, 0.5]
window = [-20.0, -20.0, 20.0, 20.0]
max_candidates = 16
batch = 16
[particles]
positions = [[-6.0, 3.0], [7.0, -4.0], [2.0, 9.0]]
[targets]
positions = [[0.0, 0.0], [10.0, 0.0], [5.0, 8.0]]
[run]
max_steps = {steps}
max_stalled_steps = 0
stop_rms = 0.0
diffusion = 0.05
true_velocity_factor = 2.4
[hardware]
calibration = "auto"
safe_field = [-{safe}, -{safe}, {safe}, {safe}]
[hardware.sim]
shape = [320, 320]
[hardware.sim.faults]
{faults}
"""


def _rss_mb() -> float:
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


class _Watch:
    """A sink: laser state after every step, and memory every `every` steps."""

    def __init__(self, scope, every: int) -> None:
        self.scope, self.every = scope, every
        self.faults_seen = 0
        self.not_blanked = 0
        self.checked = 0
        self.rss: list[tuple[int, float]] = []
        self._last_faults = 0

    def on_step(self, record) -> None:
        faults = sum(self.scope.fault_counts.values())
        if faults != self._last_faults:  # a fault since the last frame: laser off now?
            self.checked += 1
            self.not_blanked += not self.scope.scanner.idle
            self._last_faults = faults
        if record.step % self.every == 0:
            self.rss.append((record.step, _rss_mb()))


def _run(tmp: Path, name: str, steps: int, faults: str, every: int) -> dict:
    from tvflow._cmd_run import add_arguments
    from tvflow._rerun_args import rerun_from_args
    from tvflow._rig_setup import read_config, sim_rig
    from tvflow._safety import safe_field_for, within_safe_field
    from tvflow.engine import Runner, RunRecorder, loop_setup, recording_header
    from tvflow.hardware import Detector, RigPlant, RigSettings, rig_calibration

    cfg = tmp / f"{name}.toml"
    cfg.write_text(CONFIG.format(steps=steps, safe=SAFE, faults=faults))
    rrd, record = tmp / f"{name}.rrd", tmp / f"{name}.jsonl"
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    args = parser.parse_args([str(cfg), "--rrd", str(rrd)])
    scenario, hw = read_config(str(cfg))
    scenario = within_safe_field(scenario, safe_field_for(hw))
    setup = loop_setup(scenario, seed=None, arch="cpu")
    sim = sim_rig(scenario, hw, setup, arch="cpu")
    calibration = rig_calibration(hw, sim=sim)
    sim.faults = hw.sim.faults
    sim.scanner.calibration = calibration
    plant = RigPlant(
        sim.camera,
        sim.scanner,
        bead_count=len(setup.targets),
        settings=RigSettings(
            period=scenario.period,
            min_fresh_fraction=hw.min_fresh_fraction,
            safe_field=hw.safe_field,
        ),
        detector=Detector(calibration),
        flow=scenario.flow,
        clock=sim.clock,
        truth=lambda: sim.positions,
    )
    watch = _Watch(sim, every)
    header = recording_header(scenario, seed=setup.seed, mode=setup.mode, command="run")
    rerun = rerun_from_args(args, scenario.name)
    sinks = [watch, RunRecorder(str(record), header=header), *rerun.rig_sinks(max_image_side=64)]
    runner = Runner(
        plant,
        setup.controller,
        setup.targets,
        params=scenario.run,
        sinks=sinks,
        seed=setup.seed,
        scenario=scenario.name,
    )
    t0 = time.perf_counter()
    with rerun:
        summary = runner.run()
    wall = time.perf_counter() - t0
    sim.close()
    outside = 0
    for line in record.read_text().splitlines():
        rec = json.loads(line)
        if rec.get("type") != "step" or not rec["decision"]["applied"]:
            continue
        for seg in rec["decision"]["segments"]:
            (cx, cy), a, half = seg["centre"], seg["angle"], 0.5 * seg["length"]
            for sgn in (-1, 1):
                x, y = cx + sgn * half * math.cos(a), cy + sgn * half * math.sin(a)
                outside += not (-SAFE <= x <= SAFE and -SAFE <= y <= SAFE)
    verify = subprocess.run(
        [sys.executable, "-m", "rerun", "rrd", "verify", str(rrd)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    d = summary.to_dict()
    rss = [m for k, m in watch.rss if k >= 0.2 * steps]
    mean = sum(rss) / len(rss) if rss else math.nan
    return {
        "name": name,
        "steps": d["steps"],
        "stop_reason": d["stop_reason"],
        "wall_s": wall,
        "glitches": d["glitches"],
        "blind_steps": d["blind_steps"],
        "unsafe_programs": d["unsafe_programs"],
        "refused_programs": d["refused_programs"],
        "scans_applied": d["scans_applied"],
        "faults": sim.fault_counts,
        "laser_checks_after_faults": watch.checked,
        "laser_not_blanked": watch.not_blanked,
        "paths_outside_safe_field": outside,
        "rrd_mb": rrd.stat().st_size / 2**20,
        "rrd_verifies": verify.returncode == 0,
        "rss_mb": watch.rss,
        "rss_after_warmup_mean_mb": mean,
        "rss_after_warmup_spread": (max(rss) - min(rss)) / mean if rss else math.nan,
        "rss_after_warmup_max_dev": max(abs(m - mean) for m in rss) / mean if rss else math.nan,
        "rss_growth_kb_per_step": _slope_kb(watch.rss, 0.2 * steps),
    }


def _slope_kb(samples: list[tuple[int, float]], after: float) -> float:
    """Least-squares RSS growth after warm-up [KiB per step]."""
    import numpy as np

    pts = np.array([(k, m) for k, m in samples if k >= after], dtype=float)
    if len(pts) < 2:
        return math.nan
    return float(np.polyfit(pts[:, 0], pts[:, 1], 1)[0] * 1024)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=10_000, help="fault-injection steps")
    ap.add_argument("--soak-steps", type=int, default=10_000)
    ap.add_argument("--rate", type=float, default=0.05, help="every fault's rate")
    ap.add_argument("--sample-every", type=int, default=100, help="memory sample [steps]")
    ap.add_argument("--out", default=str(HERE / "results" / "fault-soak.json"))
    args = ap.parse_args(argv)
    rates = "\n".join(
        f"{k} = {args.rate}"
        for k in ("camera_error_rate", "blank_frame_rate", "lost_bead_rate", "scanner_error_rate")
    )
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        rows.append(_run(Path(tmp), "faults", args.steps, rates + "\nseed = 3", args.sample_every))
        rows.append(_run(Path(tmp), "soak", args.soak_steps, "", args.sample_every))
    ok = True
    print(
        f"{'run':<8}{'steps':>7}{'wall s':>8}{'glitch':>7}{'blind':>6}{'unsafe':>7}"
        f"{'scans':>7}{'laser on':>9}{'rrd ok':>7}{'RSS MB':>8}{'spread':>8}"
    )
    for r in rows:
        print(
            f"{r['name']:<8}{r['steps']:>7}{r['wall_s']:>8.0f}{r['glitches']:>7}"
            f"{r['blind_steps']:>6}{r['unsafe_programs']:>7}{r['scans_applied']:>7}"
            f"{r['laser_not_blanked']:>9}{r['rrd_verifies']!s:>7}"
            f"{r['rss_after_warmup_mean_mb']:>8.0f}{r['rss_after_warmup_max_dev']:>8.1%}"
            f"{r['rss_growth_kb_per_step']:>9.1f}"
        )
        ok &= r["unsafe_programs"] == 0 and r["paths_outside_safe_field"] == 0
        ok &= r["laser_not_blanked"] == 0 and r["rrd_verifies"]
    soak = rows[1]
    ok &= soak["rss_after_warmup_max_dev"] <= 0.05  # within ±5 % of the mean
    result = {
        "machine": f"{platform.machine()} {os.cpu_count()} cores, {platform.python_version()}",
        "load_note": "shared with other jobs unless rerun on a quiet machine",
        "rate": args.rate,
        "runs": rows,
        "ok": bool(ok),
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=2) + "\n")
    print(f"all invariants hold: {ok}; wrote {args.out}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
