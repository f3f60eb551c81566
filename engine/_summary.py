"""The JSON summary of a run (the `tvflow simulate --json` contract)."""

from __future__ import annotations

import math
import statistics

from ._loop import RunResult
from ._objective import min_pair_distance


def _finite(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def run_summary(
    result: RunResult, *, seed: int, scenario: str | None = None, method: str | None = None
) -> dict:
    """A JSON-ready dict of the run.

    Contract keys: converged, steps, stalled_steps, final_rms_um, rms_history_um (initial
    state first, one value per step after it), min_pair_distance_um (over the whole run,
    frames during the scans included; min_pair_distance_observed_um counts only the
    positions at the observations, as the paper's Fig. 2d/e),
    path_distance_history_um (per step; null when stalled), duration_history_s (per step;
    0 when stalled), decision_ms_median, candidates_median, seed. Non-finite values and
    medians of no steps are null.
    """
    recs = result.records
    decision_ms = [r.decision.decision_ms for r in recs]
    candidates = [r.decision.candidates_evaluated for r in recs]
    return {
        "scenario": scenario,
        "method": method,
        "seed": int(seed),
        "converged": bool(result.converged),
        "stop_reason": result.stop_reason,
        "steps": int(result.steps),
        "stalled_steps": int(result.stalled_steps),
        "final_rms_um": float(result.final_rms),
        "rms_history_um": [float(x) for x in result.rms_history],
        "objective_history": [float(r.objective) for r in recs],
        "min_pair_distance_um": _finite(result.min_pair_distance),
        "min_pair_distance_observed_um": _finite(
            min(
                [float(min_pair_distance(r.positions)) for r in recs]
                + [float(min_pair_distance(result.final_positions))]
            )
        ),
        "path_distance_history_um": [_finite(r.path_distance) for r in recs],
        "duration_history_s": [float(r.decision.duration) for r in recs],
        "decision_ms_history": decision_ms,
        "candidates_history": candidates,
        "decision_ms_median": statistics.median(decision_ms) if recs else None,
        "candidates_median": statistics.median(candidates) if recs else None,
        "sim_time_s": float(result.sim_time),
        "wall_time_s": float(result.wall_time),
        "final_positions_um": result.final_positions.tolist(),
    }
