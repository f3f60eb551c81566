"""The default controller "mpc": analytic cases, the Jacobian, refinement, constraints,
the temperature limit against scipy, fixed assignment, stall reasons, small convergence."""

from __future__ import annotations

import math

import numpy as np
import pytest
from tvflow.engine import (
    ControllerParams,
    ObjectiveParams,
    PlantParams,
    Runner,
    ScenarioError,
    SimulatedSample,
    flow_model,
    make_controller,
    objective,
    parse_scenario,
    rms_distance,
    simulate_scenario,
)
from tvflow.engine._geometry import segment_distances
from tvflow.kernels import FlowParams

FLOW = FlowParams(velocity_factor=9.0)
PERIOD = 0.25  # s: 500 scans, so that every step map of the ladder builds in about a second
OBJ = ObjectiveParams()


@pytest.fixture(scope="module")
def model():
    return flow_model(FLOW, mode="map")


def _controller(model, period=PERIOD, seed=0, **kw):
    params = ControllerParams(method="mpc", **kw)
    return make_controller(params, model=model, objective=OBJ, period=period, rng=seed)


def _scipy_peak(x: float, y: float, flow: FlowParams) -> float:
    """The spot's peak over one scan, by scipy's bounded scalar minimiser (independent)."""
    from scipy.optimize import minimize_scalar

    a, l = flow.heat_spot_radius, flow.half_length

    def minus(tau):
        amp = 1.0 if flow.amplitude == "constant" else math.cos(math.pi * tau / (2 * l)) ** 2
        return -amp * math.exp(-((x - tau) ** 2 + y * y) / (2 * a * a))

    # Dense start, then a bounded polish around the best node.
    grid = np.linspace(-l, l, 2001)
    i = int(np.argmin([minus(t) for t in grid]))
    lo, hi = grid[max(i - 1, 0)], grid[min(i + 1, len(grid) - 1)]
    best = minimize_scalar(minus, bounds=(lo, hi), method="bounded", options={"xatol": 1e-12})
    return -flow.peak_temperature_rise * min(best.fun, minus(grid[i]))


@pytest.mark.parametrize("amplitude", ["cos2", "constant"])
def test_peak_temperature_matches_scipy(amplitude):
    from tvflow.engine._temperature import peak_rise

    flow = FlowParams(amplitude=amplitude)
    rng = np.random.default_rng(3)
    pts = np.concatenate([rng.uniform(-15, 15, (40, 2)), [[0.0, 0.0], [7.77, 0.0], [-20, 1]]])
    got = peak_rise(pts, np.array([[0.0, 0.0, 0.0]]), flow)[0]
    want = [_scipy_peak(x, y, flow) for x, y in pts]
    np.testing.assert_allclose(got, want, rtol=1e-7, atol=1e-12)
    # The paper's peak: ΔT0 = 8 K at the spot centre (cos² is 1 at the path centre).
    assert got[40] == pytest.approx(8.0, rel=1e-12)


def test_peak_temperature_rotates_with_the_path():
    from tvflow.engine._temperature import peak_rise

    th = 0.7
    c = np.array([3.0, -2.0])
    q = np.array([[1.5, 2.5]])
    lab = c + q @ np.array([[math.cos(th), math.sin(th)], [-math.sin(th), math.cos(th)]])
    got = peak_rise(lab, np.array([[*c, th]]), FLOW)[0, 0]
    assert got == pytest.approx(_scipy_peak(1.5, 2.5, FLOW), rel=1e-7)


@pytest.mark.parametrize("amplitude", ["cos2", "constant"])
def test_hot_zone_edge_is_where_scipy_finds_the_limit(amplitude):
    """The zone's edge |y| = offset(x) and its reach along the axis against scipy: on the
    edge the peak is the limit, 1 % inside it is hotter, 1 % outside cooler."""
    from tvflow.engine._temperature import HotZone, safe_distance

    flow = FlowParams(amplitude=amplitude)
    hot = HotZone(flow, 1.0)
    xs = np.array([0.0, 2.0, 5.0, 7.77, 9.0, 10.0])
    ys = hot.offset(xs)
    for x, y in zip(xs, ys, strict=True):
        assert _scipy_peak(x, y, flow) == pytest.approx(1.0, rel=1e-6)
        assert _scipy_peak(x, 0.99 * y, flow) > 1.0 > _scipy_peak(x, 1.01 * y, flow)
    assert ys[0] == pytest.approx(safe_distance(flow, 1.0), rel=1e-9)  # A = 1 at the centre
    assert _scipy_peak(hot.axial, 0.0, flow) == pytest.approx(1.0, rel=1e-6)
    assert hot.offset(np.array([hot.axial * 1.01]))[0] == 0.0
    if amplitude == "cos2":  # the spot fades at the ends: the zone is short along the axis
        assert hot.axial < flow.half_length + 0.4 * safe_distance(flow, 1.0)


def test_aimed_paths_under_a_limit_end_just_outside_the_hot_zone():
    """Under a 1 K limit the aimed paths keep the bead cool (scipy's peak) yet close:
    many within 2 µm of the zone's edge, closer than the safe distance from the segment
    allows (the spot fades at the segment's ends)."""
    from tvflow.engine._mpc_search import aimed_candidates
    from tvflow.engine._temperature import HotZone, safe_distance

    p = np.array([[0.0, 0.0]])
    goal = np.array([[3.0, 1.0]])
    far = (-1e4, -1e4, 1e4, 1e4)  # the uniform share lands far from the bead
    rng = np.random.default_rng(5)
    paths = aimed_candidates(rng, far, FLOW.half_length, p, goal, 600, hot=HotZone(FLOW, 1.0))
    near = paths[np.hypot(paths[:, 0], paths[:, 1]) < 40.0]
    assert len(near) >= 300  # the aimed 60 %
    peaks, gaps = [], []
    for cx, cy, th in near:
        c, sn = math.cos(th), math.sin(th)
        qx, qy = c * (0 - cx) + sn * (0 - cy), -sn * (0 - cx) + c * (0 - cy)
        peaks.append(_scipy_peak(qx, qy, FLOW))
        gaps.append(math.hypot(max(abs(qx) - FLOW.half_length, 0.0), qy))
    peaks, gaps = np.array(peaks), np.array(gaps)
    assert peaks.max() <= 1.0 + 1e-9
    assert np.mean(peaks > 0.5) >= 0.05  # some near the edge (the limit is 1 K)
    assert np.mean(gaps < safe_distance(FLOW, 1.0)) >= 0.3  # the cool ends, nearer than 8.2 µm


def test_path_jacobian_matches_finite_differences(model):
    ctl = _controller(model)
    p = np.array([[1.0, 2.0], [-4.0, 6.0], [9.0, -3.0]])
    path = np.array([0.5, 1.0, 0.4])
    n = 256
    final, jac = ctl.residual_jacobian(p, path, n)
    h = 1e-4
    for k in range(3):
        e = np.zeros(3)
        e[k] = h
        up = model.trajectories(p, (path + e)[None], scan_count=n)[0]
        dn = model.trajectories(p, (path - e)[None], scan_count=n)[0]
        np.testing.assert_allclose(jac[:, :, k], (up - dn) / (2 * h), rtol=2e-4, atol=2e-5)
    np.testing.assert_allclose(final, model.trajectories(p, path[None], scan_count=n)[0])


def test_dose_ladder_reaches_a_two_hundredth_of_the_period():
    from tvflow.engine._mpc_search import dose_ladder

    ladder = dose_ladder(FLOW, 3.35)
    counts = [n for _, n in ladder]
    assert counts[0] == 6700 and counts == sorted(counts, reverse=True)
    assert min(counts) <= 6700 / 200 and min(counts) >= 6700 / 256
    assert all(d == pytest.approx(n / FLOW.scan_frequency) for d, n in ladder)


def test_one_particle_reaches_a_target_one_known_path_gets_it_to(model):
    """Target = where a known path moves the particle: the controller must find it."""
    p = np.array([[3.0, -1.0]])
    known = np.array([2.0, -1.5, 0.3])
    goal = model.trajectories(p, known[None], scan_count=256)[0]
    assert float(np.hypot(*(goal - p)[0])) > 1.0  # a real move
    ctl = _controller(model, max_candidates=512, window=(-6.0, -6.0, 6.0, 6.0), segments=1)
    d = ctl.propose(p, goal, assignment=np.array([0]))
    assert not d.stalled
    assert float(rms_distance(d.predicted_positions, goal)) < 0.05
    # The prediction is the model's outcome of the segments it returns.
    seg = d.segments[0]
    again = model.trajectories(p, seg.path[None], scan_count=seg.scan_count)[0]
    np.testing.assert_allclose(d.predicted_positions, again, atol=1e-9)


def test_refinement_lowers_sigma_monotonically_and_stays_in_the_window(model):
    rng = np.random.default_rng(5)
    p = rng.uniform(-20, 20, (6, 2))
    goal = p + rng.normal(0, 2.0, p.shape)
    window = (-10.0, -10.0, 10.0, 10.0)
    ctl = _controller(model, window=window, min_path_distance=1.0)
    j = [n for _, n in ctl.schedule].index(128)
    sigmas = []
    for start in rng.uniform(-8, 8, (5, 2)):
        path = np.array([*start, rng.uniform(0, 2 * math.pi)])
        if segment_distances(path[None], p, FLOW.half_length).min() < 1.0:
            continue
        before = float(objective(ctl.final(p, path, j), goal, ctl.objective))
        plan = ctl.refine(p, goal, path, j)
        sigmas.append((before, plan.sigma))
        assert plan.sigma <= before
        x0, y0, x1, y1 = window
        assert x0 <= plan.path[0] <= x1 and y0 <= plan.path[1] <= y1
        assert segment_distances(plan.path[None], p, FLOW.half_length).min() >= 1.0
        # Its σ is the model's σ of the refined path.
        again = float(objective(ctl.final(p, plan.path, j), goal, ctl.objective))
        assert again == pytest.approx(plan.sigma, rel=1e-12)
    assert sigmas and any(after < 0.99 * before for before, after in sigmas)


def test_segments_are_planned_on_the_previous_ones_and_fit_the_period(model):
    rng = np.random.default_rng(2)
    p = rng.uniform(-30, 30, (9, 2))
    goal = np.zeros_like(p) + rng.uniform(-5, 5, p.shape)
    ctl = _controller(model, max_candidates=256, segments=3)
    d = ctl.propose(p, goal, assignment=np.arange(9))
    assert 1 <= len(d.segments) <= 3
    assert sum(s.scan_count for s in d.segments) <= FLOW.scan_count(PERIOD)
    assert d.scan_count == sum(s.scan_count for s in d.segments)
    q = p
    for s in d.segments:
        q = model.trajectories(q, s.path[None], scan_count=s.scan_count)[0]
    np.testing.assert_allclose(d.predicted_positions, q, atol=1e-9)
    assert d.predicted_objective < d.current_objective


def test_temperature_limit_holds_along_the_program_against_scipy(model):
    rng = np.random.default_rng(4)
    p = rng.uniform(-25, 25, (9, 2))
    goal = rng.uniform(-10, 10, p.shape)
    ctl = _controller(model, max_candidates=256, max_temperature_rise=1.0)
    d = ctl.propose(p, goal, assignment=np.arange(9))
    assert not d.stalled and d.peak_temperature_rise <= 1.0
    q = p
    for s in d.segments:
        # Every 8 scans along the segment, scan by scan, each particle's peak by scipy.
        _, hist = model.trajectories(q, s.path[None], scan_count=s.scan_count, record_every=8)
        frames = hist[0].reshape(-1, 2)
        c, sn = math.cos(s.path[2]), math.sin(s.path[2])
        worst = 0.0
        for x, y in frames - s.path[:2]:
            qx, qy = c * x + sn * y, -sn * x + c * y
            if math.hypot(max(abs(qx) - FLOW.half_length, 0.0), qy) < 12.0:
                worst = max(worst, _scipy_peak(qx, qy, FLOW))
        assert worst <= 1.0 + 0.05
        q = hist[0][:, -1]


def test_temperature_limit_moves_the_unreachable_centre_bead_of_a_grid(model):
    """Under 1 K no path may come near the centre of a 10 µm 3 × 3 grid (every path
    keeps every bead out of its hot zone): only the far field moves the centre bead.
    One decision still plans a program that lowers σ by a few per cent, brings the
    centre bead nearer its target and keeps every bead at ≤ 1 K (scipy) all along."""
    k = (np.arange(3) - 1) * 10.0
    goal = np.stack(np.meshgrid(k, k), axis=-1).reshape(-1, 2)
    p = goal + np.random.default_rng(0).normal(0.0, 0.1, goal.shape)
    p[4] = [1.2, 0.9]  # the centre bead, 1.5 µm off
    ctl = _controller(model, max_candidates=128, max_temperature_rise=1.0)
    d = ctl.propose(p, goal, assignment=np.arange(9))
    assert not d.stalled
    assert d.predicted_objective <= 0.97 * d.current_objective
    q = p
    for s in d.segments:
        _, hist = model.trajectories(q, s.path[None], scan_count=s.scan_count, record_every=1)
        c, sn = math.cos(s.path[2]), math.sin(s.path[2])
        frames = hist[0][:, :: max(1, s.scan_count // 8)].reshape(-1, 2)  # 8 a segment
        for x, y in frames - s.path[:2]:
            qx, qy = c * x + sn * y, -sn * x + c * y
            if math.hypot(max(abs(qx) - FLOW.half_length, 0.0), qy) < 12.0:
                assert _scipy_peak(qx, qy, FLOW) <= 1.0 + 0.05
        q = hist[0][:, -1]
    assert np.hypot(*q[4]) < np.hypot(*p[4])


def test_temperature_limit_in_a_run_is_reported_and_kept(model):
    rng = np.random.default_rng(1)
    start = rng.uniform(-30, 30, (4, 2))
    goal = np.array([[-6.0, 0.0], [6.0, 0.0], [0.0, 6.0], [0.0, -6.0]])
    ctl = _controller(model, max_candidates=256, max_temperature_rise=1.0)
    sample = SimulatedSample(model, start, period=PERIOD, params=PlantParams(frames_per_step=16))
    from tvflow.engine import RunParams

    res = Runner(sample, ctl, goal, params=RunParams(max_steps=8, stop_rms=0.0)).run()
    summary = res.to_dict()
    assert summary["max_particle_temperature_rise_k"] is not None
    assert summary["max_particle_temperature_rise_k"] <= 1.0 + 0.05
    assert len(summary["segments_history"]) == res.steps
    seg = summary["segments_history"][0][0]
    assert set(seg) == {"centre", "angle", "length", "duration", "scan_count"}
    assert seg["length"] == FLOW.scan_length


def test_temperature_limit_holds_on_hard_spheres_with_contacts_in_the_prediction(model):
    """Four touching beads spread to a 10 µm square under 1 K on the hard-sphere plant.
    Contacts push the beads off their point-particle trajectories, so a program's later
    segments start elsewhere than points predict (a controller that predicts points let
    the plant reach 1.09 K here, issue 19). With the bead radius the controller checks
    the limit on contact-resolved frames and chains its segments on them: every bead at
    every frame the plant samples stays <= 1 K (scipy's peak under the segment's path)."""
    start = np.array([[-1.208, -0.396], [1.815, -0.446], [-1.157, 2.591], [1.811, 2.54]])
    goal = np.array([[-5.458, -4.78], [3.99, -5.209], [-5.159, 5.541], [5.215, 5.355]])
    ctl = _controller(model, max_candidates=256, max_temperature_rise=1.0)
    ctl.set_contacts(1.5)
    plant = SimulatedSample(model, start, period=PERIOD, params=PlantParams(frames_per_step=16))
    worst, moved, frames = 0.0, 0.0, 0
    for _ in range(2):
        d = ctl.propose(plant.true_positions(), goal, assignment=np.arange(4))
        assert not d.stalled
        for s in d.segments:
            q = plant.true_positions()
            out = plant.advance(s.path, scan_count=s.scan_count, duration=s.duration)
            points = model.trajectories(q, s.path[None], scan_count=s.scan_count)[0]
            moved = max(moved, float(np.abs(points - plant.true_positions()).max()))
            c, sn = math.cos(s.path[2]), math.sin(s.path[2])
            for x, y in out.trajectory.reshape(-1, 2) - s.path[:2]:
                qx, qy = c * x + sn * y, -sn * x + c * y
                if math.hypot(max(abs(qx) - FLOW.half_length, 0.0), qy) < 12.0:
                    worst = max(worst, _scipy_peak(qx, qy, FLOW))
                    frames += 1
    assert moved > 0.05  # contacts acted: the plant is off the point-particle prediction
    assert frames > 100 and 0.5 < worst <= 1.0


def test_fixed_assignment_sends_particle_i_to_target_i(model):
    start = np.array([[-10.0, 0.0], [10.0, 0.0]])
    targets = np.array([[9.0, 0.0], [-9.0, 0.0]])  # swapped: Hungarian would keep them
    from tvflow.engine import RunParams

    for how, want in (("fixed", [0, 1]), ("hungarian", [1, 0])):
        ctl = _controller(model, max_candidates=64)
        sample = SimulatedSample(model, start, period=PERIOD)
        res = Runner(
            sample, ctl, targets, params=RunParams(max_steps=1, stop_rms=0.0), assignment_mode=how
        ).run()
        assert res.records[0].assignment.tolist() == want


def test_stall_says_the_window_misses_the_particles(model):
    p = np.array([[1000.0, 1000.0], [1010.0, 1000.0]])
    goal = p + 5.0
    ctl = _controller(model, max_candidates=64, window=(-20.0, -20.0, 20.0, 20.0), horizon=1)
    d = ctl.propose(p, goal, assignment=np.arange(2))
    assert d.stalled and "window" in d.stall_reason and "widen" in d.stall_reason


def test_random_search_stall_names_p(model):
    p = np.array([[0.0, 0.0]])
    params = ControllerParams(required_improvement=1.0, max_candidates=16, batch=16)
    ctl = make_controller(params, model=model, objective=OBJ, period=PERIOD, rng=0)
    d = ctl.propose(p, p + 3.0, assignment=np.array([0]))
    assert d.stalled and "p = 100 %" in d.stall_reason


@pytest.mark.parametrize(
    ("line", "field"),
    [
        ("segments = 0", "controller.segments"),
        ("horizon = 1.5", "controller.horizon"),
        ("max_temperature_rise = -1.0", "controller.max_temperature_rise"),
        ('method = "random-search"\nsegments = 2', "controller.segments"),
    ],
)
def test_scenario_rejects_bad_controller_keys(line, field):
    text = f"""
[controller]
{line}
[particles]
positions = [[0.0, 0.0]]
[targets]
positions = [[1.0, 1.0]]
"""
    with pytest.raises(ScenarioError, match=field):
        parse_scenario(text, source="x.toml")


def test_scenario_assign_key():
    base = """
[particles]
positions = [[0.0, 0.0], [5.0, 5.0]]
[targets]
positions = [[1.0, 1.0], [6.0, 6.0]]
"""
    sc = parse_scenario(base + 'assign = "fixed"\n', source="a.toml")
    assert sc.assign == "fixed" and sc.controller.method == "mpc"
    with pytest.raises(ScenarioError, match=r"targets\.assign.*'hungarian', 'fixed'"):
        parse_scenario(base + 'assign = "greedy"\n', source="a.toml")


def test_small_grid_converges_with_the_default_controller():
    """3 × 3 at a 0.25 s period and a small batch: the default controller converges."""
    sc = parse_scenario(
        """
seed = 2
[flow]
velocity_factor = 9.0
[step]
duration = 0.25
[controller]
max_candidates = 256
[particles]
random = { count = 9, window = [-30.0, -30.0, 30.0, 30.0], min_distance = 8.8 }
[targets]
grid = { rows = 3, cols = 3, spacing = 10.0 }
[run]
max_steps = 120
""",
        source="small.toml",
    )
    res = simulate_scenario(sc)
    assert res.converged and res.final_rms <= 0.5


def test_a_recording_keeps_the_fixed_assignment_and_every_segment():
    from types import SimpleNamespace

    from tvflow.core import ScanSegment, segments_json
    from tvflow.engine import load_scenario, scenario_from_dict
    from tvflow.engine._recording import scenario_to_dict
    from tvflow.engine._replay import _same_decision

    swap = load_scenario("swap")
    assert scenario_from_dict(scenario_to_dict(swap)).assign == "fixed"
    segs = (
        ScanSegment(np.array([1.0, 2.0, 0.5]), 0.25, 500),
        ScanSegment(np.array([-3.0, 4.0, 1.0]), 0.125, 250),
    )
    d = SimpleNamespace(path=segs[0].path, duration=0.375, scan_count=750, segments=segs)
    rows = segments_json(d, length=15.54)
    assert [r["scan_count"] for r in rows] == [500, 250]
    assert rows[1]["centre"] == [-3.0, 4.0] and rows[1]["duration"] == 0.125
    assert _same_decision(d, {"decision": {"segments": rows}})
    assert not _same_decision(d, {"decision": {"segments": rows[:1]}})


def _grid9():
    k = (np.arange(3) - 1) * 10.0
    return np.stack(np.meshgrid(k, k), axis=-1).reshape(-1, 2)


def test_under_a_deadline_mpc_may_plan_a_segment_per_bead_with_a_lighter_refinement(model):
    import time

    from tvflow.engine._mpc_effort import (
        DEADLINE_REFINE_ITERATIONS,
        DEADLINE_REFINE_TOP,
        REFINE_ITERATIONS,
        REFINE_TOP,
        SEGMENTS_DEFAULT,
    )

    targets = _grid9()
    start = targets + np.random.default_rng(3).normal(0.0, 0.3, targets.shape)
    ctl = _controller(model)
    ctl.propose(start, targets)  # no deadline: the fixed effort
    assert ctl.segments_max == SEGMENTS_DEFAULT
    assert (ctl.refine_top, ctl.refine_iterations) == (REFINE_TOP, REFINE_ITERATIONS)
    d = ctl.propose(start, targets, deadline=time.perf_counter() + 60.0)
    assert ctl.segments_max == len(targets) > SEGMENTS_DEFAULT  # one per bead
    light = (DEADLINE_REFINE_TOP, DEADLINE_REFINE_ITERATIONS)
    assert (ctl.refine_top, ctl.refine_iterations) == light
    assert 1 <= len(d.segments) <= len(targets)
    assert d.predicted_objective < d.current_objective
    # an explicit `segments` stays the cap under a deadline
    two = _controller(model, segments=2)
    two.propose(start, targets, deadline=time.perf_counter() + 60.0)
    assert two.segments_max == 2


def test_the_pipelined_check_takes_the_loops_deadline(model):
    """A check whose deadline has passed only re-predicts the plan (no Levenberg–Marquardt
    iteration): the refined program is the plan's paths, at the observed positions."""
    import time

    from tvflow.engine import PipelineParams

    targets = _grid9()
    start = targets + np.random.default_rng(4).normal(0.0, 0.3, targets.shape)
    ctl = _controller(model)
    plan = ctl.propose(start, targets)
    assert plan.path is not None
    observed = start + np.random.default_rng(5).normal(0.0, 0.02, start.shape)
    sigma_now = float(objective(observed, targets, OBJ))
    kw = {"sigma_now": sigma_now, "pipeline": PipelineParams(), "rng": np.random.default_rng(0)}
    late = ctl.refine_plan(observed, targets, plan, deadline=time.perf_counter() - 1.0, **kw)
    free = ctl.refine_plan(observed, targets, plan, deadline=None, **kw)
    assert late is not None and free is not None
    for a, b in zip(late.segments, plan.segments, strict=True):
        np.testing.assert_array_equal(a.path, b.path)  # not refined: no time
    x = observed
    for s in plan.segments:  # the independent re-prediction of the program
        x = model.trajectories(x, s.path[None], scan_count=s.scan_count)[0]
    np.testing.assert_allclose(late.predicted_positions, x, atol=1e-12)
    # with time, the paths are refined on the observation (greedily, segment by segment)
    assert any(
        not np.array_equal(a.path, b.path)
        for a, b in zip(free.segments, plan.segments, strict=True)
    )
    assert free.predicted_objective < sigma_now
