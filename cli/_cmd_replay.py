"""`tvflow replay RUN.jsonl [--scenario S.toml] [--frames RUN.zarr [--detector tvflow|trackpy]]
[--json OUT] [rerun flags]`: re-decide a recorded run (`tvflow simulate|run --record`) and
report how the model did; with `--frames` (`tvflow run --frames`), also detect the beads
again on the recorded frames and report how far they are from the recorded positions
(``redetect_rms_um``, ``redetect_missing``)."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from ._flags import add_arch, add_frames, add_json, add_mode, add_verbose, write_json


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of `tvflow replay`."""
    parser.add_argument("recording", metavar="RUN.jsonl", help="a recorded run (--record)")
    parser.add_argument(
        "--scenario",
        default=None,
        metavar="S.toml",
        help="re-decide with this scenario's controller and model (default: the recorded one)",
    )
    add_json(parser, "the replay summary")
    add_mode(parser, "override the kernels' mode (default: the recorded one)")
    parser.add_argument(
        "--calibrate",
        action="store_true",
        help="also fit the velocity factor v to the recorded steps and print v ± sd "
        "(--json: velocity_factor_fit, velocity_factor_fit_sd)",
    )
    add_frames(parser, "the run's frames (tvflow run --frames): detect the beads on them again")
    parser.add_argument(
        "--detector",
        choices=("tvflow", "trackpy"),
        default="tvflow",
        help="the detector for --frames (trackpy needs tvflow[trackpy]; default tvflow)",
    )
    add_arch(parser, "kernels' arch")
    add_verbose(parser)
    from tvflow._rerun_args import add_rerun_args

    add_rerun_args(parser)


def run(args: argparse.Namespace) -> int:
    """Replay; print the per-step comparison (with -v) and the summary."""
    from tvflow.engine import RecordedRun, load_scenario, replay_run

    recorded = RecordedRun.read(args.recording)
    frames = None if args.frames is None else _read_frames(args.frames)
    scenario = None if args.scenario is None else load_scenario(args.scenario)
    if args.json not in (None, "-"):
        folder = Path(args.json).resolve().parent
        if not folder.is_dir():
            raise FileNotFoundError(f"--json {args.json}: no folder {str(folder)!r}")
    from tvflow._rerun_args import rerun_from_args

    name = Path(args.recording).stem
    with rerun_from_args(args, f"replay-{name}") as rerun:
        result = replay_run(
            recorded, scenario=scenario, arch=args.arch, mode=args.mode, sinks=rerun.sinks()
        )
    out = sys.stderr if args.json == "-" else sys.stdout
    if args.verbose:
        for s in result.steps:
            res = "" if math.isnan(s.residual_rms) else f"  residual {s.residual_rms:.3f} µm"
            print(f"step {s.step:4d}  {'same' if s.match else 'DIFFERENT'}{res}", file=sys.stderr)
    rms = result.residual_rms
    who = "recorded controller" if scenario is None else f"scenario {scenario.name}"
    print(
        f"replay of {args.recording} ({who}): {result.matches} of {len(result.steps)} "
        f"decisions identical; model residual RMS "
        + ("n/a (no scan with a next frame)" if math.isnan(rms) else f"{rms:.3f} µm"),
        file=out,
    )
    summary = result.to_dict()
    if frames is not None:
        found = _redetect(recorded, frames, args.detector)
        summary.update(found.to_dict())
        rms = found.rms_um
        print(
            f"re-detected with {found.detector} on {found.frames} frames of {args.frames}: "
            + ("no bead compared" if math.isnan(rms) else f"RMS {rms:.4f} µm")
            + f" from the recorded positions, {found.missing} missing "
            f"({found.ms_per_frame:.1f} ms per frame)",
            file=out,
        )
    if args.calibrate:
        from tvflow.engine.calibration import fit_recording

        fit = fit_recording(recorded, arch=args.arch)
        summary.update(fit.to_dict())
        print(
            f"velocity factor fit: v = {fit.velocity_factor:.4g} ± {fit.sd:.2g} "
            f"({fit.steps_used} steps, {fit.residuals_used} bead displacements, residual "
            f"{fit.residual_rms_um:.3f} µm per axis; recorded model v = "
            f"{recorded.header['flow']['velocity_factor']:g})",
            file=out,
        )
    write_json(args.json, summary)
    return 0


def _read_frames(path: str):
    """The frames store, or a usage error naming it."""
    from tvflow.viz import RecordedFrames

    from ._cli import UsageError

    try:
        return RecordedFrames.read(path)
    except (ValueError, ImportError) as exc:
        raise UsageError(f"--frames {path}: {exc}") from None


def _redetect(recorded, frames, detector: str):
    """Detect again on each stored frame; compare with its step's recorded positions."""
    import numpy as np
    from tvflow.hardware import redetect

    row = {int(s["step"]): j for j, s in enumerate(recorded.steps)}
    use = [i for i in range(frames.count) if int(frames.step[i]) in row]
    lines = [row[int(frames.step[i])] for i in use]
    n = len(recorded.targets)
    fresh = np.array(
        [
            np.ones(n, bool)
            if recorded.steps[j].get("fresh") is None
            else np.array(recorded.steps[j]["fresh"], dtype=bool)
            for j in lines
        ]
    ).reshape(len(lines), n)
    pairs = ((frames.image(i), frames.pixel_to_sample[i]) for i in use)
    return redetect(pairs, recorded.observed[lines], fresh, detector=detector)
