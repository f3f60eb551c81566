"""Fault injection in the simulated microscope: each fault does what it says, at its rate,
reproducibly, and leaves the laser blanked."""

from __future__ import annotations

import numpy as np
import pytest
from tvflow.hardware import (
    Detector,
    HardwareGlitch,
    HardwareValueError,
    ScanProgram,
    SimCameraSettings,
    SimMicroscope,
)
from tvflow.hardware._config import hardware_config
from tvflow.hardware._faults import SimFaults

START = np.array([[-20.0, -20.0], [0.0, 0.0], [20.0, 15.0], [-15.0, 18.0], [18.0, -16.0]])
SMALL = SimCameraSettings(shape=(384, 384))


def _scope(**faults) -> SimMicroscope:
    return SimMicroscope(START, diffusion=0.0, camera=SMALL, faults=SimFaults(**faults))


def _found(scope, detector) -> int:
    return len(detector.detect(scope.camera.snap()).positions)


@pytest.fixture(scope="module")
def detector():
    clean = SimMicroscope(START, diffusion=0.0, camera=SMALL)
    return Detector(clean.true_calibration)


def test_a_clean_rig_shows_every_bead(detector):
    scope = _scope()
    scope.camera.start()
    assert scope.injector is None
    assert _found(scope, detector) == len(START)


def test_blank_frames_show_no_bead(detector):
    scope = _scope(blank_frame_rate=1.0)
    scope.camera.start()
    assert [_found(scope, detector) for _ in range(3)] == [0, 0, 0]
    assert scope.fault_counts["blank_frame"] == 3


def test_lost_beads_are_missing_at_their_rate(detector):
    scope = _scope(lost_bead_rate=0.4, seed=3)
    scope.camera.start()
    found = [_found(scope, detector) for _ in range(40)]
    lost = scope.fault_counts["lost_bead"]
    # every frame shows exactly the beads the injector kept (ground truth)
    assert sum(found) == 40 * len(START) - lost
    # and the rate is right: binomial(200, 0.4) is 80 ± 7 (1 σ)
    assert 50 <= lost <= 110


def test_camera_errors_are_glitches(detector):
    scope = _scope(camera_error_rate=1.0)
    scope.camera.start()
    with pytest.raises(HardwareGlitch, match="injected"):
        scope.camera.snap()
    assert scope.fault_counts["camera_error"] == 1


def test_scanner_errors_are_glitches_and_leave_the_laser_blanked():
    scope = _scope(scanner_error_rate=1.0)
    with pytest.raises(HardwareGlitch, match="injected"):
        scope.scanner.apply(ScanProgram((0.0, 0.0), 0.3, duration=0.2))
    assert scope.scanner.idle and scope.sample.spot is None
    assert scope.scanner.applied == []


def test_faults_are_reproducible_and_leave_the_motion_alone():
    a, b = _scope(lost_bead_rate=0.3, seed=1), _scope(lost_bead_rate=0.3, seed=1)
    va = [a.injector.visible(5) for _ in range(20)]
    vb = [b.injector.visible(5) for _ in range(20)]
    np.testing.assert_array_equal(va, vb)
    clean = SimMicroscope(START, diffusion=0.01, camera=SMALL, seed=7)
    faulty = SimMicroscope(
        START, diffusion=0.01, camera=SMALL, seed=7, faults=SimFaults(blank_frame_rate=0.5)
    )
    for scope in (clean, faulty):
        scope.clock.sleep(3.0)
        scope.camera.start()
        scope.camera.snap()
    np.testing.assert_array_equal(clean.positions, faulty.positions)


def test_the_faults_table_is_read_and_checked():
    hw = hardware_config(
        {"sim": {"faults": {"blank_frame_rate": 1, "lost_bead_rate": 0.05, "seed": 4}}}
    )
    assert hw.sim.faults == SimFaults(blank_frame_rate=1.0, lost_bead_rate=0.05, seed=4)
    for bad, match in [
        ({"camera_error_rate": 1.5}, r"camera_error_rate must be in \[0, 1\]"),
        ({"scanner_error_rate": -0.1}, "scanner_error_rate"),
        ({"blank_frame_rate": "often"}, "must be a number"),
        ({"dropped_frames": 0.1}, "unknown key hardware.sim.faults.dropped_frames"),
    ]:
        with pytest.raises(HardwareValueError, match=match):
            hardware_config({"sim": {"faults": bad}})
    with pytest.raises(HardwareValueError, match="faults"):
        SimFaults(lost_bead_rate=2.0)


# -- the loop under faults (tvflow run on the simulated rig) ------------------------------
RUN_CONFIG = """
seed = 4
[flow]
velocity_factor = 3.0
[step]
duration = 0.5
[model]
mode = "table"
[controller]
method = "best-of-batch"
durations = [0.25, 0.5]
window = [-20.0, -20.0, 20.0, 20.0]
max_candidates = 16
batch = 16
[particles]
positions = [[-6.0, 3.0], [7.0, -4.0]]
[targets]
positions = [[0.0, 0.0], [10.0, 0.0]]
[run]
max_steps = {steps}
max_stalled_steps = 0
stop_rms = 0.0
diffusion = 0.01
true_velocity_factor = 2.4
[hardware]
calibration = "auto"
safe_field = [-18.0, -18.0, 18.0, 18.0]
[hardware.sim]
shape = [320, 320]
[hardware.sim.faults]
{faults}
"""


def _run(tmp_path, steps: int, faults: str, *, rrd: bool = False) -> tuple[int, dict, list]:
    pytest.importorskip("tvflow.engine")
    import json

    from tvflow._cli import main

    cfg = tmp_path / "faulty.toml"
    cfg.write_text(RUN_CONFIG.format(steps=steps, faults=faults))
    argv = ["run", str(cfg), "--quiet", "--json", str(tmp_path / "s.json")]
    argv += ["--record", str(tmp_path / "run.jsonl")]
    argv += ["--rrd", str(tmp_path / "run.rrd")] if rrd else ["--no-rerun"]
    code = main(argv)
    summary = json.loads((tmp_path / "s.json").read_text())
    record = tmp_path / "run.jsonl"
    lines = [json.loads(x) for x in record.read_text().splitlines()] if record.exists() else []
    return code, summary, lines


def test_blank_frames_from_the_start_apply_no_scan_and_exit_1(tmp_path, capsys):
    code, s, lines = _run(tmp_path, 8, "blank_frame_rate = 1.0")
    assert code == 1 and s["stop_reason"] == "error"  # no bead ever seen: cannot track
    assert s["scans_applied"] == 0 and s["unsafe_programs"] == 0 and s["steps"] == 0
    assert s["glitches"] >= 1 and "shows 0 beads" in s["error"]
    assert not lines or lines[-1]["type"] == "end"  # a run that never started records nothing
    assert "Traceback" not in capsys.readouterr().err


def test_beads_lost_mid_run_give_blind_steps_and_no_scan_until_seen_again():
    pytest.importorskip("tvflow.engine")
    from hardware_fakes import FakeController
    from tvflow.engine import Runner, RunParams
    from tvflow.hardware import RigPlant, RigSettings

    scope = SimMicroscope(START, diffusion=0.0, camera=SMALL)
    targets = START + np.array([3.0, 0.0])  # the fake always wants to scan
    plant = RigPlant(
        scope.camera,
        scope.scanner,
        bead_count=len(START),
        settings=RigSettings(period=0.5, min_fresh_fraction=0.8),
    )

    class Blackout:  # frames 2..4 blank, then the beads are back
        def on_step(self, record):
            if record.step == 1:
                scope.faults = SimFaults(blank_frame_rate=1.0)
            if record.step == 4:
                scope.faults = None

    class Controller(FakeController):
        def propose(self, positions, targets, *, assignment=None):
            return super().propose(positions, targets)

    runner = Runner(
        plant,
        Controller(duration=0.1, tolerance=0.01),
        targets,
        params=RunParams(max_steps=8, max_stalled_steps=0, stop_rms=0.0),
        sinks=[Blackout()],
    )
    s = runner.run()
    applied = [r.applied for r in s.records]
    assert applied == [True, True, False, False, False, True, True, True]
    assert all(r.fresh is not None and not r.fresh.any() for r in s.records[2:5])
    assert s.to_dict()["blind_steps"] == 3
    assert all(any("blind" in w for w in r.warnings) for r in s.records[2:5])
    assert scope.scanner.idle


def test_300_steps_at_5_percent_of_each_fault(tmp_path):
    from test_hardware_signals import verify_rrd

    faults = "\n".join(
        f"{k} = 0.05"
        for k in ("camera_error_rate", "blank_frame_rate", "lost_bead_rate", "scanner_error_rate")
    )
    code, s, lines = _run(tmp_path, 300, faults + "\nseed = 11", rrd=True)
    assert code == 0 and s["steps"] == 300, s.get("error")
    assert s["unsafe_programs"] == 0
    assert s["glitches"] > 0 and s["blind_steps"] > 0 and s["scans_applied"] > 0
    # every applied scan stayed in the safe field (paths from the record, checked here)
    import math

    applied = [r for r in lines if r.get("type") == "step" and r["decision"]["applied"]]
    assert len(applied) == s["scans_applied"]
    for rec in applied:
        for seg in rec["decision"]["segments"]:
            (cx, cy), a, half = seg["centre"], seg["angle"], 0.5 * seg["length"]
            for sgn in (-1, 1):
                x, y = cx + sgn * half * math.cos(a), cy + sgn * half * math.sin(a)
                assert -18.0 <= x <= 18.0 and -18.0 <= y <= 18.0, rec
    verify_rrd(tmp_path / "run.rrd")


def test_a_controller_error_during_the_run_exits_1_with_one_line(tmp_path, capsys, monkeypatch):
    pytest.importorskip("tvflow.engine")
    import tvflow.engine

    def broken(self, *args, **kwargs):
        raise ValueError("controller returned a NaN path")

    monkeypatch.setattr(tvflow.engine.Runner, "run", broken)
    from tvflow._cli import main

    cfg = tmp_path / "rig.toml"
    cfg.write_text(RUN_CONFIG.format(steps=2, faults=""))
    assert main(["run", str(cfg), "--quiet", "--no-rerun"]) == 1  # a runtime fault, not usage
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["tvflow run: error: ValueError: controller returned a NaN path"]
