"""Closed loops with goals beyond fixed targets, on the simulated sample with "mpc", sized to
run in seconds (the full bars of issue 20 are `benchmarks/objectives.py`): contact reached
and held with diffusion, apart pairs never closer than their distance at any true frame,
a protected zone kept cool and empty, stages in order, and the JSON keys of each."""

from __future__ import annotations

import numpy as np
import pytest
from tvflow.core import Zone
from tvflow.engine import LayoutGrid, peak_rise, scenario_from_dict, simulate_scenario
from tvflow.engine.goals import placed_points
from tvflow.kernels import FlowParams

FAST = {"method": "mpc", "max_candidates": 256, "segments": 2}
APPROACH = {
    "flow": {"velocity_factor": 9.0},
    "step": {"duration": 3.35},
    "controller": {**FAST, "window": [-60.0, -60.0, 60.0, 60.0]},
}
STARTS = [[-35.0, -30.0], [30.0, -35.0], [-30.0, 35.0], [35.0, 30.0], [0.0, -40.0]]
SQUARE = [[-5.0, -5.0], [5.0, -5.0], [-5.0, 5.0], [5.0, 5.0], [0.0, 0.0]]


def _run(data: dict, seed: int = 0):
    return simulate_scenario(scenario_from_dict(data, source="test"), seed=seed)


def _frames(summary):
    """True positions at every sampled frame of every step, shape (K, N, 2)."""
    return np.concatenate([np.swapaxes(r.trajectory, 0, 1) for r in summary.records])


def test_rigid_placement_of_a_turned_formation_saves_travel_and_steps():
    """Issue 20's free-placement bar where free placement is meant to pay: beads already
    near the pattern's size and shape (a 3 × 3 grid of 10 µm turned by 0.5 rad, shuffled,
    each bead off by up to 3 µm). Against `fixed` placement centred on the starts'
    centroid, `rigid` converges in no more steps with ≤ 0.85× the total travel (summed over
    every true frame). From random starts the benchmark measures 0.78× (5 seeds) to 0.89× (20
    seeds) (docs/objectives.md)."""
    grid = LayoutGrid(3, 3, 10.0).positions()
    rng = np.random.default_rng(0)
    starts = placed_points(grid, (4.0, -3.0), 0.5)[rng.permutation(9)]
    starts += rng.uniform(-3.0, 3.0, (9, 2))
    centred = grid - grid.mean(axis=0) + starts.mean(axis=0)
    goals = {
        "rigid": {"grid": {"rows": 3, "cols": 3, "spacing": 10.0}, "placement": "rigid"},
        "fixed": {"positions": centred.tolist()},
    }
    out = {}
    for mode, targets in goals.items():
        data = {
            **APPROACH,
            "particles": {"positions": starts.tolist()},
            "targets": targets,
            "run": {"max_steps": 25, "stop_rms": 1.0},
        }
        s = _run(data)
        f = _frames(s)
        out[mode] = (s.converged, s.steps, float(np.sum(np.hypot(*np.diff(f, axis=0).T))))
    assert out["rigid"][0] and out["fixed"][0], out
    assert out["rigid"][1] <= out["fixed"][1], out
    assert out["rigid"][2] <= 0.85 * out["fixed"][2], out


def test_contact_is_reached_and_held_with_diffusion():
    data = {
        "step": {"duration": 0.5},
        "controller": FAST,
        "particles": {"positions": [[-6.0, 0.0], [6.0, 0.0]]},
        "objective": {"contact": [{"pairs": [[0, 1]]}]},
        "run": {"max_steps": 30, "stop_rms": 0.0, "max_stalled_steps": 0, "diffusion": 0.01},
    }
    s = _run(data, seed=2)
    d = [float(np.hypot(*(r.positions[0] - r.positions[1]))) for r in s.records]
    first = next(k for k, x in enumerate(d) if x <= 3.3)
    assert first <= 20, d
    assert max(d[first + 1 :]) <= 3.5, d
    assert s.to_dict()["stage_history"] == [0] * s.steps


def test_apart_pairs_never_come_closer_at_any_frame():
    data = {
        **APPROACH,
        "particles": {"positions": STARTS},
        "targets": {"positions": SQUARE},
        "objective": {"apart": [{"pairs": [[0, 1], [2, 3]], "min_distance": 8.0}]},
        "run": {"max_steps": 25, "stop_rms": 1.0},
    }
    s = _run(data)
    f = _frames(s)
    closest = min(float(np.min(np.hypot(*(f[:, i] - f[:, j]).T))) for i, j in ((0, 1), (2, 3)))
    assert s.converged, s.rms_history
    assert closest >= 8.0


def test_a_protected_zone_stays_cool_and_empty():
    zone = {"circle": {"centre": [22.0, 0.0], "radius": 6.0}}
    data = {
        **APPROACH,
        "particles": {"positions": [[-35.0, -30.0], [-30.0, 35.0], [0.0, -40.0], [0.0, 40.0]]},
        "targets": {"grid": {"rows": 2, "cols": 2, "spacing": 10.0}},
        "zones": [{**zone, "max_temperature_rise": 0.5, "keep_out": True}],
        "run": {"max_steps": 25, "stop_rms": 1.0},
    }
    s = _run(data)
    assert s.converged
    # The rise recomputed here on a dense sampling of the zone, for every applied scan.
    z = Zone(centre=(22.0, 0.0), radius=6.0, keep_out=True)
    dense = z.sample_points(spacing=0.1)
    flow = FlowParams(velocity_factor=9.0)
    paths = np.array([seg.path for r in s.records if r.applied for seg in r.decision.segments])
    assert float(np.max(peak_rise(dense, paths, flow))) <= 0.5
    assert not z.inside(_frames(s)).any()
    assert 0 < s.to_dict()["max_zone_temperature_rise_k"] <= 0.5


def test_stages_come_in_order_and_are_held():
    data = {
        **APPROACH,
        "particles": {"positions": SQUARE[:4]},
        "stages": [
            {"hold_steps": 2, "stop_rms": 1.0, "targets": {"positions": SQUARE[:4]}},
            {
                "hold_steps": 2,
                "stop_rms": 1.0,
                "targets": {"ring": {"count": 4, "radius": 8.0}, "placement": "rigid"},
            },
        ],
        "run": {"max_steps": 30, "stop_rms": 1.0},
    }
    s = _run(data)
    hist = s.to_dict()["stage_history"]
    assert s.converged and hist == sorted(hist) and hist[0] == 0 and hist[-1] == 1
    # The first stage was already reached: held for 2 more observations, then stage 1.
    assert hist[:3] == [0, 0, 1]
    placed = s.to_dict()["placement_history"][-1]
    ring = np.array(placed["points_um"])
    np.testing.assert_allclose(np.hypot(*(ring - placed["centre_um"]).T), 8.0, rtol=1e-9)


@pytest.mark.parametrize("loop", [False])
def test_a_transported_bead_tracks_its_moving_target(loop):
    data = {
        "step": {"duration": 1.0},
        "controller": FAST,
        "particles": {"positions": [[0.0, 0.0], [-40.0, -40.0]]},
        "targets": {
            "positions": [[-40.0, -40.0]],
            "assign": "fixed",
            "path": [{"particle": 0, "points": [[0, 0], [10, 0]], "speed": 0.5, "loop": loop}],
        },
        "run": {"max_steps": 12, "stop_rms": 0.0, "max_stalled_steps": 0},
    }
    s = _run(data)
    errors = [e[0] for e in s.to_dict()["tracking_error_history_um"]]
    assert len(errors) == 12 and max(errors[2:]) <= 1.0, errors
    # The bead went along the path: after 12 s its target is 6 µm on.
    assert s.final_positions[0, 0] == pytest.approx(6.0, abs=1.0)
