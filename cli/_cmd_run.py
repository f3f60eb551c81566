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
    """One console line per step (a `Sink`)."""

    def __init__(self, stream, *, max_steps: int) -> None:
        self.stream = stream
        self.max_steps = max_steps

    def on_start(self, start) -> None:
        print(
            f"tvflow run: {len(start.targets)} beads, period {start.period:g} s, "
            f"{self.max_steps} steps",
            file=self.stream,
            flush=True,
        )

    def on_step(self, r) -> None:
        scan = f"scan {r.decision.duration:.3g} s" if r.applied else "no scan"
        seen = r.rms_observed
        true = "" if r.true_positions is None else f" (true {r.rms:.3f})"
        flag = " OVERRUN" if r.overrun else ""
        warn = f" [{len(r.warnings)} warning(s)]" if r.warnings else ""
        print(
            f"step {r.step:4d}  t {r.time:8.2f} s  rms {seen:7.3f} µm{true}  "
            f"decision {r.decision_ms:7.1f} ms  {scan}{flag}{warn}",
            file=self.stream,
            flush=True,
        )

    def on_end(self, s) -> None:
        median = s.to_dict()["decision_ms_median"]
        print(
            f"tvflow run: {s.stop_reason} after {s.steps} steps, {s.overruns} overrun(s), "
            f"decision median {math.nan if median is None else median:.1f} ms",
            file=self.stream,
            flush=True,
        )


def run(args: argparse.Namespace) -> int:
    from tvflow._rig_setup import read_config, sim_rig
    from tvflow.engine import NORMAL_ENDS, Runner, StopReason, loop_setup
    from tvflow.engine._record import RunRecorder, recording_header
    from tvflow.hardware import Detector, RigPlant, RigSettings
    from tvflow.hardware._config import HardwareKind
    from tvflow.hardware._setup import real_camera, rig_calibration

    scenario, hw = read_config(args.config)
    kind = HardwareKind(args.hardware)
    if args.record:
        hw = replace(hw, record=args.record)
    from tvflow.viz import rerun_from_args

    if kind is HardwareKind.LABVIEW:
        from tvflow._cmd_serve import serve
        from tvflow._safety import resolve_token

        token = resolve_token(token=None, token_file=None, labview=hw.labview)
        with rerun_from_args(args, scenario.name) as rerun:
            return serve(
                scenario,
                host=hw.labview.host,
                port=hw.labview.port,
                seed=args.seed,
                arch=args.arch,
                wrap=rerun.proposer,
                token=token,
                hw=hw,
            )
    if hw.safe_field is not None:  # the controller samples only paths inside it
        from tvflow._safety import safe_field_for, within_safe_field

        scenario = within_safe_field(scenario, safe_field_for(hw))
    # [model] calibrate defaults to "online" on a rig, and decisions overlap the scans.
    sim_diffusion = hw.sim.diffusion if kind is HardwareKind.SIM else None
    setup = loop_setup(
        scenario,
        seed=args.seed,
        arch=args.arch,
        calibrate_default="online",
        pipeline_default=True,
        diffusion=sim_diffusion,
    )
    sim = None
    if kind is HardwareKind.SIM:
        sim = sim_rig(scenario, hw, setup, arch=args.arch)
        if hw.camera == "pylon-emulator":
            from tvflow.hardware import PylonEmulatorCamera

            camera = PylonEmulatorCamera(sim.camera)
        elif hw.camera in (None, "sim"):
            camera = sim.camera
        else:
            raise ValueError(f"hardware.camera = {hw.camera!r} cannot image the simulated sample")
        calibration = rig_calibration(hw, sim=sim)
        sim.faults = hw.sim.faults  # injected only after calibrating on the clean rig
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
    # [hardware] decision_latency (seconds) wins; else the scenario's decision_time.
    params = replace(
        run_p,
        max_steps=args.max_steps or hw.max_steps or run_p.max_steps,
        stop_rms=run_p.stop_rms if hw.stop_rms is None else hw.stop_rms,
        timeout=hw.timeout,
        decision_time=run_p.decision_time if hw.decision_latency is None else hw.decision_latency,
    )
    period = hw.period or scenario.period
    plant = RigPlant(
        camera,
        scanner,
        bead_count=len(setup.targets),
        settings=RigSettings(
            period=period,
            power=hw.power,
            min_fresh_fraction=hw.min_fresh_fraction,
            safe_field=hw.safe_field,
        ),
        detector=Detector(calibration),
        flow=scenario.flow,
        clock=clock,
        truth=truth,
    )
    sinks: list = [] if args.quiet else [_Printer(sys.stdout, max_steps=params.max_steps)]
    if hw.record:
        header = recording_header(
            scenario,
            seed=setup.seed,
            mode=setup.mode,
            command="run",
            calibrate="online" if setup.calibration is not None else "off",
            pipeline=setup.pipeline is not None,
            hardware=kind.value,
        )
        sinks.append(RunRecorder(hw.record, header=header))
    rerun = rerun_from_args(args, scenario.name)
    sinks += rerun.rig_sinks()
    # While logging, records carry the model's predicted trajectory (every 100 scans).
    params = replace(params, record_every=rerun.prepare(scenario).run.record_every)
    runner = Runner(
        plant,
        setup.controller,
        setup.targets,
        params=params,
        sinks=sinks,
        seed=setup.seed,
        scenario=scenario.name,
        calibration=setup.calibration,
        pipeline=setup.pipeline,
        assignment_mode=scenario.assign,
    )
    try:
        with rerun:
            try:
                summary = runner.run()
            except Exception as exc:  # the loop had started: a fault of the run, not usage
                from tvflow._cli import RuntimeFault

                raise RuntimeFault(f"{type(exc).__name__}: {exc}") from exc
    finally:
        scanner.close()
        camera.close()
        if args.json and runner.summary is not None:
            with open(args.json, "w", encoding="utf-8") as fh:
                json.dump(runner.summary.to_dict(), fh, indent=2, allow_nan=False)
    return 0 if StopReason(summary.stop_reason) in NORMAL_ENDS else 1
