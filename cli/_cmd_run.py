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
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from tvflow.core import did_you_mean

from ._cli import UsageError
from ._flags import add_arch, add_frames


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
    add_frames(parser, "write every camera frame to this OME-Zarr image (needs tvflow[frames])")
    add_arch(parser, "kernels' arch")
    parser.add_argument(
        "--quiet", action="store_true", help="no per-step lines and no progress bar"
    )
    parser.add_argument(
        "-v",
        "--verbose",
        action="store_true",
        help="one line per step also on a terminal (default there: a progress bar)",
    )
    from tvflow._rerun_args import add_rerun_args

    add_rerun_args(parser)


class _Printer:
    """The console side of a rig run (a `Sink`): opening line, per-step lines or a progress
    bar, every warning's text (on stderr), and the closing line."""

    def __init__(self, stream, *, max_steps: int, lines: bool = True, bar=None, errors=None):
        self.stream = stream
        self.max_steps = max_steps
        self.lines = lines
        self.bar = bar
        self.errors = errors or sys.stderr

    def on_start(self, start) -> None:
        print(
            f"tvflow run: {len(start.targets)} beads, period {start.period:g} s, "
            f"{self.max_steps} steps",
            file=self.stream,
            flush=True,
        )
        if self.bar is not None:
            self.bar.on_start(start)

    def on_step(self, r) -> None:
        if self.lines:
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
        if r.warnings:
            # The texts, not just a count: "scan refused: ... outside the safe field".
            lead = "\n" if self.bar is not None and self.bar.enabled else ""
            for text in r.warnings:
                print(f"{lead}tvflow run: step {r.step}: warning: {text}", file=self.errors)
                lead = ""
            self.errors.flush()
        if self.bar is not None:
            self.bar.on_step(r)

    def on_end(self, s) -> None:
        if self.bar is not None:
            self.bar.on_end(s)
        median = s.to_dict()["decision_ms_median"]
        print(
            f"tvflow run: {s.stop_reason} after {s.steps} steps, {s.overruns} overrun(s), "
            f"decision median {math.nan if median is None else median:.1f} ms",
            file=self.stream,
            flush=True,
        )


def window_outside_field(calibration, window, half_length: float) -> np.ndarray:
    """Sample points [µm] (K, 2) a scan can reach that lie outside the safe field.

    A path's ends lie within `half_length` of its centre, and centres are drawn from
    `window` = (xmin, ymin, xmax, ymax): the reachable set is the window widened by a disk
    of that radius, whose boundary is sampled here (the safe field is convex).
    """
    x0, y0, x1, y1 = window
    theta = np.linspace(0.0, 2 * np.pi, 64, endpoint=False)
    ring = half_length * np.stack([np.cos(theta), np.sin(theta)], axis=1)
    corners = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=float)
    reach = (corners[:, None, :] + ring[None, :, :]).reshape(-1, 2)
    return reach[~calibration.contains(reach)]


def _field_warning(scenario, calibration) -> str | None:
    """One line when the scan window reaches outside the rig's safe field, else None."""
    window = scenario.controller.window
    l = scenario.flow.half_length
    outside = window_outside_field(calibration, window, l)
    if not len(outside):
        return None
    field = calibration.field_corners()
    lo, hi = field.min(axis=0), field.max(axis=0)
    x0, y0, x1, y1 = window
    return (
        f"tvflow run: warning: the scan window x [{x0:g}, {x1:g}] × y [{y0:g}, {y1:g}] µm "
        f"(path ends up to {l:.2f} µm beyond it) reaches outside the rig's safe field "
        f"(x [{lo[0]:.1f}, {hi[0]:.1f}] × y [{lo[1]:.1f}, {hi[1]:.1f}] µm); scans there "
        "are refused with the laser off. Narrow [controller] window to stay inside."
    )


def _calibration(args, hw, *, sim=None):
    """The rig's calibration; a bad `hardware.calibration` is a config error (exit 2)
    naming the file and the field, with a "did you mean" for a misspelt file name.

    A calibration file is read before anything is built (`sim` None), "auto" and "true"
    once the simulated microscope exists.
    """
    from tvflow.core import CalibrationError
    from tvflow.hardware import HardwareValueError, rig_calibration

    where = f"{args.config}: hardware.calibration = {hw.calibration!r}"
    if hw.calibration not in ("auto", "true"):
        path = Path(hw.calibration)
        if not path.is_file():
            folder = path.parent if path.parent.is_dir() else None
            names = [] if folder is None else sorted(f.name for f in folder.glob("*.json"))
            hint = did_you_mean(path.name, names, show=lambda name: str(path.parent / name))
            raise UsageError(f"{where}: no such calibration file{hint}")
    try:
        return rig_calibration(hw, sim=sim)
    except (CalibrationError, HardwareValueError) as exc:
        raise UsageError(f"{where}: {exc}") from None


def run(args: argparse.Namespace, *, extra_sinks=None, on_runner=None) -> int:
    """Run the loop on the rig; `extra_sinks(plant)`, if given, returns more sinks (the
    latency bench reads the plant's `cycle_times` through one); `on_runner(runner)` is
    called before the run starts (the napari widget keeps it, to set targets, pause and
    stop)."""
    from tvflow._rerun_args import rerun_from_args
    from tvflow._rig_setup import read_config
    from tvflow.core import NORMAL_ENDS, StopReason, count
    from tvflow.engine import MapBuilds, loop_setup
    from tvflow.hardware import HardwareKind
    from tvflow.viz import summary_table

    from ._report import summary_rows

    if args.seed is not None:
        count("--seed", args.seed, lo=0)
    if args.max_steps is not None:
        count("--max-steps", args.max_steps, lo=1)
    scenario, hw = read_config(args.config)
    kind = HardwareKind(args.hardware)
    if args.record:
        hw = replace(hw, record=args.record)
    _check_outputs(args, hw)
    # A calibration file is checked now, before the loop's parts are built.
    file_calibration = None
    if kind is HardwareKind.NIDAQ or (
        kind is HardwareKind.SIM and hw.calibration not in ("auto", "true")
    ):
        file_calibration = _calibration(args, hw)
    if kind is HardwareKind.LABVIEW:
        return _serve_labview(args, scenario, hw)
    if hw.safe_field is not None:  # the controller samples only paths inside it
        from tvflow._safety import safe_field_for, within_safe_field

        scenario = within_safe_field(scenario, safe_field_for(hw))
    # [model] calibrate defaults to "online" on a rig, and decisions overlap the scans.
    setup = loop_setup(
        scenario,
        seed=args.seed,
        arch=args.arch,
        calibrate_default="online",
        pipeline_default=True,
        diffusion=hw.sim.diffusion if kind is HardwareKind.SIM else None,
    )
    # every dose's step maps now, before the rig starts: the first decision builds none
    MapBuilds(setup.controller).prebuild()
    rig = _rig_devices(args, scenario, hw, kind, setup, file_calibration)
    plant = _rig_plant(scenario, hw, setup, rig)
    params = _run_params(args, hw, scenario)
    sinks = _sinks(args, hw, kind, scenario, setup, params, plant, extra_sinks)
    rerun = rerun_from_args(args, scenario.name)
    sinks += rerun.rig_sinks()
    # While logging, records carry the model's predicted trajectory (every 100 scans).
    params = replace(params, record_every=rerun.prepare(scenario).run.record_every)
    runner = setup.runner(plant, scenario, params=params, sinks=sinks, goal=setup.goal)
    if on_runner is not None:
        on_runner(runner)
    try:
        with rerun:
            try:
                summary = runner.run()
            except Exception as exc:  # the loop had started: a fault of the run, not usage
                from tvflow._cli import RuntimeFault

                raise RuntimeFault(f"{type(exc).__name__}: {exc}") from exc
    finally:
        rig.scanner.close()
        rig.camera.close()
        if args.json and runner.summary is not None:
            with open(args.json, "w", encoding="utf-8") as fh:
                json.dump(runner.summary.to_dict(), fh, indent=2, allow_nan=False)
    print(summary_table(f"tvflow run {scenario.name}", summary_rows(summary.to_dict())))
    return 0 if StopReason(summary.stop_reason) in NORMAL_ENDS else 1


def _check_outputs(args, hw) -> None:
    """Every output is checked before anything runs: a bad path fails now, not at the end."""
    from tvflow.core import output_path

    if args.json:
        output_path("--json", args.json)
    if hw.record:
        output_path("--record" if args.record else "hardware.record", hw.record)
    if hw.save_calibration:
        output_path("hardware.save_calibration", hw.save_calibration)
    if getattr(args, "rrd", None) and not args.no_rerun:
        output_path("--rrd", args.rrd)
    if args.frames:
        store = Path(args.frames)
        if store.is_dir() and any(store.iterdir()) and not (store / "zarr.json").exists():
            raise UsageError(f"--frames {args.frames!r} is a folder but not a zarr store")
        output_path("--frames", store / "zarr.json")


def _serve_labview(args, scenario, hw) -> int:
    """`--hardware labview`: LabVIEW keeps camera and AOD; decisions are served."""
    from tvflow._cmd_serve import serve
    from tvflow._rerun_args import rerun_from_args
    from tvflow._safety import resolve_token

    token = resolve_token(token=None, token_file=None, labview=hw.labview)
    with rerun_from_args(args, scenario.name) as rerun:
        return serve(
            scenario,
            host=hw.labview.host,
            port=hw.labview.port,
            seed=args.seed,
            arch=args.arch,
            rerun=rerun,
            token=token,
            hw=hw,
            record=hw.record,
            json_out=args.json,
        )


@dataclass(frozen=True)
class _RigDevices:
    """The rig's camera and scanner, its calibration, and (simulated) clock and truth."""

    camera: Any
    scanner: Any
    calibration: Any
    clock: Any = None
    truth: Callable[[], np.ndarray] | None = None


def _rig_devices(args, scenario, hw, kind, setup, file_calibration) -> _RigDevices:
    """The simulated microscope's devices, or the NI-DAQ scanner and a real camera; the
    calibration saved where `hardware.save_calibration` says, and checked against the
    controller's window."""
    from tvflow.hardware import HardwareKind

    if kind is HardwareKind.SIM:
        rig = _sim_devices(args, scenario, hw, setup, file_calibration)
    else:
        rig = _nidaq_devices(scenario, hw, file_calibration)
    if hw.save_calibration:
        rig.calibration.save(hw.save_calibration)
    warning = _field_warning(scenario, rig.calibration)
    if warning is not None:
        print(warning, file=sys.stderr, flush=True)
    return rig


def _sim_devices(args, scenario, hw, setup, file_calibration) -> _RigDevices:
    """The simulated microscope (its camera, or the pylon emulator over it), calibrated
    on the clean rig before its faults are injected."""
    from tvflow._rig_setup import sim_rig

    sim = sim_rig(scenario, hw, setup, arch=args.arch)
    if hw.camera == "pylon-emulator":
        from tvflow.hardware import PylonEmulatorCamera

        camera = PylonEmulatorCamera(sim.camera)
    elif hw.camera in (None, "sim"):
        camera = sim.camera
    else:
        raise UsageError(
            f"{args.config}: hardware.camera = {hw.camera!r} cannot image the simulated "
            "sample (use 'sim' or 'pylon-emulator')"
        )
    calibration = file_calibration or _calibration(args, hw, sim=sim)
    sim.faults = hw.sim.faults  # injected only after calibrating on the clean rig
    scanner = sim.scanner
    scanner.start_trigger = hw.nidaq.start_trigger  # the sim honours a start trigger
    scanner.calibration = calibration
    return _RigDevices(camera, scanner, calibration, sim.clock, lambda: sim.positions)


def _nidaq_devices(scenario, hw, calibration) -> _RigDevices:
    """The AOD through NI-DAQmx, and the configured real camera."""
    from tvflow.hardware import NidaqChannels, NidaqScanner, real_camera

    scanner = NidaqScanner(
        channels=NidaqChannels(hw.nidaq.x, hw.nidaq.y, hw.nidaq.amplitude),
        calibration=calibration,
        sample_rate=hw.nidaq.sample_rate,
        amplitude_full_scale=hw.nidaq.amplitude_full_scale,
        start_trigger=hw.nidaq.start_trigger,
        camera_trigger=hw.nidaq.camera_trigger,
        camera_rate=1.0 / (hw.period or scenario.period),
    )
    # A DAQ counter that triggers the camera pulses from now (the camera must be set
    # to external trigger on that line in its own configuration).
    scanner.start_camera_trigger()
    return _RigDevices(real_camera(hw), scanner, calibration)


def _rig_plant(scenario, hw, setup, rig: _RigDevices):
    """The `RigPlant` over the rig's devices, at `[hardware] period` or the scenario's."""
    from tvflow.hardware import Detector, RigPlant, RigSettings

    return RigPlant(
        rig.camera,
        rig.scanner,
        bead_count=len(setup.targets),
        settings=RigSettings(
            period=hw.period or scenario.period,
            power=hw.power,
            min_fresh_fraction=hw.min_fresh_fraction,
            safe_field=hw.safe_field,
        ),
        detector=Detector(rig.calibration),
        flow=scenario.flow,
        clock=rig.clock,
        truth=rig.truth,
    )


def _run_params(args, hw, scenario):
    """The scenario's `[run]` with the rig's limits: `--max-steps`, then `[hardware]`'s
    max_steps, stop_rms, timeout and decision_latency (seconds: it wins over the
    scenario's decision_time)."""
    run_p = scenario.run
    return replace(
        run_p,
        max_steps=args.max_steps or hw.max_steps or run_p.max_steps,
        stop_rms=run_p.stop_rms if hw.stop_rms is None else hw.stop_rms,
        timeout=hw.timeout,
        decision_time=run_p.decision_time if hw.decision_latency is None else hw.decision_latency,
    )


def _sinks(args, hw, kind, scenario, setup, params, plant, extra_sinks) -> list:
    """The console printer (or progress bar), the frame store, the recorder and the
    caller's extra sinks, in that order."""
    from tvflow.engine import RunRecorder, recording_header
    from tvflow.hardware import HardwareKind
    from tvflow.viz import ProgressSink

    bar = None
    if not args.quiet and not args.verbose and sys.stdout.isatty():
        bar = ProgressSink(params.max_steps, stream=sys.stdout)
    printer = _Printer(
        sys.stdout, max_steps=params.max_steps, lines=not args.quiet and bar is None, bar=bar
    )
    sinks: list = [printer]
    frames = None
    if args.frames:  # before the recorder: its step lines name the frame index
        from tvflow.viz import FrameRecorder

        sim_clock = kind is HardwareKind.SIM and hw.clock == "virtual"
        delay = hw.sim.faults.slow_writer_s if kind is HardwareKind.SIM else 0.0
        # On a virtual clock waiting for the disk costs wall time, not simulated time.
        frames = FrameRecorder(args.frames, write_delay=delay, drop_when_full=not sim_clock)
        sinks.append(frames)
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
        index = None if frames is None else frames.frame_index
        sinks.append(RunRecorder(hw.record, header=header, frame_index=index))
    if extra_sinks is not None:
        sinks += list(extra_sinks(plant))
    return sinks
