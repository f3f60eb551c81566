"""Where a fused decision's time goes (`benchmarks/kernels.py --sections fused`).

Per (N, C) case, on the best-of-batch controller's own candidates (its sampler, its
window): the engine's `decision_ms`; the sampler's draw; the locality order (what it
would cost: the decision sorts only where the far-field tail starts far out); the scoring
kernel alone (prepared arguments, wall and process CPU time: the kernel runs on every
core, the Python around it on one); the same kernel with the far-field tail switched off
(every pair looked up in the tables, as before the tail); and the share of
candidate–particle pairs the tail serves. Medians of `repeats` calls.
"""

from __future__ import annotations

import math
import resource
import time

import numpy as np


def _cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def _timed(fn, repeats: int) -> tuple[float, float]:
    """(median wall ms, median process CPU ms) of `repeats` calls of fn()."""
    wall, cpu = [], []
    for _ in range(repeats):
        c0, t0 = _cpu_s(), time.perf_counter()
        fn()
        wall.append(1e3 * (time.perf_counter() - t0))
        cpu.append(1e3 * (_cpu_s() - c0))
    return float(np.median(wall)), float(np.median(cpu))


def profile_case(model, ctl, positions, targets, n: int, weights: dict, repeats: int = 5):
    """One case's pieces [ms] (see the module docstring); `ctl` is a warmed-up
    best-of-batch controller whose batch is all C candidates."""
    from tvflow.kernels import _ti_stepmap_eval
    from tvflow.kernels._decide import LOCALITY_TAIL_FACTOR, locality_order

    C = int(ctl.params.batch)
    decision = float(
        np.median([ctl.propose(positions, targets).decision_ms for _ in range(repeats)])
    )
    p = np.ascontiguousarray(positions, dtype=float)
    goal = np.ascontiguousarray(targets, dtype=float)
    draw_ms, _ = _timed(lambda: ctl.sampler.draw(C, p, draw_budget=100 * C), repeats)
    paths = np.ascontiguousarray(ctl.sampler.draw(C, p, draw_budget=100 * C)[0][:, :3])
    order_ms, _ = _timed(lambda: locality_order(paths), repeats)
    cache = model._maps
    arrays, scans, tail = cache.map_set((n,))
    on = tail.to_numpy()
    off = on.copy()
    off[:, 0] = math.inf
    sorts = on[0, 0] > (LOCALITY_TAIL_FACTOR * cache.constants.table_box[0]) ** 2
    order = locality_order(paths) if sorts else None
    if order is None:
        order = np.arange(C, dtype=np.int32)
    w = np.array([weights["rms_weight"], 0.0, weights["critical_distance"], weights["well_depth"]])
    sigma = np.empty(C)
    c = cache.constants
    args = (p, paths, order, np.zeros(C, np.int32), goal, *arrays, scans, c.multipole, c.far)
    kernel = _timed(lambda: _ti_stepmap_eval.score(*args, on, w, 0, sigma), repeats)
    no_tail = _timed(lambda: _ti_stepmap_eval.score(*args, off, w, 0, sigma), repeats)
    d = p[None, :, :] - paths[:, None, :2]
    share = float(np.mean(np.sum(d**2, axis=-1) >= on[0, 0]))
    return {
        "decision_ms": decision,
        "sampling_ms": draw_ms,
        "locality_order_ms": order_ms,
        "kernel_ms": kernel[0],
        "kernel_cpu_ms": kernel[1],
        "kernel_no_tail_ms": no_tail[0],
        "kernel_no_tail_cpu_ms": no_tail[1],
        "outside_kernel_ms": decision - kernel[0],
        "tail_radius_um": math.sqrt(on[0, 0]),
        "tail_share": share,
        "sorted": bool(sorts),
        "repeats": repeats,
    }


HEADER = (
    f"{'N':>4s} {'C':>7s} {'decision':>8s} {'draw':>5s} {'order':>5s} {'kernel':>6s} "
    f"{'(CPU)':>6s} {'no tail':>7s} {'(CPU)':>6s} {'outside':>7s} {'tail share':>10s}"
)


def row_line(N: int, C: int, r: dict) -> str:
    """One printed line of the profile table (ms)."""
    return (
        f"{N:4d} {C:7d} {r['decision_ms']:8.1f} {r['sampling_ms']:5.1f} "
        f"{r['locality_order_ms']:5.1f} {r['kernel_ms']:6.1f} {r['kernel_cpu_ms']:6.1f} "
        f"{r['kernel_no_tail_ms']:7.1f} {r['kernel_no_tail_cpu_ms']:6.1f} "
        f"{r['outside_kernel_ms']:7.1f} {r['tail_share']:10.2f}"
    )
