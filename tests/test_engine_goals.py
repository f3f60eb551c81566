"""Transport paths, zones, hard constraints and the goal tracker against hand-computed cases."""

from __future__ import annotations

import math

import numpy as np
import pytest
from tvflow.core import Goal, PairSet, Stage, TransportPath, Zone
from tvflow.engine.goals import Constraints, GoalTracker, zone_peak_rise
from tvflow.kernels import FlowParams

# ------------------------------------------------------------------ transport paths


def test_target_moves_by_arc_length_and_stops_at_the_end():
    # An L: 30 µm along x, then 40 µm along y (length 70 µm), at 2 µm/s.
    path = TransportPath(particle=0, points=[[0, 0], [30, 0], [30, 40]], speed=2.0)
    assert path.length == pytest.approx(70.0)
    np.testing.assert_allclose(path.position_at(0.0), [0, 0])
    np.testing.assert_allclose(path.position_at(10.0), [20, 0])  # s = 20
    np.testing.assert_allclose(path.position_at(20.0), [30, 10])  # s = 40: 10 up the y leg
    np.testing.assert_allclose(path.position_at(100.0), [30, 40])  # held at the end
    assert path.finished(35.0) and not path.finished(34.9)


def test_a_loop_closes_the_polyline_and_wraps():
    # A 60 µm square (240 µm per lap) at 0.5 µm/s: 480 s per lap.
    sq = [[0, 0], [60, 0], [60, 60], [0, 60]]
    path = TransportPath(particle=2, points=sq, speed=0.5, loop=True)
    assert path.length == pytest.approx(240.0)
    assert path.duration == pytest.approx(480.0)
    np.testing.assert_allclose(path.position_at(150.0), [60, 15])  # s = 75
    np.testing.assert_allclose(path.position_at(450.0), [0, 15])  # s = 225, on the closing side
    np.testing.assert_allclose(path.position_at(480.0 + 150.0), [60, 15])  # one lap later
    assert not path.finished(1e6)


@pytest.mark.parametrize("speed", [0.0, -1.0])
def test_a_speed_at_or_below_zero_is_refused(speed):
    with pytest.raises(ValueError, match=r"path\.speed must be > 0"):
        TransportPath(particle=0, points=[[0, 0], [1, 0]], speed=speed)


# ------------------------------------------------------------------ zones


def test_circle_and_polygon_geometry():
    c = Zone(centre=(10.0, 0.0), radius=5.0, keep_out=True)
    np.testing.assert_allclose(c.distance([[0.0, 0.0], [10.0, 1.0]]), [5.0, 0.0])
    assert c.segment_distance([[0.0, -10.0]], [[0.0, 10.0]])[0] == pytest.approx(5.0)
    assert c.segment_distance([[0.0, 0.0]], [[20.0, 0.0]])[0] == 0.0
    sq = Zone(polygon=[[0, 0], [4, 0], [4, 4], [0, 4]], max_temperature_rise=1.0)
    np.testing.assert_array_equal(
        sq.inside([[2, 2], [5, 2], [4, 4], [-0.1, 2]]), [True, False, True, False]
    )
    np.testing.assert_allclose(sq.distance([[7, 8], [2, 2], [2, -3]]), [5.0, 0.0, 3.0])
    # A segment passing through the square without an endpoint inside it.
    assert sq.segment_distance([[-5, 2]], [[9, 2]])[0] == 0.0
    assert sq.segment_distance([[-5, 6]], [[9, 6]])[0] == pytest.approx(2.0)


def test_zone_without_a_limit_or_keep_out_is_refused():
    with pytest.raises(ValueError, match="max_temperature_rise or keep_out"):
        Zone(centre=(0.0, 0.0), radius=1.0)


def _peak_by_brute_force(points, path, flow, count=4001):
    """max over the spot's positions τ of ΔT0 A(τ) exp(−|q − (τ, 0)|² / 2a²), on a τ grid."""
    tau = np.linspace(-flow.half_length, flow.half_length, count)
    amp = np.cos(math.pi * tau / (2 * flow.half_length)) ** 2
    c, s = math.cos(path[2]), math.sin(path[2])
    dx, dy = points[:, 0] - path[0], points[:, 1] - path[1]
    x, y = c * dx + s * dy, -s * dx + c * dy
    r2 = (x[:, None] - tau[None]) ** 2 + y[:, None] ** 2
    val = amp[None] * np.exp(-r2 / (2 * flow.heat_spot_radius**2))
    return flow.peak_temperature_rise * float(val.max())


def test_zone_temperature_rise_matches_a_dense_brute_force():
    flow = FlowParams()
    zone = Zone(centre=(25.0, 0.0), radius=10.0, max_temperature_rise=0.5)
    dense = zone.sample_points(spacing=0.1)
    paths = np.array([[0.0, 0.0, 0.0], [0.0, 5.0, 1.0], [5.0, -3.0, 2.5]])
    got = zone_peak_rise(zone, paths, flow, exact=True)
    want = [_peak_by_brute_force(dense, pth, flow) for pth in paths]
    np.testing.assert_allclose(got, want, rtol=1e-3)
    # A path through the zone heats it to the spot's own peak.
    inside = zone_peak_rise(zone, np.array([[25.0, 0.0, 0.3]]), flow, exact=True)
    assert inside[0] == pytest.approx(flow.peak_temperature_rise, rel=1e-6)


def test_constraints_reject_hot_and_crossing_paths():
    flow = FlowParams()
    zone = Zone(centre=(30.0, 0.0), radius=10.0, max_temperature_rise=0.5)
    con = Constraints(zones=(zone,))
    far = [-40.0, 0.0, 0.0]
    near = [10.0, 0.0, 0.5 * math.pi]  # 20 µm from the centre, 10 µm from the edge
    through = [30.0, 0.0, 0.0]
    ok = con.paths_allowed(np.array([far, near, through]), flow)
    assert ok[0] and not ok[2]
    # The near path is allowed exactly when its brute-force rise is within the limit.
    assert ok[1] == (_peak_by_brute_force(zone.sample_points(0.1), near, flow) <= 0.5)


def test_frames_allowed_checks_every_frame_of_every_trajectory():
    con = Constraints(pairs=np.array([[0, 1]]), min_distance=np.array([8.0]), radii=np.ones(2))
    start = np.array([[0.0, 0.0], [20.0, 0.0]])
    ok = np.stack([start, [[0, 0], [15, 0]], [[0, 0], [12, 0]]])
    dips = np.stack([start, [[0, 0], [7.9, 0]], [[0, 0], [12, 0]]])
    assert con.frames_allowed(np.stack([ok, dips]), start).tolist() == [True, False]
    keep = Constraints(
        zones=(Zone(centre=(0.0, 30.0), radius=5.0, keep_out=True),), radii=np.full(2, 1.5)
    )
    into = np.stack([start, [[0, 24], [20, 0]], [[0, 0], [20, 0]]])  # 1 µm from the edge
    assert keep.frames_allowed(np.stack([ok, into]), start).tolist() == [True, False]


# ------------------------------------------------------------------ the tracker


def test_stages_advance_after_the_hold_and_the_last_one_converges():
    a = Stage(pattern=[[0.0, 0.0], [10.0, 0.0]], hold_steps=2, stop_rms=0.5)
    b = Stage(pattern=[[0.0, 5.0], [10.0, 5.0]], hold_steps=0, stop_rms=0.5)
    tr = GoalTracker(Goal(stages=(a, b)), particle_count=2)
    at_a = np.array([[0.0, 0.0], [10.0, 0.0]])
    stages = [tr.observe(at_a, t, period=1.0).stage for t in range(3)]
    # Reached, held 2 more observations: the third is already steered to stage 1.
    assert stages == [0, 0, 1] and tr.stage == 1
    s = tr.observe(at_a, 3.0, period=1.0)
    assert s.stage == 1 and s.rms == pytest.approx(5.0) and not tr.done
    tr.observe(at_a + np.array([0.0, 5.0]), 4.0, period=1.0)
    assert tr.done


def test_a_free_placement_is_held_until_a_fresh_fit_is_clearly_better():
    """The tracker keeps the rigid placement it steers to while it costs at most 1.1×
    a fresh fit, re-fits beyond that, and gives the controller no group to re-place (it
    scores against the held placement like fixed targets)."""
    ring = [[10.0 * math.cos(a), 10.0 * math.sin(a)] for a in np.arange(11) * 2 * math.pi / 11]
    pattern = np.array([[0.0, 0.0], *ring])  # twelve beads, one at the centroid
    tr = GoalTracker(Goal(stages=(Stage(pattern=pattern, placement="rigid"),)), particle_count=12)
    c, s = math.cos(0.4), math.sin(0.4)
    start = pattern @ np.array([[c, -s], [s, c]]).T + [3.0, 2.0]
    first = tr.observe(start, 0.0, period=1.0)
    assert first.rms == pytest.approx(0.0, abs=1e-9)
    assert tr.constraints().groups == ()
    # The whole group 0.2 µm to the right: a fresh fit costs 0, the held one 12 · 0.04 µm²:
    # re-fitted.
    shift = np.array([0.2, 0.0])
    moved = tr.observe(start + shift, 1.0, period=1.0)
    np.testing.assert_allclose(moved.centre, first.centre + shift, atol=1e-9)
    # The centre bead 1 µm off: a fresh fit shifts by 1/12 µm (no turn: the bead sits on
    # the centroid) and costs 1 − 1/12 µm², the held one 1 µm², 12/11 ≈ 1.09× that: held.
    nudged = start + shift
    nudged[0, 1] += 1.0
    held = tr.observe(nudged, 2.0, period=1.0)
    np.testing.assert_allclose(held.centre, moved.centre, atol=1e-12)
    assert held.rotation == moved.rotation
    assert held.rms == pytest.approx(math.sqrt(1.0 / 12.0))


def test_contact_targets_sit_on_the_pair_axis_at_the_contact_distance():
    stage = Stage(contact=(PairSet(np.array([[0, 1]]), 0.5),))
    tr = GoalTracker(Goal(stages=(stage,), radii=1.5), particle_count=3)
    p = np.array([[0.0, 0.0], [0.0, 40.0], [50.0, 50.0]])
    s = tr.observe(p, 0.0, period=1.0)
    np.testing.assert_allclose(s.targets[0], [0.0, 20.0 - 1.75])
    np.testing.assert_allclose(s.targets[1], [0.0, 20.0 + 1.75])
    np.testing.assert_allclose(s.targets[2], p[2])  # the free bead holds
    assert s.rms == pytest.approx(math.sqrt(2 * (20 - 1.75) ** 2 / 3))


def test_path_targets_are_planned_for_the_end_of_the_step():
    path = TransportPath(particle=1, points=[[0, 0], [100, 0]], speed=1.0)
    stage = Stage(pattern=[[50.0, 50.0]], paths=(path,))
    tr = GoalTracker(Goal(stages=(stage,)), particle_count=2)
    s = tr.observe(np.array([[50.0, 50.0], [0.0, 0.0]]), 10.0, period=2.0)
    np.testing.assert_allclose(s.targets[1], [0.0, 0.0])
    np.testing.assert_allclose(s.plan_targets[1], [2.0, 0.0])
    s = tr.observe(np.array([[50.0, 50.0], [3.0, 4.0]]), 15.0, period=2.0)
    np.testing.assert_allclose(s.targets[1], [5.0, 0.0])
    assert s.tracking_error == pytest.approx((math.hypot(2.0, 4.0),))


@pytest.mark.parametrize(
    ("stage", "message"),
    [
        (
            Stage(apart=(PairSet(np.array([[0, 5]]), 8.0),)),
            r"objective\.apart\.pairs: unknown bead 5",
        ),
        (Stage(contact=(PairSet(np.array([[0, 3]]), 0.0),)), r"unknown bead 3"),
        (
            Stage(paths=(TransportPath(particle=4, points=[[0, 0], [1, 0]], speed=1.0),)),
            r"path\.particle: unknown bead 4",
        ),
        (Stage(pattern=[[0.0, 0.0]]), r"layout has 1 points for 3 beads"),
    ],
)
def test_wrong_goals_give_one_line_errors_naming_the_key(stage, message):
    with pytest.raises(ValueError, match=message) as info:
        GoalTracker(Goal(stages=(stage,)), particle_count=3)
    assert "\n" not in str(info.value)


def test_a_pair_with_itself_is_refused():
    with pytest.raises(ValueError, match="bead 2 is paired with itself"):
        PairSet(np.array([[2, 2]]))


def test_a_zone_over_a_target_or_across_a_path_is_refused():
    zone = Zone(centre=(0.0, 0.0), radius=5.0, keep_out=True)
    with pytest.raises(ValueError, match=r"zones\[0\] overlaps targets point 1"):
        GoalTracker(
            Goal(stages=(Stage(pattern=[[20.0, 0.0], [3.0, 3.0]]),), zones=(zone,)),
            particle_count=2,
        )
    path = TransportPath(particle=0, points=[[-20, 1], [20, 1]], speed=1.0)
    with pytest.raises(ValueError, match=r"path of bead 0 crosses zones\[0\]"):
        GoalTracker(Goal(stages=(Stage(paths=(path,)),), zones=(zone,)), particle_count=1)
