"""The closed-loop runner on the simulated microscope with an analytic fake controller:
timing, overruns, sinks, and that every way a run can end leaves the laser off."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest
from hardware_fakes import FakeController, FakeDecision
from tvflow.hardware import (
    Detector,
    HardwareError,
    HardwareGlitch,
    HardwareTimeout,
    SimCameraSettings,
    SimMicroscope,
)
from tvflow.hardware._runner import JsonlSink, MemorySink, Runner, RunnerSettings
from tvflow.kernels import FlowParams

TARGETS = np.array([[0.0, 0.0], [12.0, 0.0]])
START = np.array([[-6.0, 4.0], [15.0, -5.0]])


def _rig(**kw):
    kw.setdefault("diffusion", 0.01)
    return SimMicroscope(
        START,
        params=FlowParams(velocity_factor=3.0),
        seed=2,
        camera=SimCameraSettings(shape=(320, 320)),
        **kw,
    )


def _runner(scope, controller=None, *, sinks=(), **settings):
    settings.setdefault("period", 0.5)
    settings.setdefault("max_steps", 6)
    settings.setdefault("decision_latency", 0.01)
    return Runner(
        scope.camera,
        scope.scanner,
        controller or FakeController(duration=0.3),
        TARGETS,
        detector=Detector(scope.true_calibration),
        settings=RunnerSettings(**settings),
        truth=lambda: scope.positions,
        sinks=sinks,
    )


def test_a_run_records_every_cycle_on_the_period():
    scope = _rig()
    sink = MemorySink()
    summary = _runner(scope, sinks=[sink]).run()
    assert sink.started and sink.summary is summary
    assert summary.reason == "max_steps" and summary.steps == len(sink.records) == 6
    assert summary.overruns == 0 and summary.stalled_steps == 0 and summary.glitches == 0
    times = [r.time for r in sink.records]
    np.testing.assert_allclose(np.diff(times), 0.5, atol=1e-9)  # one frame per period
    for r in sink.records:
        assert r.positions.shape == (2, 2) and r.program is not None
        assert r.program.duration == 0.3 and r.decision_ms >= 0
        # detection matches the truth at the frame, and so do the RMS values
        assert r.rms == pytest.approx(r.rms_true, abs=0.02)
    assert summary.rms_history_um == tuple(r.rms for r in sink.records)
    assert scope.scanner.idle and not scope.camera.running
    assert scope.sample.scans_applied == 6 * 600


def test_overruns_are_counted_and_the_next_frame_waits():
    scope = _rig()
    sink = MemorySink()
    summary = _runner(
        scope, FakeController(duration=0.45), sinks=[sink], decision_latency=0.1, max_steps=3
    ).run()
    assert summary.overruns == 3
    # decision 100 ms + scan 450 ms > 500 ms
    assert all(r.overrun and r.cycle_s == pytest.approx(0.55) for r in sink.records)
    np.testing.assert_allclose(np.diff([r.time for r in sink.records]), 0.55, atol=1e-9)


def test_measured_decision_time_is_charged_on_a_virtual_clock():
    scope = _rig()
    sink = MemorySink()
    _runner(
        scope,
        FakeController(duration=0.1, delay=0.05),
        sinks=[sink],
        decision_latency=None,
        max_steps=2,
    ).run()
    r = sink.records[0]
    assert r.decision_ms >= 50
    # The scan began after the decision: cycle = period, busy = decision + scan.
    assert r.cycle_s == 0.5


def test_stop_rms_ends_the_run():
    scope = _rig()
    summary = _runner(scope, FakeController(tolerance=100.0), stop_rms=50.0).run()
    assert summary.reason == "stop_rms" and summary.steps == 1 and summary.stalled_steps == 1


def test_jsonl_recording_is_flushed_line_by_line(tmp_path):
    path = tmp_path / "run.jsonl"
    scope = _rig()
    summary = _runner(scope, sinks=[JsonlSink(path)], max_steps=3).run()
    lines = [json.loads(x) for x in path.read_text().splitlines()]
    assert [x["type"] for x in lines] == ["start", "step", "step", "step", "end"]
    assert lines[1]["path"] is not None and lines[1]["duration_s"] == 0.3
    assert lines[-1]["steps"] == summary.steps == 3
    assert len(lines[2]["true_positions_um"]) == 2


class _Exploding(FakeController):
    def __init__(self, exc, at: int):
        super().__init__(duration=0.3)
        self.exc, self.at = exc, at

    def propose(self, positions, targets):
        if self.calls == self.at:
            raise self.exc
        return super().propose(positions, targets)


@pytest.mark.parametrize(
    "exc", [KeyboardInterrupt(), RuntimeError("controller crashed")], ids=["ctrl-c", "error"]
)
def test_ctrl_c_and_errors_blank_the_laser_and_flush(tmp_path, exc):
    path = tmp_path / "run.jsonl"
    scope = _rig()
    memory = MemorySink()
    runner = _runner(scope, _Exploding(exc, at=2), sinks=[memory, JsonlSink(path)])
    with pytest.raises(type(exc)):
        runner.run()
    assert scope.scanner.idle and not scope.camera.running
    assert scope.sample._scan is None and scope.sample.spot is None
    expected = "interrupted" if isinstance(exc, KeyboardInterrupt) else "error"
    assert runner.summary.reason == memory.summary.reason == expected
    assert runner.summary.steps == 2
    last = json.loads(path.read_text().splitlines()[-1])
    assert last["type"] == "end" and last["reason"] == expected


def test_ctrl_c_during_a_scan_blanks_the_laser():
    scope = _rig(clock="real")

    class _Interrupting:
        def apply(self, program):
            scope.scanner.apply(program)
            raise KeyboardInterrupt  # Ctrl-C while the beam sweeps

        def __getattr__(self, name):
            return getattr(scope.scanner, name)

    runner = Runner(
        scope.camera,
        _Interrupting(),
        FakeController(duration=5.0),
        TARGETS,
        detector=Detector(scope.true_calibration),
        settings=RunnerSettings(period=5.0, max_steps=2),
        clock=scope.clock,
    )
    t0 = time.monotonic()
    with pytest.raises(KeyboardInterrupt):
        runner.run()
    assert time.monotonic() - t0 < 2.0
    assert scope.scanner.idle and scope.sample._scan is None


def test_wall_clock_timeout_ends_the_run_cleanly():
    scope = _rig()
    summary = _runner(
        scope, FakeController(duration=0.3, delay=0.15), timeout=0.4, max_steps=50
    ).run()
    assert summary.reason == "timeout" and 1 <= summary.steps < 50
    assert scope.scanner.idle


def test_a_hung_scan_is_a_timeout_and_the_laser_goes_off():
    scope = _rig()
    scope.scanner.wait = lambda timeout=None: False
    runner = _runner(scope)
    with pytest.raises(HardwareTimeout, match="did not finish"):
        runner.run()
    assert runner.summary.reason == "error"
    assert scope.scanner.idle


def test_glitches_skip_cycles_until_too_many():
    scope = _rig()
    snap = scope.camera.snap
    calls = {"n": 0}

    def flaky():
        calls["n"] += 1
        if calls["n"] in (2, 3):
            raise HardwareGlitch("frame dropped")
        return snap()

    scope.camera.snap = flaky
    summary = _runner(scope, max_steps=4).run()
    assert summary.steps == 4 and summary.glitches == 2

    scope2 = _rig()

    def broken():
        raise HardwareGlitch("no frames at all")

    scope2.camera.snap = broken
    runner = _runner(scope2, max_glitches=3)
    with pytest.raises(HardwareGlitch):
        runner.run()
    assert runner.summary.glitches == 3 and scope2.scanner.idle


def test_a_path_outside_the_safe_field_is_refused_and_the_loop_goes_on():
    scope = _rig()
    sink = MemorySink()

    class _Wild:
        def propose(self, positions, targets):
            return FakeDecision(np.array([500.0, 0.0, 0.0]), 0.3)

    summary = _runner(scope, _Wild(), sinks=[sink], max_steps=2).run()
    assert summary.steps == 2 and summary.stalled_steps == 2
    assert all(any("scan refused" in w for w in r.warnings) for r in sink.records)
    assert scope.sample.scans_applied == 0


def test_a_bead_lost_from_view_keeps_its_last_position():
    scope = _rig(diffusion=0.0)
    sink = MemorySink()
    calls = {"n": 0}

    class _Watcher(FakeController):
        def propose(self, positions, targets):
            calls["n"] += 1
            if calls["n"] == 2:  # between cycles, one bead drifts out of view
                scope.sample._pos[1] = [200.0, 0.0]
            return FakeDecision(None, 0.0)

    _runner(scope, _Watcher(), sinks=[sink], max_steps=4).run()
    # Identities follow the first frame's detection order.
    lost = int(np.argmin(np.linalg.norm(sink.records[0].positions - START[1], axis=1)))
    late = sink.records[-1]
    assert late.positions.shape == (2, 2)
    assert late.stale.tolist() == [i == lost for i in range(2)]
    np.testing.assert_allclose(late.positions[lost], START[1], atol=0.02)
    assert any("not seen" in w for w in late.warnings)
    assert any("missing beads" in w for w in late.warnings)


def test_the_first_frame_must_show_every_bead():
    scope = SimMicroscope(
        np.array([[0.0, 0.0]]), diffusion=0.0, seed=0, camera=SimCameraSettings(shape=(128, 128))
    )
    runner = _runner(scope, max_glitches=2)
    with pytest.raises(HardwareGlitch, match="first frame shows 1 beads, expected 2"):
        runner.run()


def test_settings_are_validated():
    with pytest.raises(HardwareError, match="period"):
        RunnerSettings(period=0)
    with pytest.raises(ValueError, match="max_steps"):
        RunnerSettings(period=1.0, max_steps=0)
    with pytest.raises(ValueError, match="power"):
        RunnerSettings(period=1.0, power=2.0)
    with pytest.raises(ValueError, match="stop_rms"):
        RunnerSettings(period=1.0, stop_rms=-1.0)


def test_tracking_follows_the_prediction_across_long_jumps():
    from tvflow.hardware import Detection
    from tvflow.hardware._tracking import Tracker

    def det(pts):
        pts = np.asarray(pts, dtype=float)
        n = len(pts)
        return Detection(
            pts, pts, np.ones(n), np.zeros(n, bool), np.zeros(n, bool), (), None, 1.0, 0.0
        )

    tracker = Tracker(2, max_jump=3.0)
    tracker.update(det([[0.0, 0.0], [20.0, 0.0]]))
    # Bead 0 was scanned 14 µm to the right, next to bead 1; one detection is missing.
    pos, stale, warnings = tracker.update(det([[13.5, 0.5]]), expected=[[14.0, 0.0], [20.0, 0.0]])
    np.testing.assert_allclose(pos, [[13.5, 0.5], [20.0, 0.0]])
    assert stale.tolist() == [False, True] and warnings
    # All seen: paired by the expectation, whatever the order of the detections.
    pos, stale, _ = tracker.update(det([[20.2, 0.1], [13.0, 1.0]]))
    np.testing.assert_allclose(pos, [[13.0, 1.0], [20.2, 0.1]])
    assert not stale.any()
