"""The JSON summary of a run (the `tvflow simulate --json` contract): `RunSummary.to_dict`."""

from __future__ import annotations

from dataclasses import replace

from ._records import RunSummary


def run_summary(
    result: RunSummary,
    *,
    seed: int | None = None,
    scenario: str | None = None,
    method: str | None = None,
    scan_length: float | None = None,
) -> dict:
    """``result.to_dict()``, with `seed`, `scenario` and `method` set where given.

    Kept for callers of the former API; `RunSummary.to_dict` documents the keys.
    """
    changes: dict[str, object] = {}
    if seed is not None:
        changes["seed"] = int(seed)
    if scenario is not None:
        changes["scenario"] = scenario
    if method is not None:
        changes["method"] = method
    if scan_length is not None:
        changes["scan_length"] = float(scan_length)
    return (replace(result, **changes) if changes else result).to_dict()  # type: ignore[arg-type]
