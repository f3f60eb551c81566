"""Random search and best-of-batch against sequential brute-force re-implementations."""

from __future__ import annotations

import math

import numpy as np
import pytest
from tvflow.engine import (
    ControllerParams,
    ObjectiveParams,
    flow_model,
    make_controller,
    objective,
    rms_distance,
)
from tvflow.engine._controllers import RandomSearch
from tvflow.engine._geometry import segment_distances
from tvflow.engine._objective import repulsion_energy
from tvflow.kernels import FlowParams

FLOW = FlowParams(velocity_factor=9.0)
PERIOD = 0.5  # s: 1000 scans, so that brute force stays cheap
TARGETS = np.array([[-10.0, 0.0], [0.0, 0.0], [10.0, 0.0], [0.0, 10.0]])
START = np.array([[-30.0, 12.0], [14.0, -20.0], [25.0, 18.0], [-6.0, 30.0]])
WINDOW = (-50.0, -50.0, 50.0, 50.0)


@pytest.fixture(scope="module")
def model():
    return flow_model(FLOW, mode="table")


def _stream(seed: int, count: int) -> np.ndarray:
    """The documented candidate stream: four uniforms per candidate, in order."""
    u = np.random.default_rng(seed).random((count, 4))
    x0, y0, x1, y1 = WINDOW
    return np.column_stack(
        [x0 + (x1 - x0) * u[:, 0], y0 + (y1 - y0) * u[:, 1], 2 * math.pi * u[:, 2], u[:, 3]]
    )


def _sigma(pos, tgt, o: ObjectiveParams) -> float:
    n = len(pos)
    L = math.sqrt(sum(math.dist(pos[i], tgt[i]) ** 2 for i in range(n)) / n)
    V = 0.0
    for i in range(n):
        for j in range(i + 1, n):
            r = math.dist(pos[i], pos[j])
            if r < o.critical_distance:
                x = o.critical_distance / r
                V += 4 * o.well_depth * (x**12 - x**6)
    return o.rms_weight * L + o.repulsion_weight * V


def _one(model, path, n, pos=START):
    return model.trajectories(pos, np.asarray(path)[None, :3], scan_count=n)[0]


@pytest.mark.parametrize("repulsion", [0.0, 1.0])
def test_random_search_accepts_the_first_qualifying_candidate_in_sampling_order(model, repulsion):
    o = ObjectiveParams(repulsion_weight=repulsion, critical_distance=12.0)
    p = 0.05
    ctl = make_controller(
        ControllerParams(
            method="random-search",
            required_improvement=p,
            window=WINDOW,
            max_candidates=300,
            batch=32,
        ),
        model=model,
        objective=o,
        period=PERIOD,
        rng=np.random.default_rng(11),
    )
    d = ctl.propose(START, TARGETS, assignment=np.arange(4))
    assert not d.stalled
    s_now = _sigma(START.tolist(), TARGETS.tolist(), o)
    assert d.current_objective == pytest.approx(s_now, rel=1e-12)
    n = FLOW.scan_count(PERIOD)
    first = None
    for i, c in enumerate(_stream(11, 300)):
        if _sigma(_one(model, c, n).tolist(), TARGETS.tolist(), o) <= (1 - p) * s_now:
            first = i
            break
    assert first is not None and first > 0 and d.accepted_index == first
    np.testing.assert_allclose(d.path, _stream(11, first + 1)[first, :3], rtol=1e-15)
    np.testing.assert_allclose(d.predicted_positions, _one(model, d.path, n), rtol=1e-13)
    assert d.predicted_objective <= (1 - p) * d.current_objective
    assert d.scan_count == n and d.duration == PERIOD
    assert d.candidates_evaluated >= first + 1 and d.decision_ms > 0


def test_batch_size_does_not_change_the_random_search(model):
    runs = []
    for batch in (5, 64):
        ctl = make_controller(
            ControllerParams(
                required_improvement=0.05,
                window=WINDOW,
                max_candidates=400,
                batch=batch,
                durations=(0.5, 0.1),
            ),
            model=model,
            objective=ObjectiveParams(),
            period=PERIOD,
            rng=3,
        )
        pos, paths = START, []
        for _ in range(4):
            d = ctl.propose(pos, TARGETS)
            paths.append(None if d.stalled else (d.accepted_index, *d.path, d.duration))
            pos = pos if d.stalled else d.predicted_positions
        runs.append(paths)
    assert runs[0] == runs[1]
    assert sum(r is not None for r in runs[0]) >= 2
    assert any(r is not None and r[0] >= 5 for r in runs[0])  # crosses a batch of 5


def test_random_search_stalls_honestly_when_nothing_qualifies(model):
    ctl = make_controller(
        ControllerParams(required_improvement=1.0, window=WINDOW, max_candidates=70, batch=32),
        model=model,
        objective=ObjectiveParams(),
        period=PERIOD,
        rng=0,
    )
    d = ctl.propose(START, TARGETS)
    assert d.stalled and d.path is None and d.scan_count == 0 and d.duration == 0.0
    assert d.candidates_evaluated == 70
    assert math.isnan(d.path_distance) and d.accepted_index is None
    np.testing.assert_array_equal(d.predicted_positions, START)
    assert d.predicted_objective == d.current_objective


def test_best_of_batch_picks_the_best_path_and_duration(model):
    durations = (0.5, 0.2, 0.05)
    ctl = make_controller(
        ControllerParams(
            method="best-of-batch", durations=durations, window=WINDOW, max_candidates=60, batch=16
        ),
        model=model,
        objective=ObjectiveParams(),
        period=PERIOD,
        rng=7,
    )
    d = ctl.propose(START, TARGETS, assignment=np.arange(4))
    best = (math.inf, None, None)
    o = ObjectiveParams()
    for c in _stream(7, 60):
        for dur in durations:
            s = _sigma(_one(model, c, FLOW.scan_count(dur)).tolist(), TARGETS.tolist(), o)
            if s < best[0]:
                best = (s, c[:3], dur)
    assert d.predicted_objective == pytest.approx(best[0], rel=1e-12)
    np.testing.assert_allclose(d.path, best[1], rtol=1e-15)
    assert d.duration == best[2] and d.scan_count == FLOW.scan_count(best[2])
    assert d.candidates_evaluated == 60 * len(durations)


def test_best_of_batch_stalls_when_no_candidate_lowers_sigma(model):
    at_target = TARGETS.copy()  # σ = 0: nothing can lower it
    ctl = make_controller(
        ControllerParams(method="best-of-batch", max_candidates=20),
        model=model,
        objective=ObjectiveParams(),
        period=PERIOD,
        rng=0,
    )
    assert ctl.propose(at_target, TARGETS).stalled


def test_constraints_window_min_distance_and_distance_cap(model):
    from tvflow.engine import path_distance_cap

    win = (-20.0, 5.0, 30.0, 40.0)
    ctl = make_controller(
        ControllerParams(
            required_improvement=0.02,
            window=win,
            max_candidates=400,
            batch=64,
            min_path_distance=4.0,
            distance_cap=True,
            distance_cap_factor=0.8,
        ),
        model=model,
        objective=ObjectiveParams(),
        period=PERIOD,
        rng=5,
    )
    pos = START
    for _ in range(5):
        d = ctl.propose(pos, TARGETS, assignment=np.arange(4))
        if d.stalled:
            break
        x, y, _ = d.path
        assert win[0] <= x <= win[2] and win[1] <= y <= win[3]
        dist = segment_distances(d.path[None], pos, FLOW.half_length)[0]
        assert dist.min() >= 4.0
        cap = 0.8 * path_distance_cap(
            FLOW, duration=PERIOD, improvement=0.02, rms=float(rms_distance(pos, TARGETS))
        )
        assert dist.min() <= cap
        assert d.path_distance == pytest.approx(dist.min(), rel=1e-12)
        pos = d.predicted_positions
    else:
        return
    pytest.fail("the constrained search stalled on an easy problem")


def test_repulsion_frames_score_the_worst_moment_of_the_trajectory(model):
    o = ObjectiveParams(repulsion_weight=1.0, critical_distance=15.0)
    ctl = make_controller(
        ControllerParams(
            method="best-of-batch", window=WINDOW, max_candidates=40, repulsion_frames=5
        ),
        model=model,
        objective=o,
        period=PERIOD,
        rng=2,
    )
    d = ctl.propose(START, TARGETS, assignment=np.arange(4))
    n = FLOW.scan_count(PERIOD)
    _, hist = model.trajectories(START, d.path[None], scan_count=n, record_every=n // 5)
    frames = [hist[0, :, k] for k in range(1, hist.shape[2])]
    v = max(float(repulsion_energy(f, o)) for f in frames)
    final = d.predicted_positions
    want = o.rms_weight * float(rms_distance(final, TARGETS)) + v
    assert d.predicted_objective == pytest.approx(want, rel=1e-12)
    assert d.predicted_objective >= float(objective(final, TARGETS, o))


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"method": "gradient"}, "method"),
        ({"required_improvement": 0.0}, "required_improvement"),
        ({"required_improvement": 1.5}, "required_improvement"),
        ({"durations": ()}, "durations"),
        ({"durations": (0.1, -1.0)}, r"durations\[1\]"),
        ({"window": (0, 0, 0, 10)}, "window"),
        ({"window": (10, 0, -10, 10)}, "window"),
        ({"window": (0, 0, 1)}, "window"),
        ({"max_candidates": 0}, "max_candidates"),
        # a typo'd budget would hang the first step: refused with the bound and the value
        (
            {"max_candidates": 10**12},
            r"ControllerParams\.max_candidates must be an integer in \[1, 10000000\], "
            "got 1000000000000",
        ),
        ({"batch": True}, r"batch must be an integer, got True \(a boolean\)"),
        (
            {"required_improvement": np.float64("nan")},
            "required_improvement must be finite, got nan$",
        ),
        ({"batch": 2.5}, "batch"),
        ({"min_path_distance": -1.0}, "min_path_distance"),
        ({"distance_cap": "yes"}, "distance_cap"),
        ({"repulsion_frames": -1}, "repulsion_frames"),
    ],
)
def test_controller_params_validation_names_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        ControllerParams(**kwargs)


def test_durations_longer_than_the_period_are_rejected(model):
    with pytest.raises(ValueError, match="exceeds the period"):
        RandomSearch(
            ControllerParams(durations=(0.6,)),
            model=model,
            objective=ObjectiveParams(),
            period=PERIOD,
        )
    with pytest.raises(ValueError, match="holds no scan"):
        RandomSearch(
            ControllerParams(durations=(1e-5,)),
            model=model,
            objective=ObjectiveParams(),
            period=PERIOD,
        )


@pytest.mark.parametrize("method", ["random-search", "best-of-batch"])
def test_decision_carries_a_sample_of_the_candidates(model, method):
    """The first candidates in sampling order, for `scan/candidates` in the viewer."""
    params = ControllerParams(
        method=method, window=WINDOW, max_candidates=600, batch=400, required_improvement=0.01
    )
    ctl = make_controller(
        params,
        model=model,
        objective=ObjectiveParams(),
        period=PERIOD,
        rng=np.random.default_rng(3),
    )
    d = ctl.propose(START, TARGETS)
    c = d.candidate_paths
    assert c is not None and c.shape == (256, 3)
    assert np.all((c[:, 0] >= WINDOW[0]) & (c[:, 0] <= WINDOW[2]))
    assert np.all((c[:, 1] >= WINDOW[1]) & (c[:, 1] <= WINDOW[3]))
    if method == "best-of-batch" and d.accepted_index is not None and d.accepted_index < 256:
        np.testing.assert_array_equal(c[d.accepted_index], d.path)
