"""Hypothesis fuzzing of scenario + `[hardware]` config files (CI size; the long run is
`benchmarks/fuzz_config.py`): each is valid, or refused with a message (exit 2), never a
traceback."""

from __future__ import annotations

import pytest
from config_fuzz import check_config, config_texts
from hypothesis import HealthCheck, given, settings

pytest.importorskip("tvflow.engine")


@settings(
    max_examples=300,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
@given(config_texts())
def test_fuzzed_configs_are_valid_or_refused_with_a_message(tmp_path, text):
    path = tmp_path / "fuzz.toml"
    path.write_text(text, encoding="utf-8")
    assert check_config(str(path)) in ("valid", "refused")


def test_a_refused_config_exits_2_with_one_line(tmp_path, capsys):
    from tvflow._cli import main

    path = tmp_path / "bad.toml"
    path.write_text("[hardware]\nperiod = 0\n[controller]\nwindow = [-1e20, -1, 1, 1]\n")
    assert main(["run", str(path)]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1


@pytest.mark.parametrize(
    ("layout", "match"),
    [
        ("random = {count = 1000000, window = [-50, -50, 50, 50]}", r"count must be .*1000"),
        ("grid = {rows = 100, cols = 100, spacing = 1.0}", "100 x 100 = 10000 points"),
        ("positions = " + str([[0.0, 0.0]] * 1001), "1001 points"),
        ("positions = [[1e13, 0.0]]", "5000"),
    ],
    ids=["random", "grid", "positions", "far"],
)
def test_scenario_particle_counts_and_coordinates_are_bounded(tmp_path, layout, match):
    import re

    from tvflow._rig_setup import read_config

    path = tmp_path / "big.toml"
    path.write_text(f"[particles]\n{layout}\n[targets]\npositions = [[0.0, 0.0]]\n")
    with pytest.raises(ValueError) as info:
        read_config(str(path))
    assert re.search(match, str(info.value)), str(info.value)
