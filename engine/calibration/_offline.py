"""Offline calibration: fit the velocity factor v to a recorded run.

Every recorded step k with a scan gives the observed positions x_k, the scan program
applied (paths and scan counts), and the observed positions x_{k+1} at the next frame.
The fit is nonlinear least squares over v,

    min_v  Σ_k Σ_i ‖x_{k+1,i} − Φ_v(x_{k,i}; program_k)‖²,

by Gauss–Newton on the scan-by-scan trajectories (per-scan table model, ∂Φ/∂v by a
forward difference), over every particle the scan moved measurably, with particles that
were not freshly detected at either frame left out and residuals beyond `gate` robust
standard deviations (median absolute deviation) dropped. The reported standard deviation
is the Gauss–Newton one, σ̂ / √(Σ s²), with σ̂² the residual variance of the fit (so it
does not rely on knowing D or the detection noise).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np
from tvflow.core import finite_real

from ._errors import VelocityCalibrationError
from ._predictor import ScanPredictor


@dataclass(frozen=True, eq=False)
class CalibrationStep:
    """One recorded step, for the fit.

    Attributes:
        start: observed positions the step started from [µm], shape (N, 2).
        end: observed positions at the next frame [µm], shape (N, 2).
        program: ((path (3,), scan_count), ...) applied in order; () when idle.
        valid: (N,) bool, False for beads not freshly detected at either frame; None = all.
    """

    start: np.ndarray
    end: np.ndarray
    program: tuple[tuple[np.ndarray, int], ...]
    valid: np.ndarray | None = None


@dataclass(frozen=True)
class VelocityFit:
    """The result of `fit_velocity_factor`.

    Attributes:
        velocity_factor: the fitted v.
        sd: its standard deviation.
        steps_used: recorded steps that informed the fit.
        residuals_used: particle residuals (2-D) in the final fit.
        residual_rms_um: RMS of the final residuals per axis [µm].
        iterations: Gauss–Newton iterations.
        converged: whether the last iteration moved v by less than the tolerance.
    """

    velocity_factor: float
    sd: float
    steps_used: int
    residuals_used: int
    residual_rms_um: float
    iterations: int
    converged: bool

    def to_dict(self) -> dict:
        """The `--json` keys (`velocity_factor_fit`, `velocity_factor_fit_sd`, ...)."""
        return {
            "velocity_factor_fit": self.velocity_factor,
            "velocity_factor_fit_sd": self.sd,
            "velocity_factor_fit_steps": self.steps_used,
            "velocity_factor_fit_residuals": self.residuals_used,
            "velocity_factor_fit_residual_rms_um": self.residual_rms_um,
            "velocity_factor_fit_iterations": self.iterations,
            "velocity_factor_fit_converged": self.converged,
        }


def fit_velocity_factor(
    steps: Iterable[CalibrationStep],
    model,
    *,
    initial: float | None = None,
    min_displacement: float = 0.1,
    gate: float = 4.0,
    tolerance: float = 1e-4,
    max_iterations: int = 30,
) -> VelocityFit:
    """Fit v to recorded steps (see the module docstring).

    Args:
        steps: `CalibrationStep`s.
        model: a `FlowModel` with the rig's flow parameters (its v is the default start).
        initial: the starting v; None = `model.params.velocity_factor`.
        min_displacement: [µm] a particle counts where the model (at the starting v)
            predicts it moves at least this far.
        gate: residuals beyond this many robust standard deviations are dropped.
        tolerance: stop when an iteration moves v by less than this fraction.
        max_iterations: the most Gauss–Newton iterations.
    """
    data = [s for s in steps if s.program]
    if not data:
        raise VelocityCalibrationError("the recording has no step with a scan: nothing to fit v to")
    start = model.params.velocity_factor if initial is None else initial
    v = finite_real("initial velocity factor", start, lo=0, lo_open=True)
    predictor = ScanPredictor(model, cache_size=4)
    starts, ends, masks, programs = _step_arrays(data)
    # Which particles the scans move measurably (judged once, at the starting v).
    for k, (x0, prog) in enumerate(zip(starts, programs, strict=True)):
        ok = masks[k]
        if ok.any():
            moved = np.zeros(len(x0), dtype=bool)
            p = predictor.apply(x0[ok], prog, velocity_factor=v)
            moved[ok] = np.hypot(*(p - x0[ok]).T) >= min_displacement
            masks[k] = ok & moved
    if not any(m.any() for m in masks):
        raise VelocityCalibrationError(
            f"no particle was moved by at least {min_displacement:g} µm by a scan: "
            "nothing to fit v to"
        )
    fit = _FitData(predictor, starts, ends, masks, programs)
    v, iterations, converged = _gauss_newton(fit, v, gate, tolerance, max_iterations)
    r, sens, owner = fit.gated(v, gate)
    info = float(sens @ sens)
    sigma = math.sqrt(float(r @ r) / max(len(r) - 1, 1))
    used_steps = len({int(o) // _STEP_ID for o in owner.tolist()})
    return VelocityFit(
        velocity_factor=float(v),
        sd=float(sigma / math.sqrt(info)) if info > 0 else math.inf,
        steps_used=used_steps,
        residuals_used=len(r) // 2,
        residual_rms_um=float(sigma),
        iterations=iterations,
        converged=converged,
    )


def _step_arrays(data: Sequence[CalibrationStep]):
    """(starts, ends, masks, programs): each step's positions [µm] (N, 2) as floats, the
    beads fit for the fit (finite at both frames and valid), and its program as a list."""
    starts, ends, masks, programs = [], [], [], []
    for s in data:
        x0 = np.asarray(s.start, dtype=np.float64)
        x1 = np.asarray(s.end, dtype=np.float64)
        if x0.shape != x1.shape or x0.ndim != 2 or x0.shape[1] != 2:
            raise ValueError(f"a recorded step has positions of shapes {x0.shape} and {x1.shape}")
        ok = np.isfinite(x0).all(1) & np.isfinite(x1).all(1)
        if s.valid is not None:
            ok &= np.asarray(s.valid, dtype=bool)
        starts.append(x0)
        ends.append(x1)
        masks.append(ok)
        programs.append(list(s.program))
    return starts, ends, masks, programs


@dataclass(frozen=True, eq=False)
class _FitData:
    """The fit's steps: the predictor, start and end positions [µm], the beads used
    (masks) and the programs, one entry per step."""

    predictor: ScanPredictor
    starts: list
    ends: list
    masks: list
    programs: list

    def gated(self, v: float, gate: float):
        """Residuals, sensitivities and owners at `v`, gated (`_gated`)."""
        res, sens, owner = _linearise(
            self.predictor, self.starts, self.ends, self.masks, self.programs, v
        )
        return _gated(res, sens, owner, gate)


def _gauss_newton(fit: _FitData, v: float, gate: float, tolerance: float, max_iterations: int):
    """(v, iterations, converged): Gauss–Newton from `v` on the gated residuals of `fit`,
    each step at least 0.2 v."""
    converged = False
    iterations = 0
    for iterations in range(1, max_iterations + 1):  # noqa: B007
        r, sens, _ = fit.gated(v, gate)
        info = float(sens @ sens)
        if info <= 0:
            raise VelocityCalibrationError("the recorded scans carry no information on v")
        v_new: float = max(v + float(sens @ r) / info, 0.2 * v)
        change = abs(v_new - v)
        v = v_new
        if change <= tolerance * v:
            converged = True
            break
    return v, iterations, converged


_STEP_ID = 1_000_000
"""Owner ids of residual rows: step index × this + particle index."""


def _gated(res, sens, owner, gate: float):
    """The rows whose particle has no axis beyond `gate` robust standard deviations."""
    scale = 1.4826 * float(np.median(np.abs(res))) if len(res) else 0.0
    if scale == 0:
        return res, sens, owner
    bad = np.unique(owner[np.abs(res) > gate * scale])
    rows = ~np.isin(owner, bad)
    return res[rows], sens[rows], owner[rows]


def _linearise(predictor, starts, ends, masks, programs, v: float):
    """Residuals, sensitivities (both flattened axes) and an owner id per row."""
    res, sens, owner = [], [], []
    for k, (x0, x1, m, prog) in enumerate(zip(starts, ends, masks, programs, strict=True)):
        if not m.any():
            continue
        p, s = predictor.predict(x0[m], program=prog, velocity_factor=v)
        res.append((x1[m] - p).reshape(-1))
        sens.append(s.reshape(-1))
        ids = k * _STEP_ID + np.flatnonzero(m)
        owner.append(np.repeat(ids, 2))
    return np.concatenate(res), np.concatenate(sens), np.concatenate(owner)


def steps_from_records(records: Sequence) -> list[CalibrationStep]:
    """`CalibrationStep`s from consecutive step records (objects or dicts).

    Each record needs the observed positions (`observed` / ``observed_um``) and its
    decision (`decision` with `.segments` or `.path` and `.scan_count`; for dicts,
    ``decision.segments`` with ``centre``, ``angle``, ``scan_count``); `fresh` /
    ``fresh`` where present. The end of step k is the observation of step k+1; pass
    the final observation as a last record with only ``observed`` to use the last step.
    """
    out: list[CalibrationStep] = []
    for a, b in itertools.pairwise(records):
        x0 = _get(a, "observed", "observed_um")
        x1 = _get(b, "observed", "observed_um")
        if x0 is None or x1 is None:
            continue
        f0 = _get(a, "fresh", "fresh")
        f1 = _get(b, "fresh", "fresh")
        valid = None
        if f0 is not None or f1 is not None:
            n = len(np.asarray(x0))
            valid = np.ones(n, dtype=bool)
            for f in (f0, f1):
                if f is not None:
                    valid &= np.asarray(f, dtype=bool)
        applied = _get(a, "applied", None)
        program = () if applied is False else tuple(_program_of(a))
        out.append(
            CalibrationStep(
                start=np.asarray(x0, dtype=np.float64),
                end=np.asarray(x1, dtype=np.float64),
                program=program,
                valid=valid,
            )
        )
    return out


def _get(obj, attr: str, key: str | None):
    if isinstance(obj, dict):
        if key is None:
            return None
        v = obj.get(key)
        if v is None and isinstance(obj.get("decision"), dict):
            v = obj["decision"].get(key)
        return v
    return getattr(obj, attr, None)


def _program_of(record) -> list[tuple[np.ndarray, int]]:
    from ._predictor import scan_program

    if not isinstance(record, dict):
        return scan_program(record.decision)
    d = record.get("decision") or {}
    prog = []
    for seg in d.get("segments") or ():
        n = int(seg.get("scan_count") or 0)
        if n >= 1:
            c = seg["centre"]
            prog.append((np.array([c[0], c[1], seg["angle"]], dtype=np.float64), n))
    return prog


def steps_from_recording(recorded) -> list[CalibrationStep]:
    """`CalibrationStep`s of a `RecordedRun` (`tvflow simulate|run --record`).

    Step k runs from its observation to step k+1's (the last to the end line's final
    observation); every recorded segment is applied in order; beads not freshly detected
    at either frame are left out.
    """
    out: list[CalibrationStep] = []
    steps = recorded.steps
    for k, line in enumerate(steps):
        if not recorded.applied[k]:
            continue
        program = tuple(_program_of(line))
        if not program:
            continue
        valid = None
        for fresh in (line.get("fresh"), steps[k + 1].get("fresh") if k + 1 < len(steps) else None):
            if fresh is not None:
                f = np.asarray(fresh, dtype=bool)
                valid = f if valid is None else valid & f
        out.append(
            CalibrationStep(
                start=recorded.observed[k],
                end=recorded.next_observed[k],
                program=program,
                valid=valid,
            )
        )
    return out


def fit_recording(recorded, *, arch: str = "cpu") -> VelocityFit:
    """Fit v to a `RecordedRun` with its recorded flow parameters (`tvflow replay
    --calibrate`); the recorded model's v is the starting point."""
    from tvflow.kernels import FlowParams

    from .._models import flow_model

    flow = FlowParams(**recorded.header["flow"])
    model = flow_model(flow, mode="table", arch=arch)
    return fit_velocity_factor(steps_from_recording(recorded), model)
