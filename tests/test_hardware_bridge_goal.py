"""The bridge's `targets` message with goal keys (issue 20): validated like the scenario
keys (by `tvflow.core`), refused in one line naming the key, and steering the `Runner`
that drives the `BridgePlant` over loopback."""

from __future__ import annotations

import time

import numpy as np
import pytest
from hardware_fakes import FakeController, FakeLabVIEW, driven
from tvflow.hardware import BridgeServer, ProtocolError
from tvflow.hardware._protocol import parse_client_message


class Recording(FakeController):
    """The fake controller, keeping the targets and constraints it was given."""

    def __init__(self) -> None:
        super().__init__(duration=0.4)
        self.targets: list[np.ndarray] = []
        self.constraints = None

    def set_constraints(self, constraints) -> None:
        self.constraints = constraints

    def propose(self, positions, targets, *, assignment=None):
        self.targets.append(np.asarray(targets, dtype=float))
        return super().propose(positions, targets, assignment=assignment)


def test_goal_keys_parse_into_the_same_goal_as_a_scenario():
    msg = parse_client_message(
        {
            "type": "targets",
            "contact": [{"pairs": [[0, 1]], "gap": 0.5}],
            "apart": [{"all": True, "min_distance": 6.0}],
            "zones": [{"circle": {"centre": [40, 0], "radius": 5}, "keep_out": True}],
        }
    )
    assert msg.positions is None
    (stage,) = msg.goal.stages
    assert stage.contact[0].distance == 0.5 and stage.apart[0].every
    assert msg.goal.zones[0].radius == 5.0


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        ({"contact": [{"pairs": [[2, 2]]}]}, r"contact\[0\]\.pairs\[0\] pairs bead 2 with itself"),
        (
            {"path": [{"particle": 0, "points": [[0, 0], [5, 0]], "speed": -1}]},
            r"targets\.path\[0\]\.speed must be > 0 µm/s, got -1",
        ),
        ({"placement": "mirror"}, r"targets\.placement must be one of"),
        (
            {"zones": [{"circle": {"centre": [0, 0], "radius": 3}, "keep_out": True}]},
            r"zones\[0\] overlaps targets point 0",
        ),
        ({"assign": "nearest"}, r"assign must be 'hungarian' or 'fixed'"),
    ],
)
def test_wrong_goal_keys_are_a_one_line_protocol_error(extra, message):
    with pytest.raises(ProtocolError, match=message) as info:
        parse_client_message({"type": "targets", "positions": [[0, 0], [20, 0]], **extra})
    assert "\n" not in str(info.value)


def test_a_goal_over_loopback_steers_to_the_contact_and_path_targets():
    ctl = Recording()
    plant = driven(ctl, period=1.0)
    srv = BridgeServer(plant, client_timeout=10.0, message_timeout=1.0).start()
    t0 = time.monotonic()
    try:
        with FakeLabVIEW(srv.address, timeout=5.0) as c:
            c.send(
                {
                    "type": "targets",
                    "contact": [{"pairs": [[0, 1]], "gap": 0.0}],
                    "path": [{"particle": 2, "points": [[0, 50], [100, 50]], "speed": 2.0}],
                    "apart": [{"pairs": [[0, 2]], "min_distance": 8.0}],
                }
            )
            pts = [[-20.0, 0.0], [20.0, 0.0], [0.0, 50.0]]
            c.send({"type": "positions", "frame": 1, "positions": pts})
            reply = c.recv()
    finally:
        srv.stop()
    waited = time.monotonic() - t0
    assert reply["type"] == "scan", reply
    t1 = ctl.targets[0]
    # The contact pair aims at its midpoint ± 1.5 µm (two 1.5 µm beads, no gap).
    np.testing.assert_allclose(t1[:2], [[-1.5, 0.0], [1.5, 0.0]], atol=1e-12)
    # The path's bead aims where its target is one period (1 s) on, at 2 µm/s: 2 µm along
    # (the path starts with this frame; the rest is the plant clock's lag).
    assert 2.0 - 1e-9 <= t1[2, 0] <= 2.0 + 2.0 * waited and t1[2, 1] == 50.0
    np.testing.assert_array_equal(ctl.constraints.pairs, [[0, 2]])


def test_an_unknown_bead_is_refused_naming_the_key():
    plant = driven(Recording(), period=1.0)
    srv = BridgeServer(plant, client_timeout=10.0, message_timeout=1.0).start()
    try:
        with FakeLabVIEW(srv.address, timeout=5.0) as c:
            c.send({"type": "targets", "contact": [{"pairs": [[0, 5]]}]})
            c.send({"type": "positions", "frame": 1, "positions": [[0.0, 0.0], [10.0, 0.0]]})
            reply = c.recv()
    finally:
        srv.stop()
    assert reply["type"] == "error", reply
    assert "unknown bead 5" in reply["message"] and "objective.contact" in reply["message"]
