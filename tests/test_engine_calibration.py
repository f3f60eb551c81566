"""Online and offline calibration of v on the simulated sample (ground truth: its true v).

The plant is a `SimulatedSample` under a per-scan-table model at the true v, with
diffusion and detection noise; the fits know only the observations and the paths applied.
The offline fit is cross-checked against scipy's `least_squares` on the same residuals.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from tvflow.engine import PlantParams, SimulatedSample, parse_scenario, simulate_scenario
from tvflow.engine.calibration import (
    CalibrationParams,
    CalibrationStep,
    OnlineCalibration,
    ScanPredictor,
    VelocityCalibrationError,
    fit_velocity_factor,
    steps_from_records,
)
from tvflow.kernels import FlowParams

D, NOISE, PERIOD = 0.01, 0.02, 1.67


@pytest.fixture(scope="module")
def models():
    from tvflow.engine import flow_model

    return {v: flow_model(FlowParams(velocity_factor=v), mode="table") for v in (4.0, 6.0)}


def _random_scans(model_true, rng, steps=25, count=9):
    """Steps of random paths near the particles on a noisy, diffusing sample."""
    start = rng.uniform(-15, 15, (count, 2))
    sample = SimulatedSample(
        model_true,
        start,
        period=PERIOD,
        params=PlantParams(diffusion=D, detection_noise=NOISE, frames_per_step=0),
        rng=rng,
    )
    out = []
    obs = sample.observe().positions
    for _ in range(steps):
        i = rng.integers(count)
        path = np.array([*(obs[i] + rng.normal(0, 3, 2)), rng.uniform(0, 2 * np.pi)])
        duration = rng.choice([0.2, 0.4, 0.8])
        n = model_true.params.scan_count(duration)
        sample.advance(path, scan_count=n, duration=duration)
        nxt = sample.observe().positions
        out.append(CalibrationStep(start=obs, end=nxt, program=((path, n),)))
        obs = nxt
    return out


def test_offline_fit_recovers_the_true_v_and_agrees_with_scipy(models):
    from scipy.optimize import least_squares

    rng = np.random.default_rng(11)
    steps = _random_scans(models[6.0], rng, steps=15)
    fit = fit_velocity_factor(steps, models[4.0])
    assert fit.converged
    assert abs(fit.velocity_factor - 6.0) < max(3 * fit.sd, 0.05)
    assert fit.sd < 0.1
    # The residual spread is what diffusion and detection noise predict (per axis).
    expected = math.sqrt(2 * D * PERIOD + 2 * NOISE**2)
    assert fit.residual_rms_um == pytest.approx(expected, rel=0.35)

    predictor = ScanPredictor(models[4.0])

    def residuals(v):
        r = []
        for s in steps:
            p = predictor.apply(s.start, s.program, velocity_factor=float(v[0]))
            r.append((s.end - p).reshape(-1))
        return np.concatenate(r)

    ref = least_squares(residuals, x0=[5.0], xtol=1e-8)
    # Both fit every particle (no outliers here) up to the gate and the movement threshold.
    assert fit.velocity_factor == pytest.approx(ref.x[0], abs=0.5 * fit.sd)


def test_offline_fit_refuses_runs_without_scans(models):
    x = np.zeros((3, 2))
    with pytest.raises(VelocityCalibrationError, match="no step with a scan"):
        fit_velocity_factor([CalibrationStep(start=x, end=x, program=())], models[4.0])


def test_steps_from_recorded_dicts():
    recs = [
        {
            "observed_um": [[0.0, 0.0], [1.0, 1.0]],
            "fresh": [True, False],
            "decision": {
                "applied": True,
                "segments": [{"centre": [1.0, 2.0], "angle": 0.5, "scan_count": 100}],
            },
        },
        {"observed_um": [[0.5, 0.0], [1.0, 1.0]], "fresh": [True, True]},
    ]
    (step,) = steps_from_records(recs)
    np.testing.assert_array_equal(step.valid, [True, False])
    (path, n) = step.program[0]
    np.testing.assert_array_equal(path, [1.0, 2.0, 0.5])
    assert n == 100


def test_online_calibration_learns_v_from_random_scans(models):
    """The estimator fed step by step ends where the offline fit does, within its sd."""
    rng = np.random.default_rng(12)
    steps = _random_scans(models[6.0], rng, steps=30)

    class Holder:
        model = models[4.0]

    holder = Holder()
    cal = OnlineCalibration(
        holder, CalibrationParams(calibrate="online"), diffusion=D, detection_noise=NOISE
    )

    class Dec:
        def __init__(self, prog):
            self.path, self.scan_count = prog[0]

    for s in steps:
        cal.after_step(s.start, Dec(s.program), s.end, elapsed=PERIOD)
    assert abs(cal.velocity_factor - 6.0) < 0.06 * 6.0
    assert abs(cal.velocity_factor - 6.0) < 4 * cal.sd
    # The controller's model followed the estimate (within the rebuild tolerance).
    assert holder.model.params.velocity_factor == pytest.approx(cal.velocity_factor, rel=0.021)
    assert cal.rebuilds >= 1


CLOSED = """
seed = 3
[flow]
velocity_factor = 4.0
[step]
duration = 1.67
[controller]
method = "best-of-batch"
max_candidates = 256
batch = 256
durations = [0.2, 0.8]
window = [-30.0, -30.0, 30.0, 30.0]
[particles]
random = {{ count = 4, window = [-20.0, -20.0, 20.0, 20.0], min_distance = 6.0 }}
[targets]
grid = {{ rows = 2, cols = 2, spacing = 10.0 }}
[run]
max_steps = 30
stop_rms = 0.0
max_stalled_steps = 0
diffusion = 0.01
detection_noise = 0.02
true_velocity_factor = {v_true}
[model]
mode = "table"
calibrate = "{calibrate}"
"""


@pytest.mark.parametrize("v_true", [2.0, 8.0])
def test_closed_loop_estimate_within_5_percent_after_30_steps(v_true):
    sc = parse_scenario(CLOSED.format(v_true=v_true, calibrate="online"), source="c.toml")
    r = simulate_scenario(sc)
    assert len(r.records) == 30
    history = [rec.velocity_factor for rec in r.records]
    # Each record holds the v its decision used: the initial one first, learnt from then on.
    assert history[0] == 4.0 and history[1] != 4.0
    assert abs(r.velocity_factor_final - v_true) < 0.05 * v_true
    assert r.velocity_factor_sd_final < 0.05 * v_true


def test_calibration_off_keeps_the_model():
    text = CLOSED.format(v_true=8.0, calibrate="off").replace("max_steps = 30", "max_steps = 4")
    r = simulate_scenario(parse_scenario(text, source="c.toml"), calibrate=None)
    assert {rec.velocity_factor for rec in r.records} == {4.0}
    assert math.isnan(r.velocity_factor_sd_final)


def test_rerun_logs_the_estimate_and_its_sd(tmp_path):
    import rerun as rr
    from test_viz_sink import read_recording
    from tvflow.viz import RerunSink

    text = CLOSED.format(v_true=8.0, calibrate="online").replace("max_steps = 30", "max_steps = 3")
    f = tmp_path / "cal.rrd"
    rec = rr.RecordingStream("tvflow-test")
    rec.save(str(f))
    try:
        r = simulate_scenario(parse_scenario(text, source="c.toml"), sinks=[RerunSink(rec)])
    finally:
        rec.flush()
        rec.disconnect()
    ents = read_recording(f)
    for key, want in (
        ("velocity_factor", [x.velocity_factor for x in r.records]),
        ("velocity_factor_sd", [x.velocity_factor_sd for x in r.records]),
    ):
        e = ents[f"/metrics/{key}"]
        assert e.rows == 3
        got = [v[0] for v in e.values["Scalars:scalars"] if v is not None]
        np.testing.assert_allclose(got[-3:], want, rtol=1e-12)


def test_cli_simulate_json_holds_the_calibration_and_timing_keys(tmp_path, capsys):
    import json

    from tvflow._cli import main

    text = CLOSED.format(v_true=8.0, calibrate="online").replace("max_steps = 30", "max_steps = 3")
    f = tmp_path / "c.toml"
    f.write_text(text)
    out = tmp_path / "out.json"
    assert main(["simulate", str(f), "--json", str(out), "--no-rerun"]) == 0
    s = json.loads(out.read_text())
    assert len(s["velocity_factor_history"]) == s["steps"] == 3
    assert s["velocity_factor_history"][0] == 4.0 != s["velocity_factor_history"][1]
    assert s["velocity_factor_final"] != 4.0
    assert s["velocity_factor_sd_final"] > 0
    assert s["overruns"] == 0 and s["period_median_s"] == pytest.approx(1.67)
    assert "velocity factor estimated online" in capsys.readouterr().out
    assert main(["simulate", str(f), "--json", str(out), "--no-rerun", "--calibrate", "off"]) == 0
    s = json.loads(out.read_text())
    assert s["velocity_factor_history"] == [4.0] * 3 and s["velocity_factor_sd_final"] is None
    f.write_text(text.replace('calibrate = "online"', 'calibrate = "sometimes"'))
    assert main(["simulate", str(f), "--no-rerun"]) == 2
    assert "model.calibrate" in capsys.readouterr().err


def test_replay_calibrate_fits_a_recorded_run(tmp_path, capsys):
    """`tvflow replay RUN.jsonl --calibrate` on a simulated run with true v = 6."""
    import json

    from tvflow._cli import main

    text = CLOSED.format(v_true=6.0, calibrate="off").replace("max_steps = 30", "max_steps = 15")
    f = tmp_path / "v6.toml"
    f.write_text(text)
    rec = tmp_path / "run.jsonl"
    assert main(["simulate", str(f), "--record", str(rec), "--no-rerun"]) == 0
    out = tmp_path / "replay.json"
    assert main(["replay", str(rec), "--calibrate", "--json", str(out), "--no-rerun"]) == 0
    s = json.loads(out.read_text())
    assert abs(s["velocity_factor_fit"] - 6.0) < 0.3
    assert 0 < s["velocity_factor_fit_sd"] < 0.3
    assert abs(s["velocity_factor_fit"] - 6.0) < 4 * s["velocity_factor_fit_sd"]
    assert "velocity factor fit: v = " in capsys.readouterr().out
