"""The controller knows about contacts (issue 19, item 2): `[model] contacts = true`.

Analytic cases: two touching beads pushed head-on (hard spheres stay 2 r apart, point
particles do not), and a bead caged by six stuck beads in contact (no path can move it:
every improving plan of the point model is blocked, so the step stalls "jammed").
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.distance import pdist
from tvflow.engine import (
    ControllerParams,
    ObjectiveParams,
    ScenarioError,
    flow_model,
    make_controller,
    scenario_from_dict,
)
from tvflow.engine._stall import explain_stall
from tvflow.kernels import FlowParams

ON_PATH = np.array([0.0, 0.0, 0.0])


@pytest.fixture(scope="module")
def model():
    return flow_model(FlowParams(velocity_factor=1.0), mode="table")


def _mpc(model, *, contacts: bool, period: float = 1.0):
    ctl = make_controller(
        ControllerParams(method="mpc", window=(-30, -30, 30, 30), max_candidates=256),
        model=model,
        objective=ObjectiveParams(),
        period=period,
        rng=1,
    )
    if contacts:
        ctl.set_contacts(1.5)
    return ctl


def test_touching_beads_pushed_head_on_stay_two_radii_apart_in_the_prediction(model):
    # The bead on the path moves towards -x faster than the one touching it behind.
    p = np.array([[0.0, 0.0], [-3.0, 0.0]])
    n = 2000
    points = model.trajectories(p, ON_PATH[None], scan_count=n)[0]
    assert np.linalg.norm(points[0] - points[1]) < 2.9  # point particles overlap
    hard = _mpc(model, contacts=True).contact_final(p, ON_PATH, n)
    assert np.linalg.norm(hard[0] - hard[1]) >= 3.0 * (1 - 1e-3)
    # Both moved towards -x: the front bead pushed the one behind it.
    assert hard[0, 0] < 0 and hard[1, 0] < p[1, 0]
    assert _mpc(model, contacts=False).contact_final(p, ON_PATH, n) == pytest.approx(points)


def test_the_decision_keeps_every_pair_apart_with_contacts(model):
    # Two touching beads, each with its target through the other (a swap).
    p = np.array([[0.0, 0.0], [-3.0, 0.0]])
    t = p[::-1].copy()
    d = _mpc(model, contacts=True).propose(p, t, assignment=np.array([0, 1]))
    assert d.predicted_positions is not None
    assert pdist(d.predicted_positions).min() >= 3.0 * (1 - 1e-3)


def test_a_caged_bead_is_jammed_and_the_stall_says_so(model):
    ang = np.arange(6) * np.pi / 3
    p = np.vstack([[0.0, 0.0], 3.0 * np.column_stack([np.cos(ang), np.sin(ang)])])
    t = p.copy()
    t[0] = [20.0, 0.0]  # out through the cage
    points = _mpc(model, contacts=False)
    points.set_stuck(range(1, 7))
    free = points.propose(p, t, assignment=np.arange(7))
    assert free.path is not None  # as points, it walks through the cage
    assert pdist(free.predicted_positions).min() < 2.0
    hard = _mpc(model, contacts=True)
    hard.set_stuck(range(1, 7))
    d = hard.propose(p, t, assignment=np.arange(7))
    assert d.path is None and hard.jammed
    assert d.stall_reason.startswith("jammed")


def test_the_jam_reason_is_its_own_line():
    line = explain_stall(
        positions=np.zeros((2, 2)),
        window=(-10, -10, 10, 10),
        half_length=7.77,
        evaluated=10,
        sigma_now=1.0,
        jammed=True,
    )
    assert line.startswith("jammed:") and "contacts" in line


def test_the_key_needs_mpc_and_a_boolean():
    base = {
        "particles": {"positions": [[0.0, 0.0], [10.0, 0.0]]},
        "targets": {"positions": [[5.0, 0.0], [15.0, 0.0]]},
    }
    s = scenario_from_dict({**base, "model": {"contacts": True}})
    assert s.model_contacts
    assert not scenario_from_dict(base).model_contacts
    with pytest.raises(ScenarioError, match=r"model\.contacts must be true or false, got .*'yes'"):
        scenario_from_dict({**base, "model": {"contacts": "yes"}})
    with pytest.raises(ScenarioError, match=r"model\.contacts needs controller\.method = 'mpc'"):
        scenario_from_dict(
            {**base, "model": {"contacts": True}, "controller": {"method": "best-of-batch"}}
        )
    from tvflow.engine import loop_setup

    setup = loop_setup(scenario_from_dict({**base, "model": {"contacts": True}}))
    assert setup.controller.contact_radius == 1.5


def test_a_temperature_limit_on_hard_spheres_turns_contacts_on_by_default():
    # The limit is checked where contacts push the beads (issue 19's temperature bar).
    base = {
        "particles": {"positions": [[0.0, 0.0], [10.0, 0.0]]},
        "targets": {"positions": [[5.0, 0.0], [15.0, 0.0]]},
        "controller": {"max_temperature_rise": 1.0},
    }
    assert scenario_from_dict(base).model_contacts
    points = {**base, "run": {"excluded_volume": False}}
    assert not scenario_from_dict(points).model_contacts
    assert not scenario_from_dict({**base, "model": {"contacts": False}}).model_contacts
