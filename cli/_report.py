"""The summary table `tvflow simulate` and `tvflow run` print: rows read from a run's JSON.

Reading the `--json` dict (not the result objects) keeps one table for every loop: the
simulated sample's keys (`stop_reason`, `final_rms_um`, ...) and the rig's (`reason`,
`overruns`, ...), whichever a summary has.
"""

from __future__ import annotations

import math
from typing import Any


def _num(summary: dict, key: str) -> float | None:
    v = summary.get(key)
    if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v):
        return float(v)
    return None


def summary_rows(summary: dict[str, Any]) -> list[tuple[str, str]]:
    """(quantity, value) rows of a run summary; keys a summary lacks are left out."""
    rows: list[tuple[str, str]] = []
    reason = summary.get("stop_reason", summary.get("reason"))
    if reason is not None:
        rows.append(("stopped by", str(getattr(reason, "value", reason))))
    steps = summary.get("steps")
    if steps is not None:
        stalled = summary.get("stalled_steps")
        rows.append(
            ("steps", f"{steps}" + ("" if stalled is None else f" ({stalled} without a scan)"))
        )
    rms = [
        x
        for x in summary.get("rms_true_history_um") or summary.get("rms_history_um") or ()
        if isinstance(x, (int, float)) and math.isfinite(x)
    ]
    final = _num(summary, "final_rms_um")
    if final is None and rms:
        final = float(rms[-1])
    if rms and final is not None:
        rows.append(("RMS distance to targets", f"{rms[0]:.2f} µm → {final:.3f} µm"))
    if "converged" in summary:
        rows.append(("converged", "yes" if summary["converged"] else "no"))
    closest = _num(summary, "min_pair_distance_um")
    if closest is not None:
        rows.append(("closest pair", f"{closest:.2f} µm"))
    ms = _num(summary, "decision_ms_median")
    if ms is not None:
        cand = _num(summary, "candidates_median")
        per = "" if cand is None else f" for {cand:g} candidates"
        rows.append(("decision time (median)", f"{ms:.1f} ms{per}"))
    for key, label in (("overruns", "overruns"), ("glitches", "glitches")):
        if summary.get(key) is not None:
            rows.append((label, str(summary[key])))
    warnings = summary.get("warning_count")
    if warnings:
        rows.append(("detection/tracking warnings", str(warnings)))
    sim = _num(summary, "sim_time_s")
    if sim is None:
        sim = _num(summary, "rig_time_s")
    wall = _num(summary, "wall_time_s")
    if sim is not None and wall is not None:
        rows.append(("time", f"{sim:.1f} s on the sample's clock, {wall:.1f} s wall"))
    return rows
