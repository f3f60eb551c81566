"""σ = γ·L + δ·V_LJ and the Hungarian assignment, against brute force and closed forms."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from tvflow.engine import ObjectiveParams, assign, min_pair_distance, objective, rms_distance
from tvflow.engine._assignment import MUNKRES_MAX_COUNT, assignment_cost
from tvflow.engine._objective import repulsion_energy


def _sigma_loops(pos, tgt, gamma, delta, two_d, eps):
    """Paper eqs. (5)–(7) written out with plain loops."""
    n = len(pos)
    L = math.sqrt(
        sum((pos[i][0] - tgt[i][0]) ** 2 + (pos[i][1] - tgt[i][1]) ** 2 for i in range(n)) / n
    )
    V = 0.0
    for i in range(n):
        for j in range(i + 1, n):
            r = math.dist(pos[i], pos[j])
            if r < two_d:
                V += 4 * eps * ((two_d / r) ** 12 - (two_d / r) ** 6)
    return gamma * L + delta * V


def test_sigma_matches_the_paper_equations_for_every_candidate():
    rng = np.random.default_rng(0)
    params = ObjectiveParams(
        rms_weight=0.023, repulsion_weight=1.0, critical_distance=8.8, well_depth=0.7
    )
    tgt = rng.uniform(-10, 10, (6, 2))
    cands = rng.uniform(-12, 12, (40, 6, 2))  # crowded: many pairs below 2d
    got = objective(cands, tgt, params)
    assert got.shape == (40,)
    want = [_sigma_loops(c.tolist(), tgt.tolist(), 0.023, 1.0, 8.8, 0.7) for c in cands]
    np.testing.assert_allclose(got, want, rtol=1e-12)


def test_rms_only_objective_is_gamma_times_rms():
    pos = np.array([[3.0, 4.0], [0.0, 0.0]])
    tgt = np.zeros((2, 2))
    # L = sqrt((25 + 0) / 2)
    assert rms_distance(pos, tgt) == pytest.approx(math.sqrt(12.5), rel=1e-15)
    assert objective(pos, tgt, ObjectiveParams()) == pytest.approx(0.023 * math.sqrt(12.5))


def test_repulsion_is_purely_repulsive_below_two_d():
    p = ObjectiveParams(repulsion_weight=1.0)

    def pair(r):
        return float(repulsion_energy(np.array([[0.0, 0.0], [r, 0.0]]), p))

    assert pair(8.8) == 0.0  # zero at 2d
    assert pair(9.5) == 0.0  # and beyond
    # 4ε[(2d/r)^12 − (2d/r)^6] at r = 2d / 2^(1/6) · 0.9 (inside the LJ minimum)
    r = 8.8 / 2 ** (1 / 6) * 0.9
    x = 8.8 / r
    assert pair(r) == pytest.approx(4 * (x**12 - x**6), rel=1e-13)
    rs = np.linspace(1.0, 8.79, 200)
    vals = np.array([pair(v) for v in rs])
    assert (vals > 0).all() and (np.diff(vals) < 0).all()  # positive, decreasing
    assert pair(0.0) == math.inf


def test_min_pair_distance_brute_force():
    rng = np.random.default_rng(1)
    pts = rng.uniform(-5, 5, (3, 7, 2))
    want = [min(math.dist(a, b) for a, b in itertools.combinations(c.tolist(), 2)) for c in pts]
    np.testing.assert_allclose(min_pair_distance(pts), want, rtol=1e-14)


@pytest.mark.parametrize(
    "field, value",
    [
        ("rms_weight", 0.0),
        ("rms_weight", -1.0),
        ("repulsion_weight", -0.1),
        ("critical_distance", 0.0),
        ("well_depth", math.nan),
        ("rms_weight", "1"),
    ],
)
def test_objective_params_validation_names_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        ObjectiveParams(**{field: value})


# ------------------------------------------------------------------ assignment
def _brute_force_cost(pos, tgt):
    n = len(pos)
    return min(
        sum(float(np.sum((pos[i] - tgt[perm[i]]) ** 2)) for i in range(n))
        for perm in itertools.permutations(range(n))
    )


@pytest.mark.parametrize("n", [1, 2, 3, 5, 7])
@pytest.mark.parametrize("solver", ["munkres", "scipy", "auto"])
def test_assignment_is_optimal_against_all_permutations(n, solver):
    rng = np.random.default_rng(n)
    for _ in range(3):
        pos = rng.uniform(-50, 50, (n, 2))
        tgt = rng.uniform(-20, 20, (n, 2))
        a = assign(pos, tgt, solver=solver)
        assert sorted(a.tolist()) == list(range(n))  # a permutation
        assert assignment_cost(pos, tgt, a) == pytest.approx(_brute_force_cost(pos, tgt), rel=1e-12)


@pytest.mark.parametrize("n", [9, MUNKRES_MAX_COUNT + 1, 25])
def test_munkres_and_scipy_reach_the_same_optimal_cost(n):
    rng = np.random.default_rng(100 + n)
    pos = rng.uniform(-60, 60, (n, 2))
    tgt = rng.uniform(-30, 30, (n, 2))
    c_m = assignment_cost(pos, tgt, assign(pos, tgt, solver="munkres"))
    c_s = assignment_cost(pos, tgt, assign(pos, tgt, solver="scipy"))
    assert c_m == pytest.approx(c_s, rel=1e-12)


def test_assignment_recovers_a_shuffled_identity():
    rng = np.random.default_rng(5)
    tgt = rng.uniform(-40, 40, (9, 2))
    perm = rng.permutation(9)
    pos = tgt[perm] + rng.normal(0, 0.1, (9, 2))  # particle i sits next to target perm[i]
    np.testing.assert_array_equal(assign(pos, tgt), perm)


def test_assignment_rejects_bad_input():
    with pytest.raises(ValueError, match="as many targets"):
        assign(np.zeros((3, 2)), np.zeros((2, 2)))
    with pytest.raises(ValueError, match="finite"):
        assign(np.array([[0.0, math.nan]]), np.zeros((1, 2)))
    with pytest.raises(ValueError, match="solver"):
        assign(np.zeros((1, 2)), np.zeros((1, 2)), solver="greedy")
