"""Every example on docs/objectives.md is tested: each TOML block is a scenario that parses
to the goal it shows, and each JSON block is a bridge `targets` message whose goal keys
validate as the scenario keys do."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
from tvflow.core import GOAL_MESSAGE_KEYS, goal_from_dict, message_goal_keys
from tvflow.engine import parse_scenario

PAGE = Path(__file__).resolve().parents[1] / "docs" / "objectives.md"


def _blocks(kind: str) -> list[str]:
    return re.findall(rf"```{kind}\n(.*?)```", PAGE.read_text(encoding="utf-8"), flags=re.S)


def test_the_page_has_an_example_of_each_objective():
    assert len(_blocks("toml")) == 6 and len(_blocks("json")) == 6


@pytest.mark.parametrize("index", range(6))
def test_every_scenario_example_parses_to_a_goal(index):
    sc = parse_scenario(_blocks("toml")[index], source=f"objectives.md#{index}")
    assert sc.goal is not None
    stage = sc.goal.stages[0]
    kinds = [
        stage.placement != "fixed",
        bool(stage.contact),
        bool(stage.apart),
        bool(stage.paths),
        len(sc.goal.stages) > 1,
        bool(sc.goal.zones),
    ]
    assert kinds[index], f"example {index} does not show its objective"


@pytest.mark.parametrize("index", range(6))
def test_every_bridge_example_validates_like_the_scenario(index):
    msg = json.loads(_blocks("json")[index])
    assert msg["type"] == "targets"
    assert set(msg) <= GOAL_MESSAGE_KEYS | {"type", "positions"}
    pattern = np.array(msg["positions"], dtype=float) if "positions" in msg else None
    goal = goal_from_dict(
        message_goal_keys(msg), particle_count=None, pattern=pattern, stop_rms=0.5
    )
    assert goal is not None
    toml = parse_scenario(_blocks("toml")[index], source="page").goal
    assert len(goal.stages) == len(toml.stages) and len(goal.zones) == len(toml.zones)
