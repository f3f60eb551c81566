"""Who may steer the beads: the shared token, target ownership, and the safe field."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from hardware_fakes import FakeController, FakeDecision, FakeLabVIEW, driven
from tvflow.hardware import BridgeServer, HardwareValueError, SafeField
from tvflow.hardware._bridge_access import is_loopback

TARGETS = [[0.0, 0.0], [10.0, 0.0]]
OTHER_TARGETS = [[-5.0, 3.0], [14.0, -2.0]]
TOKEN = "s3cret-token-for-tests"


def _positions(frame, pts, **extra):
    return {"type": "positions", "frame": frame, "positions": pts, **extra}


# -- binding ---------------------------------------------------------------------------
@pytest.mark.parametrize("host", ["0.0.0.0", "::", "192.168.10.7", "lab-pc.example"])
def test_a_non_loopback_host_needs_a_token(host):
    with pytest.raises(HardwareValueError, match=r"not loopback.*token"):
        BridgeServer(driven(FakeController()), host=host)


@pytest.mark.parametrize("host", ["", "  "])
def test_an_empty_host_is_refused(host):
    with pytest.raises(HardwareValueError, match="empty host would bind every interface"):
        BridgeServer(driven(FakeController()), host=host, token=TOKEN)


def test_loopback_names():
    assert all(map(is_loopback, ["127.0.0.1", "127.5.0.1", "::1", "localhost"]))
    assert not any(map(is_loopback, ["0.0.0.0", "::", "10.0.0.1", "", "example.org"]))


def test_every_interface_with_a_token_binds():
    with BridgeServer(driven(FakeController()), host="0.0.0.0", token=TOKEN) as srv:
        assert srv.address[0] == "0.0.0.0"


# -- the token -------------------------------------------------------------------------
@pytest.fixture
def guarded():
    service = driven(FakeController(duration=0.4), targets=TARGETS)
    with BridgeServer(service, token=TOKEN, message_timeout=1.0) as srv:
        yield srv


@pytest.mark.parametrize(
    "first",
    [
        {"type": "heartbeat"},
        {"type": "heartbeat", "token": "wrong"},
        {"type": "heartbeat", "token": TOKEN[:-1]},
        {"type": "heartbeat", "token": 12345},
        _positions(1, OTHER_TARGETS),
        {"type": "targets", "positions": OTHER_TARGETS, "token": TOKEN + "x"},
    ],
    ids=["none", "wrong", "prefix", "not-a-string", "positions-without", "targets-wrong"],
)
def test_without_the_token_a_client_gets_an_error_and_is_closed(guarded, first):
    with FakeLabVIEW(guarded.address) as c:
        reply = c.ask(first)
        assert reply["type"] == "error" and "authentication failed" in reply["message"]
        assert c.recv() is None
    with FakeLabVIEW(guarded.address) as c:  # the targets did not change
        assert c.ask(_positions(2, TARGETS, token=TOKEN)) == {"type": "idle", "frame": 2}


def test_the_token_rides_on_the_first_message_only(guarded):
    with FakeLabVIEW(guarded.address) as c:
        c.send({"type": "heartbeat", "token": TOKEN})
        assert c.ask(_positions(1, OTHER_TARGETS))["type"] == "scan"
        assert c.ask(_positions(2, TARGETS)) == {"type": "idle", "frame": 2}


# -- ownership -------------------------------------------------------------------------
def test_a_second_client_cannot_change_the_targets(guarded):
    with FakeLabVIEW(guarded.address) as a, FakeLabVIEW(guarded.address) as b:
        a.send({"type": "targets", "positions": TARGETS, "token": TOKEN})
        assert a.ask(_positions(1, TARGETS)) == {"type": "idle", "frame": 1}
        reply = b.ask({"type": "targets", "positions": OTHER_TARGETS, "token": TOKEN})
        assert reply["type"] == "error" and "another client" in reply["message"]
        # a's replies still follow a's targets: at them, nothing to do
        assert a.ask(_positions(2, TARGETS)) == {"type": "idle", "frame": 2}
        assert a.ask(_positions(3, OTHER_TARGETS))["type"] == "scan"


def test_the_owner_may_reconnect_within_the_grace_and_others_wait():
    service = driven(FakeController(), targets=TARGETS)
    with BridgeServer(service, owner_grace=30.0) as srv:
        with FakeLabVIEW(srv.address) as a:
            assert a.ask(_positions(1, OTHER_TARGETS))["type"] == "scan"
            assert srv.owner is not None
        deadline = time.monotonic() + 5
        while srv.owner is not None and time.monotonic() < deadline:
            time.sleep(0.01)
        assert srv.owner is None
        # Another host would be refused for 30 s; the owner's host (loopback) takes over.
        with FakeLabVIEW(srv.address) as again:
            assert again.ask(_positions(2, OTHER_TARGETS))["type"] == "scan"


def test_a_foreign_host_waits_out_the_grace():
    srv = BridgeServer(driven(FakeController(), targets=TARGETS), owner_grace=30.0)
    with srv:
        from tvflow.hardware._bridge_access import Client  # the claim logic, without sockets

        first = Client(None, ("10.0.0.1", 5000))  # type: ignore[arg-type]
        foreign = Client(None, ("10.0.0.2", 5001))  # type: ignore[arg-type]
        same = Client(None, ("10.0.0.1", 5002))  # type: ignore[arg-type]
        assert srv._claim(first) and not srv._claim(foreign)
        srv._release(first)
        assert not srv._claim(foreign)  # within the grace
        assert srv._claim(same)
        srv._release(same)
        srv._grace_until = 0.0  # the grace is over
        assert srv._claim(foreign)


# -- the safe field --------------------------------------------------------------------
class WideController:
    """Proposes paths with centres uniform in a ±1000 µm window at any angle."""

    def __init__(self, seed=0):
        self.rng = np.random.default_rng(seed)

    def propose(self, positions, targets, **_):
        cx, cy = self.rng.uniform(-1000.0, 1000.0, 2)
        if self.rng.random() < 0.2:  # now and then a path right at the edge of ±50
            cx, cy = self.rng.uniform(-50.0, 50.0, 2)
        return FakeDecision(np.array([cx, cy, self.rng.uniform(0, 2 * math.pi)]), 0.5)


def test_with_a_1000_um_window_and_a_50_um_safe_field_no_reply_leaves_the_field():
    field = SafeField(-50.0, -50.0, 50.0, 50.0)
    service = driven(WideController(), targets=TARGETS, safe_field=field)
    scans = refused = 0
    with BridgeServer(service) as srv, FakeLabVIEW(srv.address) as c:
        for k in range(400):
            reply = c.ask(_positions(k, OTHER_TARGETS))
            assert reply["frame"] == k
            if reply["type"] == "scan":
                scans += 1
                a = reply["angle"]
                half = 0.5 * reply["length"]
                for s in (-half, half):  # both ends of the path, computed here
                    x = reply["centre"][0] + s * math.cos(a)
                    y = reply["centre"][1] + s * math.sin(a)
                    assert -50.0 <= x <= 50.0 and -50.0 <= y <= 50.0, reply
            else:
                assert reply["type"] == "idle" and "safe field" in reply["reason"]
                refused += 1
    assert scans > 0 and refused > 0
    assert service.refused_scans == refused


def test_the_controller_window_is_cut_to_the_safe_field():
    pytest.importorskip("tvflow.engine")
    from tvflow._rig_setup import default_scenario
    from tvflow._safety import within_safe_field

    scenario = default_scenario()
    wide = scenario.controller.__class__(window=(-1000.0, -1000.0, 1000.0, 1000.0))
    from dataclasses import replace

    scenario = replace(scenario, controller=wide)
    field = SafeField(-50.0, -50.0, 50.0, 50.0)
    cut = within_safe_field(scenario, field)
    half = scenario.flow.half_length
    assert cut.controller.window == pytest.approx((-50 + half, -50 + half, 50 - half, 50 - half))
    # any centre in that window, at any angle, keeps the whole path inside
    rng = np.random.default_rng(1)
    x0, y0, x1, y1 = cut.controller.window
    for cx, cy, a in zip(
        rng.uniform(x0, x1, 500), rng.uniform(y0, y1, 500), rng.uniform(0, 7, 500), strict=True
    ):
        assert field.contains_path((cx, cy), a, 2 * half)
    with pytest.raises(ValueError, match="too small"):
        within_safe_field(scenario, SafeField(-5.0, -5.0, 5.0, 5.0))


@pytest.mark.parametrize(
    ("value", "match"),
    [
        ([0, 0, 1], "xmin, ymin, xmax, ymax"),
        ([10, 0, -10, 5], "xmin < xmax"),
        ([0, 0, float("nan"), 1], "finite"),
        ([-1e9, -1, 1, 1], r"^safe_field\.xmin must be in \[-5000, 5000\] µm, got -1000000000\.0$"),
        ("abcd", "must be a number"),
    ],
)
def test_bad_safe_fields_are_refused(value, match):
    with pytest.raises(HardwareValueError, match=match):
        SafeField.of(value)
