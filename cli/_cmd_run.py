"""`tvflow run CONFIG.toml --hardware sim|labview|nidaq`: the closed loop on a rig.

CONFIG is a scenario (as for `tvflow simulate`) plus an optional `[hardware]` table (see
`tvflow.hardware._config`). `--hardware labview` serves decisions over TCP (LabVIEW keeps
camera and AOD); `sim` runs the simulated microscope; `nidaq` drives the AOD through
NI-DAQmx with a Basler or Micro-Manager camera.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import replace


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("config", help="config TOML (scenario + [hardware]) or a built-in scenario")
    parser.add_argument(
        "--hardware",
        default="sim",
        choices=("sim", "labview", "nidaq"),
        help="what to drive (default sim)",
    )
    parser.add_argument("--seed", type=int, default=None, help="override the scenario seed")
    parser.add_argument("--max-steps", type=int, default=None, help="override max_steps")
    parser.add_argument("--record", default=None, help="write one JSON line per cycle here")
    parser.add_argument("--json", default=None, help="write the run summary here")
    parser.add_argument("--arch", default="cpu", choices=("cpu", "cuda"), help="kernels' arch")
    parser.add_argument("--quiet", action="store_true", help="no per-step lines")
    from tvflow.viz import add_rerun_args

    add_rerun_args(parser)


class _Printer:
    def __init__(self, stream) -> None:
        self.stream = stream

    def on_start(self, runner) -> None:
        print(
            f"tvflow run: {len(runner.targets)} beads, period {runner.settings.period:g} s, "
            f"{runner.settings.max_steps} steps",
            file=self.stream,
            flush=True,
        )

    def on_step(self, r) -> None:
        scan = "no scan" if r.program is None else f"scan {r.program.duration:.3g} s"
        true = "" if math.isnan(r.rms_true) else f" (true {r.rms_true:.3f})"
        flag = " OVERRUN" if r.overrun else ""
        warn = f" [{len(r.warnings)} warning(s)]" if r.warnings else ""
        print(
            f"step {r.step:4d}  t {r.time:8.2f} s  rms {r.rms:7.3f} µm{true}  "
            f"decision {r.decision_ms:7.1f} ms  {scan}{flag}{warn}",
            file=self.stream,
            flush=True,
        )

    def on_end(self, s) -> None:
        print(
            f"tvflow run: {s.reason} after {s.steps} steps, {s.overruns} overrun(s), "
            f"decision median {s.decision_ms_median:.1f} ms",
            file=self.stream,
            flush=True,
        )


def run(args: argparse.Namespace) -> int:
    from tvflow.hardware import Detector, JsonlSink, Runner, RunnerSettings
    from tvflow.hardware._config import HardwareKind
    from tvflow.hardware._setup import (
        loop_parts,
        read_config,
        real_camera,
        rig_calibration,
        sim_rig,
    )

    scenario, hw = read_config(args.config)
    kind = HardwareKind(args.hardware)
    if args.record:
        hw = replace(hw, record=args.record)
    from tvflow.viz import rerun_from_args

    if kind is HardwareKind.LABVIEW:
        from tvflow._cmd_serve import serve

        with rerun_from_args(args, scenario.name) as rerun:
            return serve(
                scenario,
                host=hw.labview.host,
                port=hw.labview.port,
                seed=args.seed,
                arch=args.arch,
                wrap=rerun.proposer,
            )
    parts = loop_parts(scenario, seed=args.seed, arch=args.arch)
    sim = None
    if kind is HardwareKind.SIM:
        sim = sim_rig(scenario, hw, parts, arch=args.arch)
        if hw.camera == "pylon-emulator":
            from tvflow.hardware import PylonEmulatorCamera

            camera = PylonEmulatorCamera(sim.camera)
        elif hw.camera in (None, "sim"):
            camera = sim.camera
        else:
            raise ValueError(f"hardware.camera = {hw.camera!r} cannot image the simulated sample")
        calibration = rig_calibration(hw, sim=sim)
        scanner = sim.scanner
        scanner.calibration = calibration
        clock, truth = sim.clock, (lambda: sim.positions)
    else:
        from tvflow.hardware import NidaqChannels, NidaqScanner

        calibration = rig_calibration(hw)
        scanner = NidaqScanner(
            channels=NidaqChannels(hw.nidaq.x, hw.nidaq.y, hw.nidaq.amplitude),
            calibration=calibration,
            sample_rate=hw.nidaq.sample_rate,
            amplitude_full_scale=hw.nidaq.amplitude_full_scale,
        )
        camera = real_camera(hw)
        clock, truth = None, None
    if hw.save_calibration:
        calibration.save(hw.save_calibration)
    run_p = scenario.run
    latency = hw.decision_latency
    if latency is None and run_p.decision_time != "measured":
        latency = float(run_p.decision_time)
    settings = RunnerSettings(
        period=hw.period or scenario.period,
        max_steps=args.max_steps or hw.max_steps or run_p.max_steps,
        stop_rms=run_p.stop_rms if hw.stop_rms is None else hw.stop_rms,
        timeout=hw.timeout,
        power=hw.power,
        decision_latency=latency,
    )
    sinks: list = [] if args.quiet else [_Printer(sys.stdout)]
    if hw.record:
        sinks.append(JsonlSink(hw.record))
    runner = Runner(
        camera,
        scanner,
        parts.controller,
        parts.targets,
        detector=Detector(calibration),
        settings=settings,
        flow=scenario.flow,
        clock=clock,
        truth=truth,
        sinks=sinks,
    )
    rerun = rerun_from_args(args, scenario.name)
    runner.sinks += rerun.rig_sinks(record_every=scenario.run.record_every or 100)
    try:
        with rerun:
            summary = runner.run()
    finally:
        scanner.close()
        camera.close()
        if args.json and runner.summary is not None:
            with open(args.json, "w", encoding="utf-8") as fh:
                json.dump(runner.summary.to_dict(), fh, indent=2)
    return 0 if summary.reason in ("max_steps", "stop_rms", "timeout") else 1
