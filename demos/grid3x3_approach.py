"""Fig. 2a/c: nine random particles approach a dense 3 × 3 grid (simulation, RMS objective).

Run: ``tvflow demo grid3x3-approach`` (add ``--tiny`` for a seconds-long smoke test).
"""

from __future__ import annotations

from ._simulation_demo import SimulationDemo, rms_checks, run_simulation_demo

FINAL_RMS_MAX = 2.0
"""[µm] "at the target": under a bead diameter (3 µm), a fifth of the 10 µm grid spacing."""


def _checks(result, initial, tiny):
    return rms_checks(result, initial, tiny, final_max=FINAL_RMS_MAX, drop=0.9)


DEMO = SimulationDemo(
    name="grid3x3-approach",
    figure="Fig. 2a/c",
    description="nine random particles approach a dense 3 × 3 grid (10 µm spacing) under the "
    "paper's random search on the RMS distance; deterministic simulation, v = 9, Δt = 3.35 s",
    tiny_steps=6,
    checks=_checks,
)


def main(argv: list[str] | None = None) -> int:
    return run_simulation_demo(DEMO, argv)


if __name__ == "__main__":
    raise SystemExit(main())
