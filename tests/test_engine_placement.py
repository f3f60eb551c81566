"""Free placement against brute force: every permutation × scipy's Procrustes solutions."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from tvflow.core import Placement, ring_positions
from tvflow.engine.goals import place, placed_points


def _brute_translate(p, q, anchor, w):
    """min over permutations and centres of the cost, centre by scipy's minimiser."""
    from scipy.optimize import minimize

    best = math.inf
    for perm in itertools.permutations(range(len(p))):
        qq = q[list(perm)] - q.mean(axis=0)

        def cost(c, qq=qq):
            d = p - qq - c
            e = c - anchor
            return float(np.sum(d * d) + w * len(p) * e @ e)

        res = minimize(
            cost,
            p.mean(axis=0),
            method="Nelder-Mead",
            options={"xatol": 1e-10, "fatol": 1e-12, "maxiter": 4000},
        )
        best = min(best, float(res.fun))
    return best


def _brute_rigid(p, q):
    """min over permutations of the proper-rotation Procrustes cost, each by scipy's
    Rotation.align_vectors in 3-D (points lifted to z = 0, plus a z-axis pair so that an
    in-plane mirror — a 3-D half turn about an in-plane axis — cannot win)."""
    from scipy.spatial.transform import Rotation

    pc = p - p.mean(axis=0)
    best = math.inf
    for perm in itertools.permutations(range(len(p))):
        qc = q[list(perm)] - q.mean(axis=0)
        a = np.column_stack([pc, np.zeros(len(p))])
        b = np.column_stack([qc, np.zeros(len(p))])
        # A heavy z vector pins the rotation axis to z.
        a = np.vstack([a, [0.0, 0.0, 1.0]])
        b = np.vstack([b, [0.0, 0.0, 1.0]])
        weights = np.r_[np.ones(len(p)), 1e6]
        rot, _ = Rotation.align_vectors(a, b, weights=weights)
        placed = rot.apply(b[:-1])[:, :2]
        best = min(best, float(np.sum((pc - placed) ** 2)))
    return best


@pytest.mark.parametrize("seed", range(6))
def test_rigid_placement_finds_the_brute_force_optimum(seed):
    rng = np.random.default_rng(seed)
    q = rng.uniform(-10, 10, (5, 2))
    p = rng.uniform(-30, 30, (5, 2))
    got = place(p, q, placement="rigid")
    assert got.cost == pytest.approx(_brute_rigid(p, q), rel=1e-9, abs=1e-9)
    # The record is self-consistent: targets are the placed points in assigned order.
    np.testing.assert_allclose(got.targets, got.points[got.assignment], rtol=0, atol=1e-12)
    np.testing.assert_allclose(got.points, placed_points(q, got.centre, got.rotation), atol=1e-12)
    assert sorted(got.assignment.tolist()) == list(range(5))


@pytest.mark.parametrize("seed", range(4))
def test_translate_placement_with_an_anchor_matches_brute_force(seed):
    rng = np.random.default_rng(100 + seed)
    q = rng.uniform(-10, 10, (4, 2))
    p = rng.uniform(-30, 30, (4, 2))
    anchor = rng.uniform(-20, 20, 2)
    for w in (0.0, 0.7):
        got = place(p, q, placement="translate", anchor=anchor, anchor_weight=w)
        assert got.rotation == 0.0
        assert got.cost == pytest.approx(_brute_translate(p, q, anchor, w), rel=1e-7)


def test_kabsch_angle_agrees_with_orthogonal_procrustes():
    from scipy.linalg import orthogonal_procrustes

    rng = np.random.default_rng(7)
    q = rng.uniform(-10, 10, (9, 2))
    theta = 1.234
    rot = np.array([[math.cos(theta), -math.sin(theta)], [math.sin(theta), math.cos(theta)]])
    p = (q - q.mean(0)) @ rot.T + np.array([40.0, -5.0]) + rng.normal(0, 0.3, (9, 2))
    got = place(p, q, placement="rigid", fixed_assignment=True)
    r, _ = orthogonal_procrustes(q - q.mean(0), p - p.mean(0))  # q @ r ≈ p
    assert np.linalg.det(r) > 0
    assert got.rotation == pytest.approx(math.atan2(r[0, 1], r[0, 0]), abs=1e-12)
    np.testing.assert_allclose(got.centre, p.mean(0), atol=1e-12)


def test_a_moved_and_rotated_copy_is_recovered_exactly():
    q = ring_positions(7, 12.0, (3.0, 4.0))
    theta = -0.4
    perm = np.random.default_rng(1).permutation(7)
    p = placed_points(q, (50.0, 20.0), theta)[perm]
    got = place(p, q, placement="rigid")
    assert got.cost == pytest.approx(0.0, abs=1e-18)
    np.testing.assert_allclose(got.targets, p, atol=1e-12)


def test_fixed_placement_is_the_plain_assignment():
    q = np.array([[0.0, 0.0], [10.0, 0.0], [0.0, 10.0]])
    p = q[[2, 0, 1]] + 100.0
    got = place(p, q, placement=Placement.FIXED)
    np.testing.assert_allclose(got.points, q)
    np.testing.assert_array_equal(got.assignment, [2, 0, 1])


def test_the_anchor_pulls_the_centre_proportionally():
    q = ring_positions(4, 5.0)
    p = ring_positions(4, 5.0, (20.0, 0.0))
    got = place(p, q, placement="translate", anchor=(0.0, 0.0), anchor_weight=1.0)
    np.testing.assert_allclose(got.centre, [10.0, 0.0], atol=1e-12)


def test_ring_positions_are_on_the_circle_and_evenly_spaced():
    pts = ring_positions(6, 10.0, (1.0, -2.0))
    np.testing.assert_allclose(np.hypot(pts[:, 0] - 1.0, pts[:, 1] + 2.0), 10.0, rtol=1e-14)
    side = np.hypot(*np.diff(np.vstack([pts, pts[:1]]), axis=0).T)
    np.testing.assert_allclose(side, 10.0, rtol=1e-12)  # a hexagon's side is its radius
    np.testing.assert_allclose(pts[0], [11.0, -2.0])


def test_bad_placement_names_the_choices():
    with pytest.raises(ValueError, match=r"placement must be one of 'fixed'.*'rigid'"):
        place(np.zeros((1, 2)), np.zeros((1, 2)), placement="rigd")
    with pytest.raises(ValueError, match=r"did you mean 'rigid'\?"):
        place(np.zeros((1, 2)), np.zeros((1, 2)), placement="rigd")
    with pytest.raises(ValueError, match=r"^anchor_weight must be >= 0, got -1\.0$"):
        place(np.zeros((1, 2)), np.zeros((1, 2)), placement="translate", anchor_weight=-1.0)


def test_a_zone_refuses_a_bad_radius_and_heat_limit_naming_unit_and_value():
    from tvflow.core import Zone

    with pytest.raises(ValueError, match=r"^zone.circle.radius must be > 0 µm, got 0$"):
        Zone(centre=(0.0, 0.0), radius=0, keep_out=True)
    with pytest.raises(ValueError, match=r"^zone.max_temperature_rise must be > 0 K, got -1.0$"):
        Zone(centre=(0.0, 0.0), radius=1.0, max_temperature_rise=-1.0)


def test_aligning_a_goal_onto_outcomes_is_the_labelled_placement():
    from tvflow.engine._alignment import AlignedGroup, align_goal

    rng = np.random.default_rng(3)
    goal = rng.uniform(-10, 10, (5, 2))
    outcomes = rng.uniform(-30, 30, (4, 5, 2))
    group = AlignedGroup(
        np.arange(1, 5), rigid=True, anchor=np.array([2.0, 1.0]), anchor_weight=0.5
    )
    got = align_goal(outcomes, goal, (group,))
    assert got.shape == (4, 5, 2)
    for k in range(4):
        want = place(
            outcomes[k, 1:],
            goal[1:],
            placement="rigid",
            fixed_assignment=True,
            anchor=(2.0, 1.0),
            anchor_weight=0.5,
        )
        np.testing.assert_allclose(got[k, 1:], want.targets, atol=1e-12)
        np.testing.assert_allclose(got[k, 0], goal[0])  # outside the group: unchanged


def _scan_rigid(p, q, angles=7200):
    """The rigid optimum for patterns too big for every permutation: scipy's Hungarian
    at each of `angles` evenly spaced angles, then each distinct assignment's proper
    Procrustes optimum (SVD); the global optimum's assignment is the Hungarian one at its
    own angle, so a fine enough scan meets it."""
    from scipy.optimize import linear_sum_assignment

    pc = p - p.mean(axis=0)
    qc = q - q.mean(axis=0)
    seen, best = set(), math.inf
    for th in np.linspace(0.0, 2.0 * math.pi, angles, endpoint=False):
        rot = np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
        cost = np.sum((pc[:, None, :] - (qc @ rot.T)[None]) ** 2, axis=-1)
        perm = tuple(linear_sum_assignment(cost)[1].tolist())
        if perm in seen:
            continue
        seen.add(perm)
        u, _, vt = np.linalg.svd(qc[list(perm)].T @ pc)
        d = np.diag([1.0, np.sign(np.linalg.det(u @ vt))])
        r = u @ d @ vt  # proper rotation: qc[perm] @ r ≈ pc
        best = min(best, float(np.sum((pc - qc[list(perm)] @ r) ** 2)))
    return best


@pytest.mark.parametrize("half", [15.0, 66.6])
def test_rigid_placement_of_a_3x3_grid_is_the_scanned_optimum(half):
    """The bar's case: 9 beads, 3 × 3 grid of 10 µm, starts in a 30 µm square (the pattern's
    size) and in a 133 µm square: the restarts and alternation reach the global optimum
    (eight restarts did not: seed 8 of the 30 µm square ended at 1.11× the cost)."""
    from tvflow.engine import LayoutGrid

    q = LayoutGrid(3, 3, 10.0).positions()
    for seed in range(12):
        p = np.random.default_rng(seed).uniform(-half, half, (9, 2))
        got = place(p, q, placement="rigid")
        assert got.cost == pytest.approx(_scan_rigid(p, q), rel=1e-9, abs=1e-9), seed


def _held_cost(p, q, centre, rotation):
    """Σ |p − placed|² of a given placement under its best assignment, by every
    permutation (the reference for `replace_held`)."""
    pts = placed_points(q, centre, rotation)
    return min(
        float(np.sum((p - pts[list(perm)]) ** 2)) for perm in itertools.permutations(range(len(p)))
    )


def test_a_held_placement_stays_until_a_fresh_fit_is_clearly_better():
    """The hysteresis of free placement: the held placement (re-assigned) is kept while
    its cost is within the tolerance of the fresh fit's, else the fresh fit wins."""
    from tvflow.engine.goals import replace_held

    q = ring_positions(5, 8.0)
    rng = np.random.default_rng(4)
    held = place(placed_points(q, (0.0, 0.0), 0.3), q, placement="rigid")
    # Beads a little off the held pattern, shuffled: the held one is kept, re-assigned.
    p = placed_points(q, (0.5, -0.3), 0.35)[rng.permutation(5)] + rng.normal(0, 0.3, (5, 2))
    fresh = place(p, q, placement="rigid")
    want = _held_cost(p, q, held.centre, held.rotation)
    assert want > 1.2 * fresh.cost  # the fresh fit is clearly better
    edge = want / fresh.cost - 1.0  # kept while cost ≤ (1 + tolerance) × the fresh cost
    got = replace_held(p, q, held, fresh, tolerance=1.001 * edge)
    assert got.rotation == held.rotation and got.cost == pytest.approx(want, rel=1e-12)
    np.testing.assert_allclose(got.centre, held.centre)
    np.testing.assert_allclose(got.targets, got.points[got.assignment])
    assert sorted(got.assignment.tolist()) == list(range(5))
    # Just below that tolerance the fresh fit wins.
    assert replace_held(p, q, held, fresh, tolerance=0.999 * edge) is fresh
