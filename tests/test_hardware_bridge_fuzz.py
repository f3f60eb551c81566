"""Hypothesis fuzzing of the bridge's framing and messages (CI size; the long run is
`benchmarks/fuzz_bridge.py`). Invariants: the server stays up, every frame gets a reply or
a documented close, errors are at most 1 KiB, and no reply leaves the safe field."""

from __future__ import annotations

import pytest
from bridge_fuzz import bodies, check_session, frame, good_client_served, make_server
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

FUZZ = settings(
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)


@pytest.fixture(scope="module")
def server():
    srv = make_server()
    yield srv
    srv.stop()


@settings(FUZZ, max_examples=500)
@given(st.lists(bodies(), min_size=1, max_size=3))
def test_fuzzed_frames_never_hang_or_stop_the_server(server, frames):
    outcome = check_session(server, b"".join(frame(b) for b in frames))
    assert outcome == "answered"  # honest headers: the connection always goes on


@settings(FUZZ, max_examples=40)
@given(bodies(), st.integers(-40, 120))
def test_lying_headers_get_an_error_and_resynchronise_or_close(server, body, delta):
    check_session(server, frame(body, delta=delta))
    good_client_served(server)
