"""The pieces of "mpc"'s search that need no controller state: the dose ladder, the
planned segment, aimed candidate paths, path Jacobians, Levenberg–Marquardt steps, a
segment's frames, the temperature mask and the pipelined batch size."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from ._decision import MPC_PATHS
from ._geometry import segment_distances
from ._temperature import HotZone, peak_rise

LADDER_MIN_FRACTION = 1.0 / 256.0
"""The shortest dose of the default ladder, as a fraction of the period's scans."""

TARGETED_FRACTION = 0.6
"""Share of the batch aimed at the particles with the largest errors."""

FD_STEP = 1e-3
"""[µm] Finite-difference step of the path Jacobian where the model has no step map."""

TEMPERATURE_FRAMES = 8
"""Frames per segment (besides start and end) where the temperature limit is checked."""

TEMPERATURE_MARGIN = 0.02
"""Relative margin "mpc" keeps below `max_temperature_rise`. It checks the limit at about
`TEMPERATURE_FRAMES` frames of each segment's prediction (contact-resolved with `[model]
contacts`, the default on hard spheres under a limit); between them the plant's frames
came up to 0.2 % hotter (1.0019 K under a 1 K limit, 3 × 3 approach, seed 1, points).
2 % is about 40 nm of distance at the hot zone's edge. It does not cover contacts the
prediction leaves out: with point predictions on hard spheres that seed reached 1.024 K."""

TEMPERATURE_POOL = 48
"""Under a temperature limit: batch candidates kept per dose for the along-segment check."""

TEMPERATURE_PER_DOSE = 4
"""Under a temperature limit: besides the best `TEMPERATURE_POOL`, each dose's best this
many are kept for the along-segment check. Far from the goal the full period wins every
place of the pool; where all of them heat a bead on the way, the step would stall."""

TEMPERATURE_SEGMENTS = 16
"""Most segments per period under a temperature limit (`segments` left out). The paths
must keep every bead outside their hot zone, so near the goal only their far field acts
on the beads they cannot reach (the centre of a 3 × 3 grid at 1 K): each segment gains
a fraction of a per cent, and a period holds many."""

TEMPERATURE_SEGMENT_GAIN = 1e-4
"""Under a temperature limit, a further segment must lower σ by this fraction."""

TEMPERATURE_LADDER_MIN_FRACTION = 1.0 / 2048.0
"""Under a temperature limit, the shortest dose of the default ladder (4 scans at 6700).
A path just outside a bead's hot zone moves it fast, so the small corrections the
goal's last micrometre needs take a few scans of it: with n / 256 (32 scans) it would
overshoot, and only far paths would be left."""

LM_DAMPING = (1.0, 8.0, 64.0, 512.0)
"""Damping factors tried at once in every Levenberg–Marquardt iteration (× λ)."""

MAX_SHIFT = 5.0
"""[µm] Largest centre move of one refinement step."""

MAX_TURN = 0.5
"""[rad] Largest angle change of one refinement step."""

_S = np.array([[0.0, -1.0], [1.0, 0.0]])


def dose_ladder(
    flow, period: float, min_fraction: float = LADDER_MIN_FRACTION
) -> list[tuple[float, int]]:
    """The default doses: the period's n scans, then powers of two down to n ·
    `min_fraction` (n / 256 by default).

    Returns [(duration s, scan count)], longest first. Powers of two are shared by every
    period (their step maps are reused) and compose: a dose of 2^j scans is two of 2^(j−1).
    """
    n_full = flow.scan_count(period)
    out = [(n_full / flow.scan_frequency, n_full)]
    j = math.floor(math.log2(max(n_full * 0.75, 1)))
    lo = max(1, math.ceil(n_full * min_fraction))
    while j >= 0 and 2**j >= lo:
        n = 2**j
        if n < n_full:
            out.append((n / flow.scan_frequency, n))
        j -= 1
    return out


@dataclass
class SegmentPlan:
    """One planned segment of "mpc": path (3,) [µm, µm, rad], rung (index into the
    controller's dose schedule), σ after it, predicted positions (N, 2) [µm]."""

    path: np.ndarray
    rung: int
    sigma: float
    final: np.ndarray


def aimed_candidates(
    rng, window, half_length: float, p, goal, count: int, *, hot: HotZone | None = None
) -> np.ndarray:
    """`count` candidate paths [cx µm, cy µm, θ rad], those inside `window` kept, shape
    (k, 3): part uniform in the window, part (`TARGETED_FRACTION`) aimed at the particles
    with the largest errors, chosen with probability ∝ |error|².

    Args:
        rng: a numpy Generator.
        window: (xmin, ymin, xmax, ymax) [µm] of the path centres.
        half_length: l [µm], the scan path's half length.
        p: positions [µm], shape (N, 2).
        goal: each particle's target [µm], shape (N, 2).
        count: paths drawn.
        hot: under a temperature limit, the path's `HotZone`: the aimed paths keep the
            particle they aim at just outside it.
    """
    x0, y0, x1, y1 = window
    l = half_length
    err = p - goal
    w = np.sum(err * err, axis=1)
    aimed = round(TARGETED_FRACTION * count) if w.sum() > 0 else 0
    uni = count - aimed
    rows = [
        np.column_stack(
            [
                rng.uniform(x0, x1, uni),
                rng.uniform(y0, y1, uni),
                rng.uniform(0.0, 2.0 * math.pi, uni),
            ]
        )
    ]
    if aimed:
        i = rng.choice(len(p), size=aimed, p=w / w.sum())
        phi = np.arctan2(err[i, 1], err[i, 0]) + rng.normal(0.0, 0.35, aimed)
        phi_e = phi.copy()  # along the error: a path along it pushes the particle back
        u = np.column_stack([np.cos(phi), np.sin(phi)])
        side = np.column_stack([-u[:, 1], u[:, 0]])
        along = rng.uniform(-1.2 * l, 1.2 * l, aimed)
        across = rng.normal(0.0, 2.0, aimed)
        # A third use the return flow: a parallel path 7–14 µm beside the particle,
        # scanned the other way.
        ret = rng.random(aimed) < 1.0 / 3.0
        across = np.where(ret, rng.choice([-1.0, 1.0], aimed) * rng.uniform(7, 14, aimed), across)
        phi = np.where(ret, phi + math.pi, phi)
        if hot is not None:
            # Under a temperature limit the particle must stay outside the path's hot
            # zone: half the aimed paths sit on the particle's axis beyond it, on the far
            # side from its target (the axial flow pushes it back), their cool end
            # towards it; half beside it in the return flow, scanned against the error.
            axial = rng.random(aimed) < 0.5
            phi = np.where(axial, phi_e, phi_e + math.pi)
            u = np.column_stack([np.cos(phi_e), np.sin(phi_e)])
            side = np.column_stack([-u[:, 1], u[:, 0]])
            gap = rng.uniform(0.5, 10.0, aimed)
            beside = rng.uniform(-l, l, aimed)
            along = np.where(axial, hot.axial + gap, beside)
            across = np.where(
                axial,
                rng.normal(0.0, 1.5, aimed),
                rng.choice([-1.0, 1.0], aimed) * (hot.offset(beside) + gap),
            )
        c = p[i] + along[:, None] * u + across[:, None] * side
        rows.append(np.column_stack([c, np.mod(phi, 2.0 * math.pi)]))
    paths = np.concatenate(rows)
    ok = (paths[:, 0] >= x0) & (paths[:, 0] <= x1) & (paths[:, 1] >= y0) & (paths[:, 1] <= y1)
    return paths[ok]


def path_jacobians(model, p, paths, n: int, final=None) -> tuple[np.ndarray, np.ndarray]:
    """Final positions (M, N, 2) after n scans of each of M paths, and their Jacobians
    ∂X_final/∂(cx, cy, θ), shape (M, N, 2, 3); `final`, where the caller has it already
    (M, N, 2), saves predicting it again (step-map models).

    X_f = c + R Φ(Rᵀ(p − c)); with J = ∂X_f/∂p (lab frame, from the map's spline),
    ∂X_f/∂c = I − J and ∂X_f/∂θ = S (X_f − c) − J S (p − c), S = [[0, −1], [1, 0]].
    Models without a step map ("exact", "table") get central differences instead.
    """
    M = len(paths)
    if getattr(model, "mode", None) != "map":
        # No step map to differentiate: central differences of the trajectories.
        h = np.array([FD_STEP, FD_STEP, FD_STEP / 10.0])
        probe = [paths]
        for k in range(3):
            e = np.zeros(3)
            e[k] = h[k]
            probe += [paths + e, paths - e]
        out = model.trajectories(p, np.concatenate(probe), scan_count=n)
        out = out.reshape(7, M, len(p), 2)
        jac = np.stack(
            [(out[1 + 2 * k] - out[2 + 2 * k]) / (2.0 * h[k]) for k in range(3)], axis=-1
        )
        return out[0], jac
    if final is None:
        final = model.trajectories(p, paths, scan_count=n)
    return final, path_blocks(p, paths, final, model.step_jacobian(p, paths, scan_count=n))


def path_blocks(p, paths, final, jl) -> np.ndarray:
    """∂X_final/∂(cx, cy, θ) (M, N, 2, 3) of M paths (M, 3) from p (N, 2), given their
    final positions (M, N, 2) and ∂X_final/∂p `jl` (M, N, 2, 2) (`path_jacobians`)."""
    M = len(paths)
    c = paths[:, None, :2]
    out = np.empty((M, len(p), 2, 3))
    out[..., :2] = np.eye(2) - jl
    rel = (p[None] - c) @ _S.T
    out[..., 2] = (final - c) @ _S.T - np.einsum("mnij,mnj->mni", jl, rel)
    return out


def segment_frames(model, schedule, p, path, n: int) -> list[np.ndarray]:
    """Positions (N, 2) at the start, at about `TEMPERATURE_FRAMES` points during, and
    at the end of n scans of `path`, by composing the smallest doses of `schedule`
    ([(duration s, scan count)])."""
    small = [m for _, m in schedule if m <= max(1, n // TEMPERATURE_FRAMES)]
    frames = [p]
    if small:
        m = max(small)
        q = p
        for _ in range(n // m):
            q = model.trajectories(q, path[None], scan_count=m)[0]
            frames.append(q)
    frames.append(model.trajectories(p, path[None], scan_count=n)[0])
    return frames


def cool_mask(flow, t_max: float, t_safe: float, positions, paths) -> np.ndarray:
    """Mask (C,) of `paths` (C, 3) that heat no particle above `t_max` [K] at `positions`
    [µm] ((N, 2), or (C, N, 2): each path's own); `t_safe` [µm] is the distance beyond
    which no path can (`_temperature.safe_distance`), so only nearer paths are computed."""
    pos = np.asarray(positions)
    l = flow.half_length
    if pos.ndim == 2:
        d = segment_distances(paths, pos, l)
    else:
        d = np.stack([segment_distances(paths[c : c + 1], pos[c], l)[0] for c in range(len(paths))])
    near = d < t_safe
    ok = np.ones(len(paths), dtype=bool)
    rows = np.flatnonzero(near.any(axis=1))
    if len(rows):
        sub = pos if pos.ndim == 2 else pos[rows]
        t = peak_rise(sub, paths[rows], flow)
        ok[rows] = np.max(t, axis=1) <= t_max
    return ok


PIPELINED_MPC_MAX_CANDIDATES = (256, 2048)
"""Range of mpc's default batch when pipelined (paths per segment)."""


def pipelined_mpc_budget(params, scan_time: float):
    """mpc's default budget sized so that planning the next step fits in one scan.

    Only the defaults are changed (a scenario that sets another `max_candidates` than
    mpc's default, or sets `segments`, keeps them): the batch is 2048 paths per second of
    scan time, rounded down to a power of two within `PIPELINED_MPC_MAX_CANDIDATES`. The
    number of segments is left to the decision's deadline (`ModelPredictive`).
    """
    changes: dict = {}
    if params.max_candidates in (None, MPC_PATHS):
        lo, hi = PIPELINED_MPC_MAX_CANDIDATES
        k = max(lo, min(hi, int(2048 * scan_time)))
        changes["max_candidates"] = 1 << (k.bit_length() - 1)
    return replace(params, **changes) if changes else params


def lm_trial_steps(jac, residual, lam, damp) -> np.ndarray:
    """Levenberg–Marquardt steps of M paths at L dampings at once, shape (M, L, 3).

    Each solves (H + λ·f·diag H) dx = −g with H = AᵀA, g = Aᵀr, for every damping
    factor f of `damp`; a step is shrunk to at most `MAX_SHIFT` µm and `MAX_TURN` rad.

    Args:
        jac: ∂X_final/∂(cx, cy, θ), shape (M, N, 2, 3).
        residual: X_final − goal [µm], shape (M, N, 2).
        lam: λ per path, shape (M,).
        damp: the damping factors, shape (L,).

    Raises:
        numpy.linalg.LinAlgError: a singular system.
    """
    M = len(jac)
    r = residual.reshape(M, -1)
    Mx = jac.reshape(M, -1, 3)
    H = np.einsum("mki,mkj->mij", Mx, Mx)
    g = np.einsum("mki,mk->mi", Mx, r)
    dH = np.einsum("mii->mi", H) + 1e-9
    # Systems (M, L, 3, 3): H + λ·f·diag(H).
    sys_ = H[:, None] + (lam[:, None, None] * damp[None, :, None])[..., None] * (
        dH[:, None, :, None] * np.eye(3)
    )
    dx = -np.linalg.solve(sys_, np.broadcast_to(g[:, None, :, None], (*sys_.shape[:2], 3, 1)))[
        ..., 0
    ]
    shrink = np.maximum(
        1.0,
        np.maximum(np.hypot(dx[..., 0], dx[..., 1]) / MAX_SHIFT, np.abs(dx[..., 2]) / MAX_TURN),
    )
    return dx / shrink[..., None]
