"""The paper's experiments (Figs. 3 and 4) on the simulated microscope, live in rerun.

The plant is `tvflow.hardware.SimMicroscope`: beads diffusing (D = 0.01 µm²/s), moved by a
TRUE flow 20 % slower than the controller's model, imaged by a simulated camera and found
again by the detector. The engine's `Runner` drives it as a `RigPlant` (frame → detection
→ tracking → decision → scan) on a virtual clock, charging a fixed decision time.

Where the hardware layer cannot be imported, the demo falls back to the engine's
`SimulatedSample` (diffusion plus Gaussian detection noise, no camera) and says so.
"""

from __future__ import annotations

import dataclasses
import math
import sys
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from tvflow.viz import ProgressSink

from ._args import demo_parser, kernel_mode, step_budget

TINY_CANDIDATES = 1024
"""--tiny: candidate paths per step."""

DECISION_TIME = 0.3
"""[s] charged per decision on the virtual clock (laser off, beads diffusing): fixed, so a
seeded run is reproducible; the paper's searches took < 1 s to 12 s."""

FALLBACK_DETECTION_NOISE = 0.05
"""[µm] per axis, the engine fallback's stand-in for detection error."""


@dataclass(frozen=True)
class Camera:
    """The simulated camera: (height, width) [px] and pixel size [µm]."""

    shape: tuple[int, int]
    pixel_size: float


@dataclass(frozen=True)
class ClosedLoopDemo:
    """One closed-loop demo.

    Attributes:
        name: the demo's name.
        figure: the paper's figure it reproduces.
        description: one paragraph for --help.
        scenario: scenario TOML (a `tvflow simulate` scenario).
        default_steps, tiny_steps: step budgets.
        camera, tiny_camera: the simulated camera (a coarser, smaller one with --tiny).
        views: optional () -> extra rerun blueprint views for the demo's plots.
    """

    name: str
    figure: str
    description: str
    scenario: str
    default_steps: int
    tiny_steps: int
    camera: Camera = Camera((1024, 1024), 0.162)
    tiny_camera: Camera = Camera((256, 256), 0.65)
    views: Callable | None = None


@dataclass(frozen=True, eq=False)
class LoopTrace:
    """What a closed-loop run did, one entry per step (the observation it started from).

    Attributes:
        plant: "simulated microscope" or the fallback's name.
        time: the rig clock at each observation [s], shape (K,).
        rms: TRUE RMS distance to the optimally assigned targets [µm], shape (K,).
        rms_seen: RMS of the positions the controller saw (detected, tracked) [µm], (K,).
        path_distance: centre of the applied scan path to the nearest particle [µm], (K,);
            NaN where no scan was applied.
        positions: true positions at each observation [µm], shape (K, N, 2).
        errors: true position − assigned target [µm], shape (K, N, 2).
        duration: scan duration of each step's path [s] (0 when none), (K,).
        stalled: steps that applied no scan.
        wall_time: [s] of the loop.
    """

    plant: str
    time: np.ndarray
    rms: np.ndarray
    rms_seen: np.ndarray
    path_distance: np.ndarray
    positions: np.ndarray
    errors: np.ndarray
    duration: np.ndarray
    stalled: int
    wall_time: float


def _errors(positions: np.ndarray, targets: np.ndarray) -> np.ndarray:
    from tvflow.engine import assign

    return positions - targets[np.asarray(assign(positions, targets))]


def _rms(err: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum(err**2, axis=-1))))


def _centre_distance(path, positions: np.ndarray) -> float:
    if path is None:
        return math.nan
    c = np.asarray(path, dtype=np.float64)[:2]
    return float(np.min(np.linalg.norm(positions - c, axis=1)))


def load_demo_scenario(demo: ClosedLoopDemo, args):
    """The demo's scenario with the command line's step budget (and --tiny search)."""
    from tvflow.engine import parse_scenario

    sc = parse_scenario(demo.scenario, source=f"{demo.name}.toml", name=demo.name)
    run = dataclasses.replace(
        sc.run, max_steps=step_budget(args, tiny=demo.tiny_steps, default=demo.default_steps)
    )
    ctl = sc.controller
    if args.tiny:
        ctl = dataclasses.replace(ctl, max_candidates=TINY_CANDIDATES, batch=256)
    return dataclasses.replace(sc, run=run, controller=ctl)


def _hardware():
    """(RigPlant, RigSettings, SimMicroscope, SimCameraSettings, Detector) or None."""
    try:
        from tvflow.hardware import (
            Detector,
            RigPlant,
            RigSettings,
            SimCameraSettings,
            SimMicroscope,
        )
    except ImportError:
        return None
    return RigPlant, RigSettings, SimMicroscope, SimCameraSettings, Detector


def _run_params(sc, *, predict: bool = True):
    """The demos' loop: the whole step budget, no early stop, a fixed decision time;
    predicted trajectories (`record_every`) only where `predict`."""
    from tvflow.engine import RunParams

    return RunParams(
        max_steps=sc.run.max_steps,
        stop_rms=0.0,
        max_stalled_steps=0,
        decision_time=DECISION_TIME,
        record_every=sc.run.record_every if predict else None,
    )


def run_closed_loop(demo: ClosedLoopDemo, args, sc, out) -> LoopTrace:
    """Run `sc` on the simulated microscope (or the fallback), logging to `out`."""
    from tvflow.engine import MemorySink, Runner, loop_setup

    setup = loop_setup(sc, seed=args.seed, mode=kernel_mode(args), arch=args.arch)
    progress = ProgressSink(sc.run.max_steps, label=demo.name)
    views = demo.views() if (demo.views and out.recording is not None) else ()
    hw = _hardware()
    if hw is None:
        return _run_fallback(sc, setup, out, views, progress)
    RigPlant, RigSettings, SimMicroscope, SimCameraSettings, Detector = hw
    cam = demo.tiny_camera if args.tiny else demo.camera
    from tvflow.viz import RerunRigSink

    sim = SimMicroscope(
        setup.positions,
        params=sc.true_flow,
        diffusion=sc.plant.diffusion,
        seed=int(setup.plant_seed.generate_state(1)[0]),
        clock="virtual",
        camera=SimCameraSettings(shape=cam.shape, pixel_size=cam.pixel_size),
        arch=args.arch,
    )
    memory = MemorySink()
    sinks: list = [memory, progress]
    if out.recording is not None:
        sinks.insert(0, RerunRigSink(out.recording, extra_views=views))
    plant = RigPlant(
        sim.camera,
        sim.scanner,
        bead_count=len(setup.targets),
        settings=RigSettings(period=sc.period),
        detector=Detector(sim.true_calibration),
        flow=sc.flow,
        clock=sim.clock,
        truth=lambda: sim.positions,
    )
    runner = Runner(
        plant,
        setup.controller,
        setup.targets,
        params=_run_params(sc, predict=out.recording is not None),
        sinks=sinks,
        seed=setup.seed,
    )
    try:
        summary = runner.run()
    finally:
        sim.close()
    return _trace(
        f"simulated microscope ({cam.shape[1]} × {cam.shape[0]} px camera, detection, tracking)",
        memory.records,
        setup.targets,
        summary,
    )


def _trace(plant: str, recs, targets, summary) -> LoopTrace:
    truth = [r.positions for r in recs]
    errors = np.array([_errors(p, targets) for p in truth]).reshape(len(recs), len(targets), 2)
    return LoopTrace(
        plant=plant,
        time=np.array([r.time for r in recs]),
        rms=np.array([_rms(e) for e in errors]),
        rms_seen=np.array([r.rms_observed for r in recs]),
        path_distance=np.array(
            [_centre_distance(r.decision.path if r.applied else None, r.positions) for r in recs]
        ),
        positions=np.array(truth).reshape(errors.shape),
        errors=errors,
        duration=np.array([r.decision.duration if r.applied else 0.0 for r in recs]),
        stalled=summary.stalled_steps,
        wall_time=summary.wall_time,
    )


def _run_fallback(sc, setup, out, views, progress) -> LoopTrace:
    from tvflow.engine import Runner, simulated_sample

    print(
        "  note: tvflow.hardware's simulated microscope is unavailable; running on the "
        "engine's SimulatedSample (diffusion + detection noise, no camera)",
        file=sys.stderr,
    )
    plant = dataclasses.replace(sc.plant, detection_noise=FALLBACK_DETECTION_NOISE)
    sample = simulated_sample(sc, setup, plant=plant)
    sinks = [*out.sinks(extra_views=views), progress]
    runner = Runner(
        sample,
        setup.controller,
        setup.targets,
        params=_run_params(sc),
        sinks=sinks,
        seed=setup.seed,
    )
    summary = runner.run()
    return _trace(
        f"engine SimulatedSample (fallback; detection noise {FALLBACK_DETECTION_NOISE} µm)",
        summary.records,
        setup.targets,
        summary,
    )


def describe(demo: ClosedLoopDemo, sc, args) -> None:
    """The demo's opening lines."""
    p = sc.controller
    print(f"tvflow demo {demo.name} ({demo.figure}): {sc.description}")
    print(
        f"  {p.method}, p = {p.required_improvement:g}, model v = {sc.flow.velocity_factor:g}, "
        f"true v = {sc.true_flow.velocity_factor:g}, Δt = {sc.period:g} s, "
        f"D = {sc.plant.diffusion:g} µm²/s, decision {DECISION_TIME:g} s, "
        f"{sc.run.max_steps} steps, {p.max_candidates} candidates, kernels: "
        f"{kernel_mode(args)} on {args.arch}"
    )
    sys.stdout.flush()


def held_checks(
    trace: LoopTrace,
    k,
    err,
    sigma: float,
    *,
    tiny: bool,
    converged_rms: float,
    precision_max: float,
) -> list:
    """The checks both closed-loop demos end with: in CI (`tiny`) only that the RMS fell;
    else converged below `converged_rms` [µm] and held with σ <= `precision_max` [µm]."""
    from tvflow.viz import Check

    if tiny:
        return [
            Check(
                "the RMS distance fell",
                trace.rms[-1] < trace.rms[0],
                f"{trace.rms[0]:.2f} → {trace.rms[-1]:.2f} µm",
            )
        ]
    return [
        Check(
            f"converged (true RMS ≤ {converged_rms:g} µm)",
            k is not None,
            "never" if k is None else f"step {k}",
        ),
        Check(
            f"held at the targets (σ ≤ {precision_max:g} µm per axis after convergence)",
            len(err) > 0 and sigma <= precision_max,
            f"σ = {sigma:.3f} µm",
        ),
    ]


def held_rows(trace: LoopTrace, k, held, sigma: float, *, paper: str) -> list[tuple[str, str]]:
    """The summary rows on holding: σ per axis over the held steps and the RMS while held.

    A run that never converged, or converged too late to hold (e.g. ``--tiny``), says so
    instead of printing ``σ = nan µm ... over 0 steps``.
    """
    if k is None or len(held) == 0:
        why = "the run never converged" if k is None else "no steps after convergence"
        return [("precision after convergence", f"not measured: {why} (paper: {paper})")]
    return [
        (
            "precision after convergence",
            f"σ = {sigma:.3f} µm per axis over {len(held)} steps (paper: {paper})",
        ),
        ("RMS while held (median)", f"{np.median(trace.rms[k:]):.3f} µm"),
    ]


def converged_at(rms: np.ndarray, threshold: float) -> int | None:
    """The first step whose true RMS is at most `threshold` [µm], or None."""
    hit = np.flatnonzero(np.asarray(rms) <= threshold)
    return int(hit[0]) if len(hit) else None


def parser(demo: ClosedLoopDemo):
    return demo_parser(demo.name, f"{demo.figure}: {demo.description}", steps=demo.default_steps)
