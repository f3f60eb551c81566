"""Scenario keys of issue 20 (placement, pairs, paths, stages, zones): parsed into a `Goal`,
refused with one-line errors naming the key, and written back into recordings."""

from __future__ import annotations

import math

import numpy as np
import pytest
from tvflow.core import Placement
from tvflow.engine import ScenarioError, parse_scenario
from tvflow.engine._recording import scenario_to_dict

HEAD = """
[controller]
method = "mpc"
max_candidates = 128
[particles]
positions = [[-20.0, 0.0], [20.0, 0.0], [0.0, 30.0]]
"""


def _parse(text: str):
    return parse_scenario(HEAD + text, source="t.toml")


def test_plain_targets_have_no_goal():
    sc = _parse("[targets]\npositions = [[0, 0], [10, 0], [0, 10]]\n")
    assert sc.goal is None


def test_placement_and_a_ring_layout():
    sc = _parse(
        "[targets]\nring = { count = 3, radius = 10.0, centre = [5.0, 0.0] }\n"
        'placement = "rigid"\nanchor = [1.0, 2.0]\nanchor_weight = 0.5\n'
    )
    (stage,) = sc.goal.stages
    assert stage.placement == Placement.RIGID.value
    assert stage.anchor == (1.0, 2.0) and stage.anchor_weight == 0.5
    np.testing.assert_allclose(np.hypot(*(stage.pattern - [5.0, 0.0]).T), 10.0)


def test_pair_objectives_need_no_targets_table():
    sc = _parse(
        "[[objective.contact]]\npairs = [[0, 1]]\ngap = 0.2\n"
        "[[objective.apart]]\npairs = [[0, 2], [1, 2]]\nmin_distance = 8.0\n"
    )
    assert sc.targets is None
    (stage,) = sc.goal.stages
    np.testing.assert_array_equal(stage.contact[0].pairs, [[0, 1]])
    assert stage.contact[0].distance == 0.2
    assert stage.apart[0].distance == 8.0
    # The ObjectiveParams are untouched by the pair keys.
    assert sc.objective.rms_weight == pytest.approx(0.023)


def test_contact_distances_use_the_samples_bead_radius():
    """A contact pair of 2 µm beads with a 0.2 µm gap aims at 2 + 2 + 0.2 µm: the goal's
    radii are the scenario's [particles] radius, not the 1.5 µm default."""
    text = HEAD.replace("[particles]\n", "[particles]\nradius = 2.0\n")
    sc = parse_scenario(text + "[[objective.contact]]\npairs = [[0, 1]]\ngap = 0.2\n")
    np.testing.assert_allclose(sc.goal.bead_radii(3), [2.0, 2.0, 2.0])
    default = _parse("[[objective.contact]]\npairs = [[0, 1]]\n")
    np.testing.assert_allclose(default.goal.bead_radii(3), 1.5)


def test_apart_all_pairs():
    sc = _parse("[[objective.apart]]\nall = true\nmin_distance = 5.0\n")
    (apart,) = sc.goal.stages[0].apart
    assert apart.every
    np.testing.assert_array_equal(apart.pairs_for(3), [[0, 1], [0, 2], [1, 2]])


def test_a_path_with_the_other_beads_on_targets():
    sc = _parse(
        "[targets]\npositions = [[0.0, 0.0], [40.0, 40.0]]\n"
        "[[targets.path]]\nparticle = 2\npoints = [[0, 30], [30, 30]]\nspeed = 0.5\nloop = true\n"
    )
    (path,) = sc.goal.stages[0].paths
    assert path.particle == 2 and path.loop and path.speed == 0.5
    assert path.length == pytest.approx(60.0)  # there and back along the closed polyline


def test_stages_and_zones():
    sc = _parse(
        "[[stages]]\nhold_steps = 5\nstop_rms = 1.0\n"
        '[stages.targets]\ngrid = { rows = 1, cols = 3, spacing = 10.0 }\nplacement = "translate"\n'
        "[[stages]]\n[stages.targets]\nring = { count = 3, radius = 8.0 }\n"
        "[[stages.objective.apart]]\npairs = [[0, 1]]\nmin_distance = 6.0\n"
        "[[zones]]\ncircle = { centre = [60.0, 0.0], radius = 10.0 }\n"
        "max_temperature_rise = 0.5\nkeep_out = true\n"
        "[[zones]]\npolygon = [[-60, -60], [-50, -60], [-50, -50]]\nkeep_out = true\n"
    )
    a, b = sc.goal.stages
    assert a.hold_steps == 5 and a.stop_rms == 1.0 and a.placement == "translate"
    assert b.stop_rms == sc.run.stop_rms and b.apart[0].distance == 6.0
    z0, z1 = sc.goal.zones
    assert z0.radius == 10.0 and z0.max_temperature_rise == 0.5 and z0.keep_out
    assert z1.polygon.shape == (3, 2) and z1.max_temperature_rise is None


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (
            "[[objective.contact]]\npairs = [[0, 7]]\n",
            r"objective\.contact\[0\]\.pairs\[0\]: unknown bead 7",
        ),
        (
            "[[objective.apart]]\npairs = [[1, 1]]\nmin_distance = 5.0\n",
            r"pairs bead 1 with itself",
        ),
        (
            "[[objective.apart]]\npairs = [[0, 1]]\n",
            r"objective\.apart\[0\]\.min_distance is required",
        ),
        (
            "[[targets.path]]\nparticle = 0\npoints = [[0, 0], [9, 0]]\nspeed = 0\n",
            r"targets\.path\[0\]\.speed must be > 0 µm/s, got 0",
        ),
        (
            "[[targets.path]]\nparticle = 5\npoints = [[0, 0], [9, 0]]\nspeed = 1\n",
            r"targets\.path\[0\]\.particle: unknown bead 5",
        ),
        (
            "[targets]\npositions = [[0, 0], [10, 0], [0, 10]]\n"
            "[[zones]]\ncircle = { centre = [10.0, 1.0], radius = 3.0 }\nkeep_out = true\n",
            r"zones\[0\] overlaps targets point 1",
        ),
        (
            '[targets]\npositions = [[0, 0], [10, 0], [0, 10]]\nplacement = "mirror"\n',
            r"targets\.placement must be one of 'fixed', 'translate', 'rigid'",
        ),
        (
            "[[stages]]\nhold_steps = 1\n[stages.targets]\nring = { count = 3 }\n",
            r"stages\[0\]\.targets\.ring\.radius is required",
        ),
        (
            "[[zones]]\ncircle = { centre = [0.0, 0.0], radius = 3.0 }\n"
            "[[objective.contact]]\npairs = [[0, 1]]\n",
            r"zones\[0\] needs max_temperature_rise or keep_out",
        ),
        (
            "[targets]\npositions = [[0, 0]]\n[[targets.path]]\nparticle = 0\n"
            "points = [[0, 0], [9, 0]]\nspeed = 1\n",
            r"the layout has 1 points for 2 beads",
        ),
    ],
)
def test_wrong_goal_keys_fail_in_one_line_naming_the_key(text, message):
    with pytest.raises(ScenarioError, match=message) as info:
        _parse(text)
    assert "\n" not in str(info.value) and str(info.value).startswith("t.toml: ")


def test_hard_constraints_need_mpc():
    text = HEAD.replace('"mpc"', '"best-of-batch"') + (
        "[[objective.apart]]\npairs = [[0, 1]]\nmin_distance = 5.0\n"
    )
    with pytest.raises(ScenarioError, match=r"need controller\.method = 'mpc'"):
        parse_scenario(text, source="t.toml")


def test_goal_keys_survive_the_recording_header():
    sc = _parse(
        "[targets]\npositions = [[0.0, 0.0], [40.0, 40.0]]\n"
        "[[targets.path]]\nparticle = 2\npoints = [[0, 30], [30, 30]]\nspeed = 0.5\n"
        "[[objective.apart]]\npairs = [[0, 1]]\nmin_distance = 8.0\n"
        "[[zones]]\ncircle = { centre = [60.0, -40.0], radius = 5.0 }\nkeep_out = true\n"
    )
    from tvflow.engine import scenario_from_dict

    again = scenario_from_dict(scenario_to_dict(sc), source="header")
    a, b = sc.goal.stages[0], again.goal.stages[0]
    np.testing.assert_allclose(a.paths[0].points, b.paths[0].points)
    np.testing.assert_array_equal(a.apart[0].pairs, b.apart[0].pairs)
    assert again.goal.zones[0].radius == 5.0
    assert math.isclose(b.paths[0].speed, 0.5)
