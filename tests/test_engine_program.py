"""A whole scan program at once: `FlowModel.program` (K segments of T trials in one launch)
against the map segment by segment and the exact scan-by-scan kernel; the chain-rule
Jacobian of the program against central differences; the joint Gauss–Newton refinement of
a pipelined check."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from conftest import PAPER
from tvflow.engine._mpc_program import joint_refine, program_jacobian
from tvflow.kernels import FlowModel, StepMapOptions

LADDER = [52, 104, 209, 418]
COUNTS = np.array([209, 52, 104])
_MODELS: dict[str, FlowModel] = {}


def _model(mode: str = "map") -> FlowModel:
    if mode not in _MODELS:
        params = dataclasses.replace(PAPER, velocity_factor=9.0)
        options = StepMapOptions(progress=False) if mode == "map" else None
        _MODELS[mode] = FlowModel(params, mode=mode, map_options=options)
    return _MODELS[mode]


def _programs(rng, T: int, K: int = 3, N: int = 5):
    starts = rng.uniform(-12, 12, (T, N, 2))
    paths = np.concatenate([rng.uniform(-8, 8, (T, K, 2)), rng.uniform(0, 6.3, (T, K, 1))], -1)
    return starts, paths


def _composed(model, p, paths, counts):
    """Positions after each segment (K, N, 2), one `trajectories` call a segment."""
    out, q = [], p
    for path, n in zip(paths, counts, strict=True):
        q = model.trajectories(q, path[None], scan_count=int(n))[0]
        out.append(q)
    return np.array(out)


def test_program_is_the_segments_in_turn_with_their_jacobians():
    model = _model()
    rng = np.random.default_rng(1)
    starts, paths = _programs(rng, T=4)
    pos, jac = model.program(starts, paths, scan_counts=COUNTS, map_counts=LADDER)
    assert pos.shape == (4, 3, 5, 2) and jac.shape == (4, 3, 5, 2, 2)
    exact = _model("exact")
    for t in range(4):
        # f32 coefficients in the program's set: within 0.01 nm of the f64 map.
        np.testing.assert_allclose(pos[t], _composed(model, starts[t], paths[t], COUNTS), atol=1e-5)
        # and the map is within 1 nm of the scan-by-scan exact kernel
        np.testing.assert_allclose(pos[t], _composed(exact, starts[t], paths[t], COUNTS), atol=1e-3)
        q = starts[t]
        for k in range(3):
            ref = model.step_jacobian(q, paths[t, k][None], scan_count=int(COUNTS[k]))[0]
            np.testing.assert_allclose(jac[t, k], ref, atol=1e-5)
            q = pos[t, k]


def test_program_rejects_bad_shapes_and_counts_by_name():
    model = _model()
    starts, paths = _programs(np.random.default_rng(2), T=2)
    with pytest.raises(ValueError, match=r"\(T, N, 2\).*got \(2, 5, 2\), \(2, 2, 3\)"):
        model.program(starts, paths[:, :2], scan_counts=COUNTS)
    with pytest.raises(ValueError, match=r"scan_counts must be integers >= 1, got \[209, 0, 104\]"):
        model.program(starts, paths, scan_counts=[209, 0, 104])
    with pytest.raises(ValueError, match=r"missing \[209\]"):
        model.program(starts, paths, scan_counts=COUNTS, map_counts=[52, 104])
    bad = starts.copy()
    bad[0, 0, 0] = np.nan
    with pytest.raises(ValueError, match="not finite"):
        model.program(bad, paths, scan_counts=COUNTS)


def test_program_jacobian_matches_central_differences_of_the_whole_program():
    model = _model()
    rng = np.random.default_rng(3)
    starts, paths = _programs(rng, T=1)
    p, paths = starts[0], paths[0]
    pos, jac = model.program(p[None], paths[None], scan_counts=COUNTS, map_counts=LADDER)
    A = program_jacobian(p, paths, pos[0], jac[0])
    h = np.array([1e-3, 1e-3, 1e-4])
    for k in range(3):
        for c in range(3):
            up, down = paths.copy(), paths.copy()
            up[k, c] += h[c]
            down[k, c] -= h[c]
            fd = (_composed(model, p, up, COUNTS)[-1] - _composed(model, p, down, COUNTS)[-1]) / (
                2 * h[c]
            )
            scale = max(1.0, float(np.abs(fd).max()))
            np.testing.assert_allclose(A[..., 3 * k + c], fd, atol=2e-3 * scale)


class _WithoutProgram:
    """The map model with `trajectories` and `step_jacobian` only (as a `PinnedFlow`)."""

    mode = "map"

    def __init__(self, model) -> None:
        self.trajectories = model.trajectories
        self.step_jacobian = model.step_jacobian


@pytest.mark.parametrize("launch", ["program", "per segment"])
def test_a_plan_for_predicted_positions_is_refitted_to_the_observed_ones(launch):
    """The plan reaches its goal exactly from the positions it was made for; the frame
    shows them 0.05 µm off (a period's diffusion). Fully actuated (9 parameters, 6
    residuals), the joint refinement removes most of the miss, and the positions it
    reports are the model's for the refined paths."""
    model = _model()
    use = model if launch == "program" else _WithoutProgram(model)
    rng = np.random.default_rng(4)
    starts, paths = _programs(rng, T=1, N=3)
    predicted, paths = starts[0], paths[0]
    goal = _composed(model, predicted, paths, COUNTS)[-1]
    observed = predicted + rng.normal(0.0, 0.05, predicted.shape)

    def rms(final):
        return np.sqrt(((final - goal) ** 2).sum(-1).mean(-1))

    before = float(rms(_composed(model, observed, paths, COUNTS)[-1]))
    got = joint_refine(
        use, observed, goal, paths, COUNTS, rms, window=(-30, -30, 30, 30), map_counts=LADDER
    )
    assert got is not None and got[2]
    refined, finals, _ = got
    after = float(rms(finals[-1]))
    assert after < 0.2 * before
    np.testing.assert_allclose(finals, _composed(model, observed, refined, COUNTS), atol=1e-5)
    assert np.all(np.abs(refined[:, :2]) <= 30)


def test_a_plan_that_cannot_improve_is_left_alone():
    """At its goal already (σ = 0), no step lowers σ: the plan stands as it is."""
    model = _model()
    starts, paths = _programs(np.random.default_rng(5), T=1, N=3)
    goal = model.program(starts, paths, scan_counts=COUNTS)[0][0, -1]  # reached exactly

    def rms(final):
        return np.sqrt(((final - goal) ** 2).sum(-1).mean(-1))

    got = joint_refine(model, starts[0], goal, paths[0], COUNTS, rms, window=(-30, -30, 30, 30))
    assert got is not None and not got[2]  # σ did not drop: the paths as given
    np.testing.assert_array_equal(got[0], paths[0])


PUSH_AT_CENTRE_UM = 1.7617778687114233e-3
"""|ΔX| of one scan at a path's centre at v = 1 (physics.md's table, scipy-checked in the
flow tests); on the path the bead moves against the scan."""


def test_the_aimed_program_pushes_each_bead_on_its_own_path_worst_first():
    """Three beads 28–40 µm apart, each off its target by e: one segment each, largest |e|
    first, centred on the bead and scanned along e (so the bead moves by −e), at the dose
    of the ladder nearest to |e| / (v · 1.76 nm); the program lands them near their
    targets."""
    import time

    from tvflow.engine import ControllerParams, ObjectiveParams, flow_model, make_controller
    from tvflow.kernels import FlowParams

    v, period = 9.0, 0.25  # 500 scans: ladder 500, 256, …, 2
    model = flow_model(FlowParams(velocity_factor=v), mode="map")
    params = ControllerParams(method="mpc", window=(-40.0, -40.0, 40.0, 40.0))
    ctl = make_controller(params, model=model, objective=ObjectiveParams(), period=period, rng=0)
    ctl.start_work(None, time.perf_counter(), first=1)
    p = np.array([[-20.0, 0.0], [20.0, 0.0], [0.0, 20.0]])
    e = np.array([[0.3, 0.0], [0.0, -0.5], [-0.2, 0.2]])
    plans = ctl.aimed_program(p, p - e)
    assert plans is not None and len(plans) == 3
    push = v * PUSH_AT_CENTRE_UM
    want = [round(n) for n in np.linalg.norm(e, axis=1) / push]  # 19, 32, 18 scans
    for plan, i in zip(plans, [1, 0, 2], strict=True):  # |e| = 0.5, 0.3, 0.28
        n = ctl.schedule[plan.rung][1]
        ladder = sorted(m for _, m in ctl.schedule)
        assert n == min(ladder, key=lambda m: abs(m - want[i]))
        assert np.hypot(*(plan.path[:2] - p[i])) < 1.0
        scan = np.array([math.cos(plan.path[2]), math.sin(plan.path[2])])
        assert scan @ e[i] / np.linalg.norm(e[i]) > math.cos(0.3)
    final = plans[-1].final
    before = np.sqrt((e**2).sum(1).mean())
    after = np.sqrt(((final - (p - e)) ** 2).sum(1).mean())
    assert after < 0.25 * before
