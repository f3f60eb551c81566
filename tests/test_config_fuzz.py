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
