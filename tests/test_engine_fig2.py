"""Paper Fig. 2 with the built-in scenarios, 10 seeds each (slow, but run in CI).

These are the full built-ins (v = 9, Δt = 3.35 s, 177.6 µm window, full budgets), not
reduced copies. The controller predicts with the kernels' "map" mode (the whole step
tabulated, ~100× faster per candidate once built and disk-cached); the plant still moves the
particles scan by scan. `test_map_mode_makes_the_table_mode_decisions` checks that the
substitution changes no decision.
"""

from __future__ import annotations

import numpy as np
import pytest
from tvflow.engine import load_scenario, simulate_scenario

SEEDS = range(10)
MODE = "map"
BEAD_DIAMETER = 3.0  # µm


@pytest.fixture(scope="module")
def approach_runs():
    sc = load_scenario("grid3x3-approach")
    return sc, [simulate_scenario(sc, seed=s, mode=MODE) for s in SEEDS]


@pytest.mark.slow
def test_grid3x3_approach_converges_for_10_of_10_seeds(approach_runs):
    sc, runs = approach_runs
    for seed, r in zip(SEEDS, runs, strict=True):
        assert r.converged, (
            f"seed {seed}: {r.stop_reason} after {r.steps} steps, RMS {r.final_rms:.2f} µm"
        )
        assert r.steps <= sc.run.max_steps
        assert r.final_rms < sc.run.stop_rms
        assert r.rms_history[0] > 10 * sc.run.stop_rms  # it had somewhere to go


@pytest.mark.slow
def test_without_repulsion_some_pair_comes_closer_than_a_bead(approach_runs):
    _, runs = approach_runs
    closest = [r.min_pair_distance for r in runs]
    assert min(closest) < BEAD_DIAMETER, closest  # paper Fig. 2d


@pytest.mark.slow
def test_with_repulsion_no_pair_comes_closer_than_a_bead():
    sc = load_scenario("grid3x3-repulsion")
    closest = []
    for seed in SEEDS:
        r = simulate_scenario(sc, seed=seed, mode=MODE)
        # during the scans too: the plant samples every trajectory
        closest.append(r.min_pair_distance)
        observed = min(
            float(np.min(np.hypot(*(p[:, None] - p[None]).T)[np.triu_indices(9, 1)]))
            for p in [rec.positions for rec in r.records]
        )
        assert observed >= r.min_pair_distance - 1e-9
    assert min(closest) >= BEAD_DIAMETER, closest  # paper Fig. 2e


def test_map_mode_makes_the_table_mode_decisions():
    """The first steps of grid3x3-approach, predicted by "map" and by "table" mode."""
    from dataclasses import replace

    sc = load_scenario("grid3x3-approach")
    sc = replace(sc, run=replace(sc.run, max_steps=8))
    table = simulate_scenario(sc, seed=3, mode="table")
    mapped = simulate_scenario(sc, seed=3, mode=MODE)
    assert table.steps == mapped.steps == 8
    for a, b in zip(table.records, mapped.records, strict=True):
        assert a.decision.accepted_index == b.decision.accepted_index
        np.testing.assert_array_equal(a.decision.path, b.decision.path)
        np.testing.assert_allclose(
            a.decision.predicted_positions, b.decision.predicted_positions, atol=1e-3
        )
    np.testing.assert_allclose(table.final_positions, mapped.final_positions, atol=1e-3)  # 1 nm
