"""Stuck beads (issue 19, item 3): fault injection in both plants, the loop's detector,
the reassignment among the free beads, and the marks in JSON, JSONL and rerun.

References are independent of the code under test: the bare flow model's trajectories
for the free beads, brute force over every permutation for the assignment, Gaussian
draws of known mean for the detector's free and stuck beads, and the true positions of
the simulated sample for the bar.
"""

from __future__ import annotations

import itertools
import json

import numpy as np
import pytest
from tvflow.core import ValidationError, indices
from tvflow.engine import (
    PlantParams,
    ScenarioError,
    SimulatedSample,
    flow_model,
    scenario_from_dict,
    simulate_scenario,
)
from tvflow.engine._stuck import StuckDetector, StuckParams, assign_free, free_rms
from tvflow.kernels import FlowParams, PinnedFlow, choose_stuck

FLOW = FlowParams(velocity_factor=9.0)
ON_PATH = np.array([0.0, 0.0, 0.0])


@pytest.fixture(scope="module")
def model():
    return flow_model(FLOW, mode="table")


# ---------------------------------------------------------------------- plants
def test_a_pinned_bead_stays_and_the_others_follow_the_bare_model(model):
    start = np.array([[0.0, 0.0], [0.0, 10.0], [7.0, 1.0]])
    pinned = PinnedFlow(model, [0])
    bare = model.trajectories(start, ON_PATH[None], scan_count=500)
    end = pinned.trajectories(start, ON_PATH[None], scan_count=500)
    assert np.linalg.norm(bare[0, 0] - start[0]) > 0.5  # the flow would move it
    np.testing.assert_array_equal(end[0, 0], start[0])
    np.testing.assert_array_equal(end[0, 1:], bare[0, 1:])
    final, hist = pinned.trajectories(start, ON_PATH[None], scan_count=500, record_every=100)
    np.testing.assert_array_equal(hist[0, 0], np.repeat(start[:1], 6, axis=0))
    np.testing.assert_array_equal(final, end)
    # The pins survive a new velocity factor (online calibration hands one over).
    again = pinned.with_velocity_factor(4.0)
    assert isinstance(again, PinnedFlow) and again.params.velocity_factor == 4.0
    assert not hasattr(pinned, "score_candidates")  # the fused kernel scores free beads


def test_the_simulated_sample_lets_a_stuck_bead_diffuse_but_not_flow(model):
    start = np.array([[0.0, 0.0], [-30.0, 0.0]])
    free_end = model.trajectories(start, ON_PATH[None], scan_count=1000)[0]
    still = SimulatedSample(
        model, start, period=0.5, params=PlantParams(stuck=(0,), excluded_volume=False)
    )
    still.advance(ON_PATH, scan_count=1000, duration=0.5)
    np.testing.assert_array_equal(still.true_positions()[0], start[0])
    np.testing.assert_allclose(still.true_positions()[1], free_end[1], atol=1e-9)
    # With diffusion it moves, by about √(2 D t) per axis, not by the flow's ~1.8 µm.
    moves = []
    for seed in range(40):
        s = SimulatedSample(
            model, start, period=0.5, rng=seed, params=PlantParams(stuck=(0,), diffusion=0.05)
        )
        s.advance(ON_PATH, scan_count=1000, duration=0.5)
        moves.append(s.true_positions()[0] - start[0])
    moves = np.array(moves)
    assert np.abs(moves).max() > 0
    assert abs(moves.std() / np.sqrt(2 * 0.05 * 0.5) - 1) < 0.3
    assert np.linalg.norm(free_end[0] - start[0]) > 1.5


def test_contacts_do_not_push_a_stuck_bead(model):
    # The bead on the path runs into a stuck one 3.6 µm behind it and slides round it:
    # the stuck one does not give way (a free one would take half of every overlap).
    start = np.array([[0.0, 0.0], [-3.6, 0.05]])
    s = SimulatedSample(model, start, period=2.0, params=PlantParams(stuck=(1,)))
    out = s.advance(ON_PATH, scan_count=1500, duration=0.75)
    np.testing.assert_array_equal(s.true_positions()[1], start[1])
    gaps = np.linalg.norm(out.trajectory[0] - out.trajectory[1], axis=1)
    assert gaps.min() >= 3.0 * (1 - 1e-3)
    assert gaps.min() <= 3.01  # they did touch
    points = model.trajectories(start, ON_PATH[None], scan_count=1500)[0]
    assert np.linalg.norm(s.true_positions()[0] - points[0]) > 1.0  # deflected
    free = SimulatedSample(model, start, period=2.0)
    free.advance(ON_PATH, scan_count=1500, duration=0.75)
    assert np.linalg.norm(free.true_positions()[1] - start[1]) > 0.1  # pushed when free


def test_the_simulated_microscope_holds_its_stuck_beads():
    from tvflow.hardware import HardwareValueError, ScanProgram, SimCameraSettings, SimMicroscope

    start = np.array([[0.0, 0.0], [8.0, 8.0]])
    prog = ScanProgram((0.0, 0.0), 0.0, duration=1.0)
    kw = {"diffusion": 0.0, "seed": 0, "camera": SimCameraSettings(shape=(64, 64))}
    scopes = [SimMicroscope(start, **kw), SimMicroscope(start, stuck=[0], **kw)]
    for scope in scopes:
        scope.scanner.apply(prog)
        scope.clock.sleep(1.1)
    free, stuck = (scope.positions for scope in scopes)
    assert np.linalg.norm(free[0] - start[0]) > 0.5
    np.testing.assert_array_equal(stuck[0], start[0])
    np.testing.assert_allclose(stuck[1], free[1], atol=1e-9)
    with scopes[1].swapped_sample(np.array([[1.0, 1.0], [5.0, 5.0], [9.0, 9.0]])):
        assert scopes[1].sample.stuck == ()
    assert scopes[1].sample.stuck == (0,)
    with pytest.raises(HardwareValueError, match=r"stuck must hold indices in \[0, 1\].* 2"):
        SimMicroscope(start, stuck=[2], **kw)


# ---------------------------------------------------------------------- the keys
def _scenario(**run) -> dict:
    return {
        "flow": {"velocity_factor": 9.0},
        "step": {"duration": 3.35},
        "objective": {"repulsion_weight": 0.0},
        "particles": {
            "random": {"count": 9, "window": [-66.6, -66.6, 66.6, 66.6], "min_distance": 8.8}
        },
        "targets": {"grid": {"rows": 3, "cols": 3, "spacing": 10.0}},
        "run": {"max_steps": 60, "diffusion": 0.01, "decision_time": 0.0, **run},
    }


@pytest.mark.parametrize(
    ("run", "message"),
    [
        ({"stuck": [9]}, r"run\.stuck must hold indices in \[0, 8\] \(9 particles\), got 9"),
        ({"stuck": [1, 1]}, r"run\.stuck must not repeat an index, got 1 twice"),
        ({"stuck": [-1]}, r"run\.stuck must hold indices >= 0, got -1"),
        ({"stuck": "3"}, r"run\.stuck must be a list of particle indices, got '3'"),
        ({"stuck": [1.5]}, r"run\.stuck must be a list of integers, got 1\.5"),
        ({"stuck_fraction": 1.0}, r"run\.stuck_fraction must be in \[0, 1\), got 1\.0"),
        ({"stuck_fraction": -0.1}, r"run\.stuck_fraction must be in \[0, 1\), got -0\.1"),
        (
            {"stuck": [2], "stuck_fraction": 0.2},
            r"run\.stuck = \[2\] and run\.stuck_fraction = 0\.2 exclude each other",
        ),
        ({"detect_stuck": 1}, r"run\.detect_stuck must be true or false, got 1"),
    ],
)
def test_bad_stuck_keys_are_refused_naming_key_and_value(run, message):
    with pytest.raises(ScenarioError, match=message):
        scenario_from_dict(_scenario(**run))


def test_the_validator_and_the_plant_params_name_the_value(model):
    assert indices("x", [3, 0, 2], size=4) == (3, 0, 2)
    with pytest.raises(ValidationError, match=r"x must hold indices in \[0, 3\] \(4 particles\)"):
        indices("x", [4], size=4)
    with pytest.raises(ValueError, match=r"PlantParams\.stuck must not repeat an index, got 0"):
        PlantParams(stuck=(0, 0))
    with pytest.raises(ValueError, match=r"run\.stuck must hold indices in \[0, 1\]"):
        SimulatedSample(
            model, np.array([[0.0, 0.0], [10.0, 0.0]]), period=1.0, params=PlantParams(stuck=(5,))
        )


def test_stuck_fraction_is_one_seeded_draw_for_both_plants():
    from tvflow.engine import loop_setup
    from tvflow.engine._setup import simulated_sample

    s = scenario_from_dict(_scenario(stuck_fraction=0.3))  # round(0.3 * 9) = 3 beads
    a, b = loop_setup(s, seed=5), loop_setup(s, seed=5)
    assert len(a.stuck) == 3 and len(set(a.stuck)) == 3 and a.stuck == b.stuck
    assert {loop_setup(s, seed=k).stuck for k in range(6)} != {a.stuck}  # the seed decides
    assert simulated_sample(s, a).stuck == a.stuck
    rng = np.random.default_rng(0)
    assert choose_stuck(10, 0.0, rng) == () and len(choose_stuck(10, 0.25, rng)) == 2


# ---------------------------------------------------------------------- the detector
def _feed(det, rng, ratios, *, steps, s=0.26, elapsed=3.35, spacing=30.0):
    """Steps of beads on a line (far apart) that cover `ratios` of predicted moves."""
    n = len(ratios)
    start = np.column_stack([spacing * np.arange(n), np.zeros(n)])
    found = {}
    for k in range(steps):
        d = rng.uniform(0.2, 8.0, n)[:, None] * np.array([[1.0, 0.0]])
        pred = start + d
        obs = start + np.asarray(ratios)[:, None] * d + rng.normal(0.0, s, (n, 2))
        for i in det.judge(start, pred, obs, np.ones(n, bool), elapsed, step=k + 1):
            found[i] = k + 1
    return found


def test_free_beads_are_never_marked_and_a_stuck_one_is_found_in_a_few_steps():
    # s = √(2 D Δt + 2 σ²) at D = 0.01 µm²/s, Δt = 3.35 s, σ = 0.02 µm: 0.26 µm.
    det = StuckDetector(StuckParams(diffusion=0.01, detection_noise=0.02))
    assert abs(det.params.noise(3.35) - np.sqrt(2 * 0.01 * 3.35 + 2 * 0.02**2)) < 1e-12
    rng = np.random.default_rng(1)
    # Free beads under a model up to 1/0.6 too fast, and one stuck bead (index 5).
    found = _feed(det, rng, [1.0, 0.9, 0.8, 0.7, 0.6, 0.0], steps=400)
    assert set(found) == {5}
    assert found[5] <= 3
    assert [b.to_dict() for b in det.found] == [{"particle": 5, "step": found[5]}]
    assert det.summary_extra() == {"stuck_particles": [{"particle": 5, "step": found[5]}]}


def test_beads_in_contact_are_not_judged():
    det = StuckDetector()
    rng = np.random.default_rng(2)
    found = _feed(det, rng, [0.0, 0.0], steps=50, spacing=3.2)  # touching: blocked, not stuck
    assert found == {}


# ---------------------------------------------------------------------- reassignment
def _brute_force(p, t, stuck, contact):
    """The permutation of least summed squared distance of the free beads, blocked
    targets (within `contact` of a stuck bead) last; the stuck ones take the rest."""
    free = [i for i in range(len(p)) if i not in stuck]
    blocked = {
        j for j in range(len(t)) if any(np.linalg.norm(t[j] - p[s]) < contact for s in stuck)
    }
    best = None
    for perm in itertools.permutations(range(len(t)), len(free)):
        key = (
            sum(j in blocked for j in perm),
            sum(float(np.sum((p[i] - t[j]) ** 2)) for i, j in zip(free, perm, strict=True)),
        )
        if best is None or key < best[0]:
            best = (key, perm)
    return dict(zip(free, best[1], strict=True))


@pytest.mark.parametrize("seed", range(6))
def test_targets_go_to_the_free_beads_as_brute_force_says(seed):
    rng = np.random.default_rng(seed)
    p = rng.uniform(-10, 10, (6, 2))
    t = rng.uniform(-10, 10, (6, 2))
    stuck = sorted(rng.choice(6, size=int(rng.integers(1, 3)), replace=False).tolist())
    t[0] = p[stuck[0]] + 1.0  # one target where a stuck bead sits: blocked
    out = assign_free(p, t, stuck, contact=3.0)
    assert sorted(out.tolist()) == list(range(6))  # still a permutation
    ref = _brute_force(p, t, stuck, 3.0)
    blocked = {j for j in range(6) if any(np.linalg.norm(t[j] - p[k]) < 3.0 for k in stuck)}
    assert 0 in blocked
    taken = [int(out[i]) for i in ref]
    ref_taken = list(ref.values())
    # As many blocked targets taken as the brute force must, at the same summed cost.
    assert sum(j in blocked for j in taken) == sum(j in blocked for j in ref_taken)
    cost = sum(float(np.sum((p[i] - t[j]) ** 2)) for i, j in zip(ref, taken, strict=True))
    ref_cost = sum(float(np.sum((p[i] - t[j]) ** 2)) for i, j in ref.items())
    assert abs(cost - ref_cost) < 1e-9
    goal = t[out]
    free = [i for i in range(6) if i not in stuck]
    assert (
        abs(free_rms(p, goal, stuck) - np.sqrt(np.mean(np.sum((p[free] - goal[free]) ** 2, 1))))
        < 1e-12
    )


# ---------------------------------------------------------------------- the controller
def test_the_controller_holds_a_stuck_bead_as_an_obstacle(model):
    from tvflow.engine import ControllerParams, ObjectiveParams, make_controller

    ctl = make_controller(
        ControllerParams(method="mpc", window=(-20, -20, 20, 20), max_candidates=64),
        model=model,
        objective=ObjectiveParams(),
        period=1.0,
        rng=0,
    )
    ctl.set_stuck([1])
    assert ctl.stuck == (1,) and isinstance(ctl.model, PinnedFlow)
    ctl.model = model.with_velocity_factor(5.0)  # what online calibration does
    assert isinstance(ctl.model, PinnedFlow) and ctl.model.params.velocity_factor == 5.0
    p = np.array([[0.0, 0.0], [4.0, 0.0]])
    end = ctl.model.trajectories(p, ON_PATH[None], scan_count=300)
    np.testing.assert_array_equal(end[0, 1], p[1])


# ---------------------------------------------------------------------- the bar
def _run(seed, stuck, tmp_path=None):
    data = _scenario(stuck=stuck, max_steps=100)
    data["seed"] = seed
    recs = []
    summary = simulate_scenario(scenario_from_dict(data), on_step=recs.append)
    return summary, recs


@pytest.mark.slow
@pytest.mark.parametrize(("seed", "stuck"), [(1, 4), (2, 0)])
def test_the_bar_a_stuck_bead_is_found_and_the_free_ones_converge(seed, stuck):
    summary, recs = _run(seed, [stuck])
    out = json.loads(json.dumps(summary.to_dict()))
    found = out["stuck_particles"]
    assert [f["particle"] for f in found] == [stuck]
    assert found[0]["step"] <= 15
    assert out["converged"]
    # The true RMS of the 8 free beads to their reassigned targets, from the records.
    last = recs[-1]
    free = [i for i in range(9) if i != stuck]
    final = summary.final_positions
    goal = last.targets
    rms = float(np.sqrt(np.mean(np.sum((final[free] - goal[free]) ** 2, axis=1))))
    assert rms <= 0.5
    # The stuck bead stayed where it started, but for diffusion; it has a target of its own
    # no longer: its row of targets is where it was seen, and a free bead took no target
    # twice.
    assert np.linalg.norm(final[stuck] - recs[0].positions[stuck]) < 2.0
    assert sorted(last.assignment.tolist()) == list(range(9))
    assert all(r.stuck == ((stuck,) if r.step >= found[0]["step"] else ()) for r in recs)
    from tvflow.engine._recording import step_line

    assert step_line(last, length=15.54)["stuck"] == [stuck]  # the JSONL step line


@pytest.mark.slow
@pytest.mark.parametrize("seed", [3, 4])
def test_the_bar_a_run_without_stuck_beads_marks_none(seed):
    summary, recs = _run(seed, [])
    out = summary.to_dict()
    assert out["stuck_particles"] == []
    assert out["converged"]
    assert all(r.stuck == () for r in recs)


@pytest.mark.slow
def test_with_online_calibration_the_detector_reads_its_residuals_and_v_stays_unbiased(
    monkeypatch,
):
    from tvflow.engine.calibration import ScanPredictor

    def no_own_prediction(*args, **kwargs):
        raise AssertionError("the detector predicted on its own: calibration was online")

    data = _scenario(stuck=[2], max_steps=100, true_velocity_factor=7.2)
    data["model"] = {"calibrate": "online"}
    data["seed"] = 2
    original = StuckDetector._residuals

    def residuals(self, runner, observation, last_record):
        assert runner.calibration is not None and runner.calibration.online
        saved = ScanPredictor.predict
        ScanPredictor.predict = no_own_prediction  # type: ignore[method-assign]
        try:
            return original(self, runner, observation, last_record)
        finally:
            ScanPredictor.predict = saved  # type: ignore[method-assign]

    monkeypatch.setattr(StuckDetector, "_residuals", residuals)
    out = simulate_scenario(scenario_from_dict(data)).to_dict()
    assert [f["particle"] for f in out["stuck_particles"]] == [2]
    assert out["stuck_particles"][0]["step"] <= 15
    assert out["converged"]
    assert abs(out["velocity_factor_final"] / 7.2 - 1) < 0.1  # the stuck bead is left out


def test_simulate_prints_the_stuck_beads_and_writes_them_to_json(tmp_path, capsys):
    from tvflow._cli import main

    f = tmp_path / "stuck.toml"
    f.write_text(
        "[flow]\nvelocity_factor = 9.0\n[step]\nduration = 3.35\n"
        "[particles]\npositions = [[0.0, 0.0], [40.0, 0.0], [0.0, 40.0]]\n"
        "[targets]\npositions = [[-20.0, 0.0], [20.0, 0.0], [0.0, 20.0]]\n"
        "[run]\nmax_steps = 8\nstuck = [0]\ndiffusion = 0.01\n"
    )
    out = tmp_path / "out.json"
    assert main(["simulate", str(f), "--no-rerun", "--json", str(out)]) in (0, 1)
    summary = json.loads(out.read_text())
    assert [b["particle"] for b in summary["stuck_particles"]] == [0]
    step = summary["stuck_particles"][0]["step"]
    assert f"stuck beads found: 0 (step {step})" in capsys.readouterr().out


def test_a_fixed_bead_takes_none_of_the_overlap_and_two_fixed_ones_half_each():
    from tvflow.kernels import ContactRule, resolve_contacts

    radii = np.array([1.5, 1.0])
    pos = np.array([[0.0, 0.0], [1.2, 0.9]])  # 1.5 apart, contact at 2.5
    u = (pos[1] - pos[0]) / 1.5
    out = resolve_contacts(pos, ContactRule(radii, fixed=(0,)))
    np.testing.assert_array_equal(out[0], pos[0])
    np.testing.assert_allclose(out[1], pos[0] + 2.5 * u, atol=1e-12)  # the whole 1 µm
    both = resolve_contacts(pos, ContactRule(radii, fixed=(0, 1)))
    np.testing.assert_allclose(both[0], pos[0] - 0.5 * u, atol=1e-12)
    np.testing.assert_allclose(both[1], pos[1] + 0.5 * u, atol=1e-12)
    with pytest.raises(ValueError, match=r"ContactRule\.fixed must hold indices in \[0, 1\]"):
        ContactRule(radii, fixed=(2,))


def test_tvflow_run_on_the_simulated_microscope_finds_its_stuck_bead(tmp_path):
    # Camera frames, detection, tracking and online calibration: the rig's whole loop.
    from tvflow._cli import main

    f = tmp_path / "rig.toml"
    f.write_text(
        "[flow]\nvelocity_factor = 9.0\n[step]\nduration = 3.35\n"
        "[particles]\npositions = [[0.0, 0.0], [40.0, 0.0], [0.0, 40.0]]\n"
        "[targets]\npositions = [[-20.0, 0.0], [20.0, 0.0], [0.0, 20.0]]\n"
        '[run]\nmax_steps = 10\nstuck = [0]\ndiffusion = 0.01\n[hardware]\ncalibration = "true"\n'
    )
    out = tmp_path / "out.json"
    assert main(["run", str(f), "--hardware", "sim", "--no-rerun", "--json", str(out)]) == 0
    summary = json.loads(out.read_text())
    assert [b["particle"] for b in summary["stuck_particles"]] == [0]
    assert summary["stuck_particles"][0]["step"] <= 15
    assert summary["converged"]  # the two free beads, bead 0's target left empty
