"""Beyond the paper (issue 20): stages. Nine random beads form a 3 × 3 grid, then a ring,
then a line; each stage is held 20 steps once reached (RMS ≤ 1 µm) before the next begins.
rerun shows the stage changes (``stages``) and each step's targets (``targets/placed``).

Run: ``tvflow demo assemble`` (add ``--tiny`` for a seconds-long smoke test).
"""

from __future__ import annotations

from tvflow.viz import Check

from ._simulation_demo import SimulationDemo, run_simulation_demo

STAGES = ("3 × 3 grid", "ring", "line")


def _checks(result, initial, tiny):
    stages = [r.goal.stage for r in result.records if r.goal is not None]
    reached = max(stages, default=0)
    first = float(result.records[0].rms) if result.records else initial
    final = float(result.final_rms)
    if tiny:
        return [
            Check(
                "the RMS distance to the first stage fell",
                final < first,
                f"{first:.2f} → {final:.2f} µm",
            )
        ]
    return [
        Check(
            "the stages came in order",
            stages == sorted(stages),
            " → ".join(STAGES[: reached + 1]),
        ),
        Check(
            "every stage was reached and held (the run converged)",
            bool(result.converged),
            f"{result.stop_reason} after {result.steps} steps, last stage {STAGES[reached]}",
        ),
    ]


DEMO = SimulationDemo(
    name="assemble",
    figure="stages",
    description="nine random beads assemble a 3 × 3 grid, a ring and a line in turn (stages, "
    "each reached below 1 µm RMS and held 20 steps); mpc, v = 9, Δt = 3.35 s",
    tiny_steps=4,
    checks=_checks,
)


def main(argv: list[str] | None = None) -> int:
    return run_simulation_demo(DEMO, argv)


if __name__ == "__main__":
    raise SystemExit(main())
