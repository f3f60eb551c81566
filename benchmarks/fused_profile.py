"""Where a fused decision's time goes (`benchmarks/kernels.py --sections fused`).

Per (N, C) case, on the best-of-batch controller's own candidates (its sampler, its
window): the engine's `decision_ms`; the sampler's draw; one `score_candidates` call on
those candidates (the kernel and its few numpy steps; wall and process CPU time: the
kernel runs on every core, the Python around it on one); the same call with the
far-field tail switched off (every pair looked up in the tables, as before the tail);
and the share of candidate–particle pairs the tail serves. Medians of `repeats` calls.
"""

from __future__ import annotations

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
    C = int(ctl.params.batch)
    ms = [ctl.propose(positions, targets).decision_ms for _ in range(repeats)]
    p = np.ascontiguousarray(positions, dtype=float)
    goal = np.ascontiguousarray(targets, dtype=float)
    draw_ms, _ = _timed(lambda: ctl.sampler.draw(C, p, draw_budget=100 * C), repeats)
    paths = np.ascontiguousarray(ctl.sampler.draw(C, p, draw_budget=100 * C)[0][:, :3])

    def score(tail: bool):
        return model.score_candidates(
            p, paths, scan_counts=n, targets=goal, far_tail=tail, **weights
        )

    score(False)  # its kernel's first launch with an all-tables tail
    scored = _timed(lambda: score(True), repeats)
    tables = _timed(lambda: score(False), repeats)
    radius = model.far_tail_radius(n)
    d = p[None, :, :] - paths[:, None, :2]
    share = float(np.mean(np.sum(d**2, axis=-1) >= radius**2))
    return {
        "decision_ms": float(np.median(ms)),
        "sampling_ms": draw_ms,
        "score_ms": scored[0],
        "score_cpu_ms": scored[1],
        "score_no_tail_ms": tables[0],
        "score_no_tail_cpu_ms": tables[1],
        "outside_score_ms": float(np.median(ms)) - scored[0],
        "tail_radius_um": radius,
        "tail_share": share,
        "repeats": repeats,
    }


HEADER = (
    f"{'N':>4s} {'C':>7s} {'decision':>8s} {'draw':>5s} {'score':>6s} "
    f"{'(CPU)':>6s} {'no tail':>7s} {'(CPU)':>6s} {'outside':>7s} {'tail share':>10s}"
)


def row_line(N: int, C: int, r: dict) -> str:
    """One printed line of the profile table (ms)."""
    return (
        f"{N:4d} {C:7d} {r['decision_ms']:8.1f} {r['sampling_ms']:5.1f} "
        f"{r['score_ms']:6.1f} {r['score_cpu_ms']:6.1f} "
        f"{r['score_no_tail_ms']:7.1f} {r['score_no_tail_cpu_ms']:6.1f} "
        f"{r['outside_score_ms']:7.1f} {r['tail_share']:10.2f}"
    )
