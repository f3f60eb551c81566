"""The engine's one `Runner` driving a `RigPlant` on the simulated microscope, with an
analytic fake controller: timing, overruns, sinks, glitches, and that every way a run can
end leaves the laser off."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import time

import numpy as np
import pytest
from hardware_fakes import FakeController, FakeDecision
from tvflow.engine import MemorySink, Runner, RunParams
from tvflow.engine._recording import RunRecorder
from tvflow.hardware import (
    Detector,
    HardwareError,
    HardwareGlitch,
    HardwareTimeout,
    RigPlant,
    RigSettings,
    SimCameraSettings,
    SimMicroscope,
)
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


def _runner(scope, controller=None, *, sinks=(), period=0.5, **params):
    params.setdefault("max_steps", 6)
    params.setdefault("decision_time", 0.01)
    params.setdefault("stop_rms", 0.0)
    params.setdefault("max_stalled_steps", 0)
    plant = RigPlant(
        scope.camera,
        scope.scanner,
        bead_count=len(TARGETS),
        settings=RigSettings(period=period),
        detector=Detector(scope.true_calibration),
        truth=lambda: scope.positions,
    )
    return Runner(
        plant,
        controller or FakeController(duration=0.3),
        TARGETS,
        params=RunParams(**params),
        sinks=sinks,
    )


def test_a_run_records_every_cycle_on_the_period():
    scope = _rig()
    sink = MemorySink()
    summary = _runner(scope, sinks=[sink]).run()
    assert sink.started and sink.summary is summary
    assert summary.stop_reason == "max-steps" and summary.steps == len(sink.records) == 6
    assert summary.overruns == 0 and summary.stalled_steps == 0 and summary.glitches == 0
    times = [r.time for r in sink.records]
    np.testing.assert_allclose(np.diff(times), 0.5, atol=1e-9)  # one frame per period
    for r in sink.records:
        assert r.observed.shape == (2, 2) and r.program is not None and r.applied
        assert r.program.duration == 0.3 and r.decision_ms >= 0
        assert r.frame is not None and r.pixel_to_sample.shape == (2, 3)
        # detection matches the truth at the frame, and so do the RMS values
        np.testing.assert_allclose(r.observed, r.true_positions, atol=0.03)
        assert r.rms_observed == pytest.approx(r.rms, abs=0.02)
    # one RMS per observation: each step's, and the one after the last step
    np.testing.assert_array_equal(summary.rms_history[:-1], [r.rms for r in sink.records])
    assert len(summary.rms_history) == 7
    assert all(r.frame is None for r in summary.records)  # frames are not kept
    assert scope.scanner.idle and not scope.camera.running
    assert scope.sample.scans_applied == 6 * 600


def test_overruns_are_counted_and_the_next_frame_waits():
    scope = _rig()
    sink = MemorySink()
    summary = _runner(
        scope, FakeController(duration=0.45), sinks=[sink], decision_time=0.1, max_steps=3
    ).run()
    assert summary.overruns == 3
    # decision 100 ms + scan 450 ms > 500 ms
    assert all(r.overrun and r.elapsed == pytest.approx(0.55) for r in sink.records)
    np.testing.assert_allclose(np.diff([r.time for r in sink.records]), 0.55, atol=1e-9)


def test_measured_decision_time_is_charged_on_a_virtual_clock():
    scope = _rig()
    sink = MemorySink()
    _runner(
        scope,
        FakeController(duration=0.1, delay=0.05),
        sinks=[sink],
        decision_time="measured",
        max_steps=2,
    ).run()
    r = sink.records[0]
    assert r.decision_ms >= 50 and r.decision_time == pytest.approx(r.decision_ms / 1e3)
    # The scan began after the decision: step = period, busy = decision + scan.
    assert r.elapsed == 0.5 and r.busy == pytest.approx(r.decision_time + 0.1)


def test_stop_rms_ends_the_run_before_a_decision():
    scope = _rig()
    controller = FakeController(tolerance=100.0)
    summary = _runner(scope, controller, stop_rms=50.0).run()
    assert summary.stop_reason == "converged" and summary.converged and summary.steps == 0
    assert controller.calls == 0 and scope.sample.scans_applied == 0


def test_jsonl_recording_is_flushed_line_by_line(tmp_path):
    path = tmp_path / "run.jsonl"
    scope = _rig()
    summary = _runner(scope, sinks=[RunRecorder(path)], max_steps=3).run()
    lines = [json.loads(x) for x in path.read_text().splitlines()]
    assert [x["type"] for x in lines] == ["header", "step", "step", "step", "end"]
    (segment,) = lines[1]["decision"]["segments"]
    assert segment["duration"] == 0.3 and segment["scan_count"] == 600
    assert segment["length"] == pytest.approx(FlowParams().scan_length)
    assert lines[-1]["steps"] == summary.steps == 3
    assert len(lines[2]["true_positions_um"]) == 2 and len(lines[2]["fresh"]) == 2


class _Exploding(FakeController):
    def __init__(self, exc, at: int):
        super().__init__(duration=0.3)
        self.exc, self.at = exc, at

    def propose(self, positions, targets, *, assignment=None):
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
    runner = _runner(scope, _Exploding(exc, at=2), sinks=[memory, RunRecorder(path)])
    with pytest.raises(type(exc)):
        runner.run()
    assert scope.scanner.idle and not scope.camera.running
    assert scope.sample._scan is None and scope.sample.spot is None
    expected = "interrupted" if isinstance(exc, KeyboardInterrupt) else "error"
    assert runner.summary.stop_reason == memory.summary.stop_reason == expected
    assert runner.summary.steps == 2
    last = json.loads(path.read_text().splitlines()[-1])
    assert last["type"] == "end" and last["stop_reason"] == expected
    if expected == "error":
        assert last["error"] == "RuntimeError: controller crashed"


@pytest.mark.parametrize("signame", ["SIGINT", "SIGTERM"])
def test_a_signal_while_a_step_is_handed_to_the_sinks_waits_for_the_whole_step(tmp_path, signame):
    """A signal that comes after a step was counted, while the first sink has it, is
    taken once every sink has it: the recording and the summary count the same steps."""
    signum = getattr(signal, signame)

    def terminate(signum, frame):
        raise KeyboardInterrupt(signame)

    class _Signalling:
        def on_step(self, record):
            if record.step == 2:
                os.kill(os.getpid(), signum)  # delivered here, between two sinks
                time.sleep(0.05)  # Python runs handlers between bytecodes: now, or never

    path = tmp_path / "run.jsonl"
    scope, memory = _rig(), MemorySink()
    sinks = [_Signalling(), RunRecorder(path), memory]
    with _terminal_handlers(terminate):
        with pytest.raises(KeyboardInterrupt):
            _runner(scope, sinks=sinks, max_steps=10).run()
        given_back = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    lines = [json.loads(line) for line in path.read_text().splitlines()]
    steps = [line["step"] for line in lines if line["type"] == "step"]
    assert steps == [0, 1, 2] and [r.step for r in memory.records] == [0, 1, 2]
    assert lines[-1]["type"] == "end" and lines[-1]["steps"] == 3
    assert lines[-1]["stop_reason"] == "interrupted" and memory.summary.steps == 3
    assert scope.scanner.idle and not scope.camera.running
    assert given_back == (signal.default_int_handler, terminate)  # the handlers put back


def test_a_second_ctrl_c_is_not_held():
    """Ctrl-C twice ends a block that hangs; once, it waits for the block's end."""
    from tvflow.engine._interrupts import held_interrupts

    done = []
    with _terminal_handlers(None):
        with pytest.raises(KeyboardInterrupt):
            with held_interrupts():
                os.kill(os.getpid(), signal.SIGINT)
                time.sleep(0.05)
                done.append("once")
                os.kill(os.getpid(), signal.SIGINT)
                time.sleep(0.05)
                done.append("twice")
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    assert done == ["once"]


@contextlib.contextmanager
def _terminal_handlers(on_term):
    """Ctrl-C raising KeyboardInterrupt as in a terminal (a background job, CI under
    nohup, starts with SIGINT ignored) and `on_term` for SIGTERM (None: as it is), put back
    afterwards."""
    saved = {signal.SIGINT: signal.signal(signal.SIGINT, signal.default_int_handler)}
    if on_term is not None:
        saved[signal.SIGTERM] = signal.signal(signal.SIGTERM, on_term)
    try:
        yield
    finally:
        for signum, handler in saved.items():
            signal.signal(signum, handler)


def test_cancel_ends_the_run_cleanly():
    scope = _rig()

    class _Cancelling(FakeController):
        def propose(self, positions, targets, *, assignment=None):
            if self.calls == 2:
                runner.cancel()  # e.g. from a signal handler or another thread
            return super().propose(positions, targets)

    memory = MemorySink()
    runner = _runner(scope, _Cancelling(duration=0.3), sinks=[memory], max_steps=10)
    summary = runner.run()
    assert summary.stop_reason == "cancelled" and summary.steps == 3
    assert memory.summary is summary and scope.scanner.idle and not scope.camera.running


def test_ctrl_c_during_a_scan_blanks_the_laser():
    scope = _rig(clock="real")

    class _Interrupting:
        def apply(self, program):
            scope.scanner.apply(program)
            raise KeyboardInterrupt  # Ctrl-C while the beam sweeps

        def __getattr__(self, name):
            return getattr(scope.scanner, name)

    plant = RigPlant(
        scope.camera,
        _Interrupting(),
        bead_count=2,
        settings=RigSettings(period=5.0),
        detector=Detector(scope.true_calibration),
        clock=scope.clock,
    )
    runner = Runner(plant, FakeController(duration=5.0), TARGETS, params=RunParams(max_steps=2))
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
    assert summary.stop_reason == "timeout" and 1 <= summary.steps < 50
    assert scope.scanner.idle


def test_a_hung_scan_is_a_timeout_and_the_laser_goes_off():
    scope = _rig()
    scope.scanner.wait = lambda timeout=None: False
    runner = _runner(scope)
    with pytest.raises(HardwareTimeout, match="did not finish"):
        runner.run()
    assert runner.summary.stop_reason == "error"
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
    assert sum("glitch: frame dropped" in w for w in summary.warnings) == 2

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
        def propose(self, positions, targets, *, assignment=None):
            return FakeDecision(np.array([500.0, 0.0, 0.0]), 0.3)

    summary = _runner(scope, _Wild(), sinks=[sink], max_steps=2).run()
    assert summary.steps == 2 and summary.stalled_steps == 2
    assert all(any("scan refused" in w for w in r.warnings) for r in sink.records)
    assert all(not r.applied and r.stalled for r in sink.records)
    assert summary.to_dict()["duration_history_s"] == [0.0, 0.0]
    assert scope.sample.scans_applied == 0


def test_a_bead_lost_from_view_keeps_its_last_position():
    scope = _rig(diffusion=0.0)
    sink = MemorySink()
    calls = {"n": 0}

    class _Watcher(FakeController):
        def propose(self, positions, targets, *, assignment=None):
            calls["n"] += 1
            if calls["n"] == 2:  # between cycles, one bead drifts out of view
                scope.sample._pos[1] = [200.0, 0.0]
            return FakeDecision(None, 0.0)

    _runner(scope, _Watcher(), sinks=[sink], max_steps=4).run()
    # Identities follow the first frame's detection order.
    lost = int(np.argmin(np.linalg.norm(sink.records[0].observed - START[1], axis=1)))
    late = sink.records[-1]
    assert late.observed.shape == (2, 2)
    assert late.fresh.tolist() == [i != lost for i in range(2)]
    np.testing.assert_allclose(late.observed[lost], START[1], atol=0.02)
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
        RigSettings(period=0)
    with pytest.raises(ValueError, match="power"):
        RigSettings(period=1.0, power=2.0)
    with pytest.raises(ValueError, match="max_steps"):
        RunParams(max_steps=-1)
    with pytest.raises(ValueError, match="stop_rms"):
        RunParams(stop_rms=-1.0)
    with pytest.raises(ValueError, match="timeout"):
        RunParams(timeout=0.0)
    with pytest.raises(ValueError, match="max_glitches"):
        RunParams(max_glitches=0)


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


def test_a_multi_segment_decision_scans_every_segment_in_order():
    """Issue 11: a program of several paths becomes one ScanProgram per segment."""
    from types import SimpleNamespace

    from tvflow.core import ScanSegment

    scope = _rig(diffusion=0.0)
    segs = (
        ScanSegment(np.array([-6.0, 9.0, 0.0]), 0.2, 400),
        ScanSegment(np.array([15.0, -10.0, 1.0]), 0.1, 200),
    )

    class _Two:
        def propose(self, positions, targets, *, assignment=None):
            return SimpleNamespace(
                path=segs[0].path,
                duration=0.3,
                scan_count=600,
                segments=segs,
                predicted_positions=None,
            )

    summary = _runner(scope, _Two(), max_steps=1).run()
    assert summary.steps == 1 and summary.stalled_steps == 0
    applied = scope.scanner.applied
    assert [p.scan_count for p in applied] == [400, 200]
    np.testing.assert_allclose(applied[1].centre, (15.0, -10.0))
    assert applied[1].angle == 1.0
    assert scope.sample.scans_applied == 600
