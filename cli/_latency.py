"""`tvflow bench latency --hardware sim|CONFIG [--cycles N] [--json L.json]`: the loop's
latency, measured stage by stage on a running rig (real clock); with `--blink
[--blinks N]` the blink test instead: the true optical latency, laser command → the first
frame that shows the parked spot (`tvflow.hardware.blink_test`; docs/lab.md).

Each cycle, on the rig clock (`tvflow.hardware.CycleTimes`):

    exposure start → frame available → positions → decision → waveform start

- exposure: the frame's exposure time itself;
- readout: exposure end → `snap` returned (readout, transfer, driver; rendering in the sim);
- detection: frame available → positions (detection and tracking);
- decision: positions → the decision is in (with a pipelined loop, the plan made during
  the previous scan is only checked here);
- start: decision → the waveform started (program compile, DAQ task start; with a start
  trigger, the wait for the next exposure edge);
- total: exposure start → waveform start, the delay the feedback acts with.

`--hardware sim` runs a small built-in scenario on the simulated microscope with a real
clock; CONFIG is a `tvflow run` config (its `[hardware] camera` decides sim or NI-DAQmx;
use `clock = "real"` for the simulated microscope). The first `WARMUP` cycles (kernel
compiles) are run but left out.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

STAGES = ("exposure", "readout", "detection", "decision", "start", "total")
WARMUP = 2
"""Cycles run first and left out (kernel compiles, the first model build)."""

SIM_CONFIG = """
name = "latency-sim"
seed = 1
[step]
duration = 0.2
[controller]
method = "best-of-batch"
durations = [0.05, 0.1]
window = [-8.0, -8.0, 8.0, 8.0]
max_candidates = 128
batch = 128
[particles]
positions = [[-5.0, 3.0], [5.0, -3.0]]
[targets]
positions = [[-3.0, 0.0], [3.0, 0.0]]
[model]
mode = "table"
calibrate = "off"
[run]
stop_rms = 0.0
max_stalled_steps = 0
diffusion = 0.01
[hardware]
calibration = "true"
clock = "real"
[hardware.sim]
shape = [256, 256]
"""


class LatencySink:
    """Collects the rig's `cycle_times` after every step, as stage durations [ms]."""

    def __init__(self, plant) -> None:
        self.plant = plant
        self.rows: list[dict[str, float]] = []

    def on_step(self, _record) -> None:
        c = self.plant.cycle_times
        if c is None:
            return
        ms = {
            "exposure": 1e3 * (c.exposure_end - c.exposure_start),
            "readout": 1e3 * (c.frame_available - c.exposure_end),
            "detection": 1e3 * (c.positions - c.frame_available),
            "decision": 1e3 * (c.decision - c.positions),
            "start": 1e3 * (c.waveform_start - c.decision),
            "total": 1e3 * (c.waveform_start - c.exposure_start),
        }
        self.rows.append(ms)


def _stats(values: np.ndarray) -> dict:
    v = values[np.isfinite(values)]
    if not v.size:
        return {"count": 0, "p50_ms": None, "p95_ms": None, "p99_ms": None, "max_ms": None}
    p50, p95, p99 = np.percentile(v, [50, 95, 99])
    return {
        "count": int(v.size),
        "p50_ms": float(p50),
        "p95_ms": float(p95),
        "p99_ms": float(p99),
        "max_ms": float(v.max()),
    }


def run(args: argparse.Namespace) -> int:
    """Run `args.cycles` steps of `tvflow run` with a `LatencySink`; print and write JSON.
    With `args.blink`, the blink test instead (`blink`)."""
    from tvflow.core import count, output_path

    if args.json:
        output_path("--json", args.json)
    if getattr(args, "blink", False):
        return blink(args)
    cycles = count("--cycles", args.cycles, lo=1)
    sinks: list[LatencySink] = []

    def extra(plant):
        sinks.append(LatencySink(plant))
        return sinks

    code = _run_rig(args, cycles + WARMUP, extra)
    rows = sinks[0].rows[WARMUP:] if sinks else []
    result = {
        "hardware": args.hardware,
        "cycles": len(rows),
        "warmup_cycles": WARMUP,
        "stages": {
            name: _stats(np.array([r[name] for r in rows], dtype=np.float64)) for name in STAGES
        },
    }
    print(f"\nlatency over {len(rows)} cycles ({args.hardware}), ms on the rig clock")
    print(f"  {'stage':<10} {'p50':>9} {'p95':>9} {'p99':>9} {'max':>9}")
    for name in STAGES:
        st = result["stages"][name]
        cells = [st[k] for k in ("p50_ms", "p95_ms", "p99_ms", "max_ms")]
        text = " ".join(f"{'-' if c is None else f'{c:.2f}':>9}" for c in cells)
        print(f"  {name:<10} {text}")
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
    return code


def _run_rig(args: argparse.Namespace, steps: int, extra) -> int:
    """`tvflow run` of the latency scenario (`--hardware sim`) or CONFIG for `steps`
    steps, with `extra(plant)` giving more sinks."""
    from tvflow import _cmd_run

    with tempfile.TemporaryDirectory(prefix="tvflow-latency-") as tmp:
        if args.hardware == "sim":
            config, kind = Path(tmp) / "latency-sim.toml", "sim"
            config.write_text(SIM_CONFIG, encoding="utf-8")
        else:
            config, kind = Path(args.hardware), _kind(args.hardware)
        parser = argparse.ArgumentParser()
        _cmd_run.add_arguments(parser)
        argv = [str(config), "--hardware", kind, "--max-steps", str(steps)]
        run_args = parser.parse_args([*argv, "--quiet", "--no-rerun", "--arch", args.arch])
        return _cmd_run.run(run_args, extra_sinks=extra)


class BlinkSink:
    """Runs the blink test when the rig's run starts (camera on, beads seen, laser off),
    the spot parked where `park_point` finds the most room."""

    def __init__(self, plant, settings) -> None:
        self.plant, self.settings = plant, settings
        self.result = None

    def on_start(self, start) -> None:
        from tvflow.hardware import blink_test

        plant = self.plant
        self.result = blink_test(
            plant.camera,
            plant.scanner,
            beads_um=start.observed,
            clock=plant,
            settings=self.settings,
        )


def blink(args: argparse.Namespace) -> int:
    """The blink test on the rig (`tvflow.hardware.blink_test`): print the latencies
    and write them to `args.json` (``{"hardware", "blink": BlinkResult.to_dict()}``)."""
    from tvflow.hardware import BlinkSettings

    settings = BlinkSettings(blinks=args.blinks)
    sinks: list[BlinkSink] = []

    def extra(plant):
        sinks.append(BlinkSink(plant, settings))
        return sinks

    code = _run_rig(args, 1, extra)
    if not sinks or sinks[0].result is None:
        print("blink test: the rig did not start", file=sys.stderr)
        return code or 1
    got = sinks[0].result.to_dict()
    lat = got["latency_ms"]
    print(f"\nblink test ({args.hardware}): spot seen in {got['seen']} of {got['blinks']} blinks")
    if got["seen"]:
        print(
            f"  laser on -> first frame showing it: p50 {lat['p50']:.2f} ms, "
            f"min {lat['min']:.2f} ms, max {lat['max']:.2f} ms"
        )
        print(
            f"  frames return every {got['frame_interval_ms']:.2f} ms; the spot stands "
            f"{got['contrast_sigma']:.0f} sigma above the dark window"
        )
    if args.json:
        out = {"hardware": args.hardware, "blink": got}
        Path(args.json).write_text(json.dumps(out, indent=2) + "\n", encoding="utf-8")
    return code if got["seen"] else 1


def _kind(config: str) -> str:
    """ "sim" for a config whose camera images the simulated sample, else "nidaq"."""
    from tvflow._rig_setup import read_config

    _, hw = read_config(config)
    return "sim" if hw.camera in (None, "sim", "pylon-emulator") else "nidaq"
