"""Scenario files (the issue-3 schema) and `tvflow simulate`: valid input and clear errors."""

# ruff: noqa: E501  (ISSUE_EXAMPLE is the issue's schema block, verbatim, comments included)

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from tvflow.engine import (
    ScenarioError,
    builtin_scenarios,
    layout_positions,
    load_scenario,
    parse_scenario,
)
from tvflow.engine._scenario_reader import LayoutGrid, LayoutRandom

ISSUE_EXAMPLE = """
seed = 1
[flow]          # any FlowParams field; omitted = paper default
velocity_factor = 9.0
[step]
duration = 3.35                  # s, the feedback period; scan_count = round(scan_frequency * duration)
[objective]
rms_weight = 0.023               # γ, 1/µm
repulsion_weight = 0.0           # δ
critical_distance = 8.8          # 2d, µm
well_depth = 1.0                 # ε
[controller]
method = "random-search"         # or "best-of-batch"
required_improvement = 0.05      # p
durations = [3.35]               # s, scan durations best-of-batch may choose; default = [step.duration]
window = [-88.8, -88.8, 88.8, 88.8]   # scan-centre window, µm: xmin, ymin, xmax, ymax
max_candidates = 20000
batch = 1024
min_path_distance = 0.0          # µm
[particles]
positions = [[-40.0, 12.5], [3.0, -50.0]]          # or: random = { count = 9, window = [-66.6, -66.6, 66.6, 66.6] }
[targets]
positions = [[0.0, 0.0], [10.0, 0.0]]              # or: grid = { rows = 3, cols = 3, spacing = 10.0, centre = [0.0, 0.0] }
[run]
max_steps = 200
stop_rms = 0.5                   # µm
max_stalled_steps = 20           # 0 = never stop for stalling
diffusion = 0.0                  # µm²/s, 0 = deterministic
true_velocity_factor = 9.0       # the plant's; default = flow.velocity_factor
detection_noise = 0.0            # µm
"""


def test_the_issue_example_parses_to_the_documented_values():
    sc = parse_scenario(ISSUE_EXAMPLE, source="example.toml")
    assert sc.seed == 1 and sc.name == "example"
    assert sc.flow.velocity_factor == 9.0 and sc.flow.heat_spot_radius == 4.0
    assert sc.period == 3.35 and sc.flow.scan_count(sc.period) == 6700
    assert (sc.objective.rms_weight, sc.objective.repulsion_weight) == (0.023, 0.0)
    c = sc.controller
    assert (c.method, c.required_improvement, c.durations) == ("random-search", 0.05, (3.35,))
    assert c.window == (-88.8, -88.8, 88.8, 88.8)
    assert (c.max_candidates, c.batch, c.min_path_distance) == (20000, 1024, 0.0)
    np.testing.assert_array_equal(sc.particles, [[-40.0, 12.5], [3.0, -50.0]])
    np.testing.assert_array_equal(sc.targets, [[0.0, 0.0], [10.0, 0.0]])
    assert (sc.run.max_steps, sc.run.stop_rms, sc.run.max_stalled_steps) == (200, 0.5, 20)
    assert sc.plant.diffusion == 0.0 and sc.plant.detection_noise == 0.0
    assert sc.true_flow == sc.flow


def test_defaults_and_layouts():
    sc = parse_scenario(
        """
[particles]
random = { count = 9, window = [-66.6, -66.6, 66.6, 66.6], min_distance = 8.8 }
[targets]
grid = { rows = 3, cols = 3, spacing = 10.0, centre = [1.0, -2.0] }
[run]
true_velocity_factor = 4.0
true_amplitude = "constant"
[model]
mode = "exact"
""",
        source="d.toml",
    )
    # Issue 11: a scenario without [controller] gets the default controller, "mpc".
    assert sc.controller.durations is None and sc.controller.method == "mpc"
    assert sc.assign == "hungarian"
    assert sc.true_flow.velocity_factor == 4.0 and sc.true_flow.amplitude == "constant"
    assert sc.flow.velocity_factor == 1.0 and sc.mode == "exact"
    assert isinstance(sc.particles, LayoutRandom) and isinstance(sc.targets, LayoutGrid)
    grid = sc.targets.positions()
    xs, ys = sorted(set(grid[:, 0])), sorted(set(grid[:, 1]))
    np.testing.assert_allclose(xs, [-9.0, 1.0, 11.0])
    np.testing.assert_allclose(ys, [-12.0, -2.0, 8.0])
    pts = layout_positions(sc.particles, np.random.default_rng(0))
    assert pts.shape == (9, 2) and (np.abs(pts) <= 66.6).all()
    d = np.hypot(*(pts[:, None] - pts[None]).T)[np.triu_indices(9, 1)]
    assert d.min() >= 8.8


BASE = """
[particles]
positions = [[0.0, 0.0], [20.0, 0.0]]
[targets]
positions = [[5.0, 5.0], [15.0, 5.0]]
"""


@pytest.mark.parametrize(
    "text, expect",
    [
        (
            "seed = 1\n[controller]\nmax_candidate = 10\n",
            r"unknown key 'max_candidate' in \[controller\].*max_candidates",
        ),
        ("sed = 1\n", "unknown key 'sed'"),
        ("[flow]\nvelocity = 2.0\n", r"unknown key 'velocity' in \[flow\]"),
        ("[run]\nmax_step = 2\n", r"'max_step'.*\[run\]"),
        ("[controller]\nmax_candidates = 'many'\n", "controller.max_candidates"),
        ("[controller]\nmax_candidates = 0\n", "controller.max_candidates"),
        (
            "[controller]\nmax_candidates = 1000000000000\n",
            r"controller\.max_candidates must be an integer in \[1, 10000000\]",
        ),
        ("[controller]\nrequired_improvement = 1.5\n", "controller.required_improvement"),
        ("[controller]\nmethod = 'greedy'\n", "controller.method"),
        (
            "[controller]\nwindow = [10.0, 0.0, -10.0, 5.0]\n",
            "controller.window.*cannot contain a path",
        ),
        (
            "[controller]\nwindow = [0.0, 0.0, 0.0, 0.0]\n",
            "controller.window.*cannot contain a path",
        ),
        ("[controller]\ndurations = [5.0]\n", r"controller.durations\[0\]"),
        ("[step]\nduration = -1.0\n", "step.duration"),
        ("[flow]\nvelocity_factor = -2.0\n", "flow.velocity_factor"),
        ("[flow]\nscan_length = 'long'\n", "flow.scan_length"),
        ("[objective]\ncritical_distance = 0.0\n", "objective.critical_distance"),
        ("[run]\ndiffusion = -0.1\n", "run.diffusion"),
        ("[run]\nstop_rms = true\n", "run.stop_rms"),
        ("[run]\ntrue_amplitude = 'square'\n", "run.true_amplitude"),
        ("[model]\nmode = 'fast'\n", "model.mode"),
    ],
)
def test_bad_values_and_unknown_keys_name_the_field(text, expect):
    with pytest.raises(ScenarioError, match=expect):
        parse_scenario(text + BASE, source="bad.toml")


def test_syntax_error_reports_the_line():
    text = "seed = 1\n[controller]\nmax_candidates = = 3\n" + BASE
    with pytest.raises(ScenarioError, match=r"bad\.toml.*line 3"):
        parse_scenario(text, source="bad.toml")


@pytest.mark.parametrize(
    "layout, expect",
    [
        (
            "[particles]\npositions = [[0.0, 0.0], [1.0, 2.0], [3.0, 3.0]]\n"
            "[targets]\npositions = [[0.0, 0.0], [10.0, 0.0]]\n",
            "differ in count: 3 particles, 2 targets",
        ),
        (
            "[particles]\nrandom = { count = 4, window = [0.0, 0.0, 10.0, 10.0] }\n"
            "[targets]\ngrid = { rows = 3, cols = 3, spacing = 10.0 }\n",
            "4 particles, 9 targets",
        ),
        (
            "[particles]\npositions = [[0.0, nan], [1.0, 2.0]]\n"
            "[targets]\npositions = [[0.0, 0.0], [10.0, 0.0]]\n",
            r"particles.positions\[0\]\[1\] must be finite",
        ),
        (
            "[particles]\npositions = [[0.0, 0.0], [1.0, 2.0]]\n"
            "[targets]\npositions = [[0.0, 0.0], [inf, 0.0]]\n",
            r"targets.positions\[1\]\[0\] must be finite",
        ),
        (
            "[particles]\npositions = [[0.0, 0.0, 1.0]]\n[targets]\npositions = [[0.0, 0.0]]\n",
            r"particles.positions\[0\] must be a list of 2",
        ),
        (
            "[particles]\nrandom = { count = 2, window = [5.0, 0.0, 5.0, 10.0] }\n"
            "[targets]\npositions = [[0.0, 0.0], [10.0, 0.0]]\n",
            "particles.random.window",
        ),
        (
            "[particles]\nrandom = { count = 2, windows = [0.0, 0.0, 5.0, 10.0] }\n"
            "[targets]\npositions = [[0.0, 0.0], [10.0, 0.0]]\n",
            "unknown key 'windows'",
        ),
        (
            "[particles]\npositions = [[0.0, 0.0]]\ngrid = { rows = 1, cols = 1, spacing = 1.0 }\n"
            "[targets]\npositions = [[0.0, 0.0]]\n",
            "exactly one of",
        ),
        ("[targets]\npositions = [[0.0, 0.0]]\n", r"\[particles\] is required"),
    ],
)
def test_bad_layouts(layout, expect):
    with pytest.raises(ScenarioError, match=expect):
        parse_scenario(layout, source="bad.toml")


def test_builtin_scenarios_load_by_name_and_match_the_paper_setting():
    names = builtin_scenarios()
    assert {"grid3x3-approach", "grid3x3-repulsion", "grid3x3-expansion"} <= set(names)
    # The paper's Fig. 2 set; "swap" (issue 11) goes beyond the paper and is checked below.
    for name in [n for n in names if n.startswith("grid3x3")]:
        sc = load_scenario(name)
        assert sc.name == name
        assert sc.flow.velocity_factor == 9.0 and sc.period == 3.35
        assert sc.controller.window == (-88.8, -88.8, 88.8, 88.8)  # 177.6 µm square
        n = len(layout_positions(sc.particles, np.random.default_rng(0)))
        assert n == 9
        grid = sc.targets.positions() if isinstance(sc.targets, LayoutGrid) else sc.targets
        d = np.hypot(*(grid[:, None] - grid[None]).T)[np.triu_indices(9, 1)]
        assert d.min() >= sc.objective.critical_distance  # targets outside the repulsion
    approach = load_scenario("grid3x3-approach")
    assert approach.particles.window == (-66.6, -66.6, 66.6, 66.6)  # 133.2 µm square
    assert load_scenario("grid3x3-repulsion").objective.repulsion_weight == 1.0
    swap = load_scenario("swap")
    assert swap.assign == "fixed" and swap.controller.method == "mpc"
    assert swap.objective.repulsion_weight == 1.0
    # Labelled: particle i's target is the mirror image of its start (the groups swap).
    np.testing.assert_allclose(swap.targets[:4], swap.particles[4:])
    np.testing.assert_allclose(swap.targets[4:], swap.particles[:4])
    assert approach.objective.repulsion_weight == 0.0
    exp = load_scenario("grid3x3-expansion")
    width = np.ptp(exp.targets.positions()[:, 0])
    assert width == pytest.approx(10 * 8.8)  # edge-to-edge 10 × 2d


def test_unknown_scenario_name_and_missing_file(tmp_path):
    with pytest.raises(ScenarioError, match=r"neither a \.toml file nor a built-in"):
        load_scenario("grid9x9")
    with pytest.raises(FileNotFoundError):
        load_scenario(tmp_path / "missing.toml")


# ------------------------------------------------------------------ the CLI
CLI_SCENARIO = """
seed = 2
[flow]
velocity_factor = 9.0
[step]
duration = 0.5
[controller]
method = "best-of-batch"
durations = [0.5, 0.1]
max_candidates = 64
batch = 64
[particles]
positions = [[-20.0, 12.5], [3.0, -20.0]]
[targets]
positions = [[0.0, 0.0], [10.0, 0.0]]
[run]
max_steps = 3
stop_rms = 0.5
"""

SUMMARY_KEYS = {
    "converged",
    "steps",
    "stalled_steps",
    "final_rms_um",
    "rms_history_um",
    "min_pair_distance_um",
    "path_distance_history_um",
    "duration_history_s",
    "decision_ms_median",
    "candidates_median",
    "seed",
}


def _main(argv):
    from tvflow._cli import main

    return main(argv)


def test_cli_simulate_writes_the_json_summary(tmp_path, capsys):
    f = tmp_path / "s.toml"
    f.write_text(CLI_SCENARIO)
    out = tmp_path / "out.json"
    rrd = tmp_path / "s.rrd"
    assert _main(["simulate", str(f), "--seed", "5", "--json", str(out), "--rrd", str(rrd)]) == 0
    assert rrd.stat().st_size > 0  # the rerun recording of the run
    summary = json.loads(out.read_text())
    assert SUMMARY_KEYS <= set(summary)
    assert summary["seed"] == 5 and summary["steps"] == 3
    assert len(summary["rms_history_um"]) == summary["steps"] + 1
    assert len(summary["path_distance_history_um"]) == summary["steps"]
    assert set(summary["duration_history_s"]) <= {0.0, 0.5, 0.1}
    assert summary["final_rms_um"] == summary["rms_history_um"][-1]
    assert summary["rms_history_um"][-1] < summary["rms_history_um"][0]
    assert isinstance(summary["converged"], bool)
    assert summary["candidates_median"] == 128  # 64 paths × 2 durations
    assert "s (seed 5, best-of-batch)" in capsys.readouterr().out


def test_cli_errors_exit_2_with_the_message(tmp_path, capsys):
    f = tmp_path / "bad.toml"
    f.write_text(CLI_SCENARIO.replace("max_steps = 3", "max_step = 3"))
    assert _main(["simulate", str(f)]) == 2
    err = capsys.readouterr().err
    assert "tvflow simulate: error:" in err and "max_step" in err
    assert _main(["simulate", "no-such-scenario"]) == 2
    assert _main(["simulate", str(tmp_path / "nothing.toml")]) == 2


def test_cli_lists_builtins(capsys):
    assert _main(["simulate", "--list"]) == 0
    assert "grid3x3-approach" in capsys.readouterr().out


def test_json_has_no_nan(tmp_path):
    f = tmp_path / "stall.toml"
    f.write_text(
        CLI_SCENARIO.replace(
            'method = "best-of-batch"', 'method = "random-search"\nrequired_improvement = 1.0'
        ).replace("durations = [0.5, 0.1]", "")
    )
    out = tmp_path / "o.json"
    assert _main(["simulate", str(f), "--json", str(out), "--no-rerun"]) == 0
    text = out.read_text()
    assert "NaN" not in text
    s = json.loads(text)
    assert s["stalled_steps"] == 3 and s["path_distance_history_um"] == [None] * 3
    assert s["duration_history_s"] == [0.0] * 3 and not math.isnan(s["final_rms_um"])
