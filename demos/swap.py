"""Beyond the paper: two groups of labelled particles swap sides, with repulsion on.

Each particle has its own target ([targets] assign = "fixed"), so the groups must pass
through each other's place without two beads overlapping. The paper's random search
stalls on this; the default controller ("mpc": refined best-of-batch paths, several per
period, and a lookahead when no single step helps) solves it.

Run: ``tvflow demo swap`` (add ``--tiny`` for a seconds-long smoke test).
"""

from __future__ import annotations

from tvflow.viz import Check

from ._simulation_demo import SimulationDemo, rms_checks, run_simulation_demo

BEAD_DIAMETER = 3.0
"""[µm] two beads closer than this overlap."""

FINAL_RMS_MAX = 0.5
"""[µm] the swap is done when the RMS is below this."""


def _checks(result, initial, tiny):
    closest = float(result.min_pair_distance)
    return [
        *rms_checks(result, initial, tiny, final_max=FINAL_RMS_MAX, drop=0.95),
        Check(
            f"no two beads overlapped (closest pair ≥ {BEAD_DIAMETER:g} µm, at every frame)",
            closest >= BEAD_DIAMETER,
            f"closest pair {closest:.2f} µm",
        ),
    ]


DEMO = SimulationDemo(
    name="swap",
    figure="beyond the paper",
    description="two groups of four labelled particles swap sides with pair repulsion on, "
    "a hard alignment that random search does not solve",
    tiny_steps=4,
    checks=_checks,
)


def main(argv: list[str] | None = None) -> int:
    return run_simulation_demo(DEMO, argv)


if __name__ == "__main__":
    raise SystemExit(main())
