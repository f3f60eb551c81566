"""The rerun sink: entity paths, one row per step, static styles, stalled steps, laziness.

Recordings are written to a temporary .rrd and read back with rerun's own readers
(`rerun.chunk.RrdReader`) and `rerun rrd verify`.
"""

from __future__ import annotations

import math
import subprocess
import sys
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

rr = pytest.importorskip("rerun")

PER_STEP = (
    "/particles",
    "/assignment",
    "/scan/path",
    "/scan/trajectories",
    "/metrics/rms",
    "/metrics/objective",
    "/metrics/path_distance",
    "/metrics/min_pair_distance",
    "/metrics/decision_ms",
    "/metrics/candidates",
)
"""Entities the contract logs once per step."""


@dataclass
class Entity:
    """What one entity holds in a recording."""

    static_rows: int = 0
    rows: int = 0
    steps: list[int] = field(default_factory=list)
    columns: set[str] = field(default_factory=set)
    values: dict[str, list] = field(default_factory=lambda: defaultdict(list))


def read_recording(path: Path) -> dict[str, Entity]:
    """Entity path -> its rows, `step` values, component columns and component values."""
    from rerun.chunk import RrdReader

    out: dict[str, Entity] = defaultdict(Entity)
    for chunk in RrdReader(str(path)).store().stream():
        batch = chunk.to_record_batch()
        e = out[chunk.entity_path]
        names = [n for n in batch.schema.names if ":" in n]
        e.columns |= set(names)
        if chunk.is_static:
            e.static_rows += chunk.num_rows
        else:
            e.rows += chunk.num_rows
            if "step" in batch.schema.names:
                e.steps += batch.column("step").to_pylist()
        for n in names:
            e.values[n] += batch.column(n).to_pylist()
    return dict(out)


def verify(path: Path) -> None:
    """`rerun rrd verify FILE` succeeds."""
    proc = subprocess.run(
        [sys.executable, "-m", "rerun", "rrd", "verify", str(path)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr


def assert_contract(ents: dict[str, Entity], steps: int) -> None:
    """Every contract entity is there, per-step ones with exactly one row per step."""
    assert "/targets" in ents and ents["/targets"].static_rows >= 1
    assert ents["/targets"].rows == 0, "targets must be static"
    assert "Points2D:positions" in ents["/targets"].columns
    for path in PER_STEP:
        assert path in ents, f"{path} missing; have {sorted(ents)}"
        e = ents[path]
        assert e.rows == steps, f"{path}: {e.rows} rows for {steps} steps"
        assert sorted(e.steps) == list(range(steps)), f"{path}: steps {sorted(e.steps)}"
    assert "Points2D:positions" in ents["/particles"].columns
    assert "Points2D:radii" in ents["/particles"].columns
    assert {"LineStrips2D:strips", "Arrows2D:vectors"} <= ents["/scan/path"].columns
    assert "LineStrips2D:strips" in ents["/assignment"].columns
    assert "LineStrips2D:strips" in ents["/scan/trajectories"].columns
    for path in PER_STEP:
        if path.startswith("/metrics/"):
            assert "Scalars:scalars" in ents[path].columns


# ------------------------------------------------------------------ a fake run
def _records(n_steps: int = 4, *, stall_last: bool = True):
    """RunStart, StepRecords and RunSummary of a made-up 3-particle run."""
    from tvflow.engine import RunStart, RunSummary, StepRecord
    from tvflow.engine._decision import Decision

    targets = np.array([[-10.0, 0.0], [0.0, 0.0], [10.0, 0.0]])
    pos = np.array([[-30.0, 20.0], [5.0, -25.0], [40.0, 10.0]])
    start = RunStart(
        targets=targets,
        positions=pos,
        observed=pos,
        period=1.67,
        half_length=7.77,
        window=(-75.0, -75.0, 75.0, 75.0),
        method="random-search",
    )
    records = []
    rms = []
    for k in range(n_steps):
        stalled = stall_last and k == n_steps - 1
        nxt = pos + 0.5 * (targets - pos)
        path = None if stalled else np.array([pos[0, 0] + 5.0, pos[0, 1], 0.3 * k])
        d = Decision(
            path=path,
            duration=0.0 if stalled else 1.67,
            scan_count=0 if stalled else 3340,
            predicted_objective=1.0,
            current_objective=2.0 - 0.1 * k,
            candidates_evaluated=64 * (k + 1),
            decision_ms=10.0 + k,
            predicted_positions=pos if stalled else nxt,
            path_distance=math.nan if stalled else 5.0,
        )
        r = float(np.sqrt(np.mean(np.sum((pos - targets) ** 2, axis=1))))
        rms.append(r)
        traj = np.linspace(pos, nxt, 5, axis=1)
        records.append(
            StepRecord(
                step=k,
                time=1.67 * k,
                positions=pos,
                observed=pos,
                targets=targets,
                assignment=np.arange(3),
                rms=r,
                objective=2.0 - 0.1 * k,
                decision=d,
                path_distance=math.nan if stalled else 5.0,
                min_pair_distance=20.0,
                elapsed=1.67,
                stalled_run=int(stalled),
                trajectory=traj,
                predicted_trajectory=None if stalled else traj,
            )
        )
        if not stalled:
            pos = nxt
    result = RunSummary(
        converged=False,
        stop_reason="max-steps",
        steps=n_steps,
        stalled_steps=1,
        records=tuple(records),
        rms_history=np.array([*rms, rms[-1]]),
        final_positions=pos,
        final_rms=rms[-1],
        min_pair_distance=20.0,
        sim_time=1.67 * n_steps,
        wall_time=0.1,
    )
    return start, records, result


def _log(path: Path, *, change=None, **options) -> None:
    """Log the made-up run to `path` (each record through `change` first, if given)."""
    from tvflow.viz._rerun_sink import RerunSink

    start, records, result = _records()
    if change is not None:
        records = [change(r) for r in records]
    rec = rr.RecordingStream("tvflow-test", make_default=False, make_thread_default=False)
    rec.save(str(path))
    sink = RerunSink(rec, **options)
    sink.on_start(start)
    for r in records:
        sink.on_step(r)
    sink.on_end(result)
    rec.flush()
    rec.disconnect()


def test_contract_entities_one_row_per_step(tmp_path):
    f = tmp_path / "run.rrd"
    _log(f)
    verify(f)
    ents = read_recording(f)
    assert_contract(ents, steps=4)
    # Styles are static: radius = bead radius, one colour per particle.
    radii = ents["/particles"].values["Points2D:radii"]
    assert radii and all(v == pytest.approx(1.5) for batch in radii if batch for v in batch)
    colors = [c for c in ents["/particles"].values["Points2D:colors"] if c]
    assert colors and len(set(colors[0])) == 3
    assert ents["/particles"].static_rows == 1


def test_stalled_step_clears_the_scan_path(tmp_path):
    f = tmp_path / "run.rrd"
    _log(f)
    e = read_recording(f)["/scan/path"]
    strips = e.values["LineStrips2D:strips"]
    # static style row carries no strips; the temporal rows, in step order:
    temporal = [s for s in strips if s is not None]
    by_step = dict(zip(e.steps, temporal[-len(e.steps) :], strict=True))
    assert len(by_step[0]) == 1 and len(by_step[3]) == 0
    seg = np.array(by_step[0][0])
    np.testing.assert_allclose(np.linalg.norm(seg[1] - seg[0]), 2 * 7.77, rtol=1e-6)


def test_time_timelines(tmp_path):
    f = tmp_path / "run.rrd"
    _log(f)
    from rerun.chunk import RrdReader

    for chunk in RrdReader(str(f)).store().stream():
        if chunk.entity_path == "/metrics/rms" and not chunk.is_static:
            assert {"step", "sim_time"} <= set(chunk.timeline_names)
            break
    else:
        pytest.fail("no temporal /metrics/rms chunk")


def test_candidates_logged_when_asked(tmp_path):
    f = tmp_path / "run.rrd"
    _log(f, log_candidates=8)
    ents = read_recording(f)
    assert ents["/scan/candidates"].rows == 4


def test_sink_validates_options():
    from tvflow.viz._rerun_sink import RerunSink

    rec = rr.RecordingStream("tvflow-test", make_default=False, make_thread_default=False)
    # through tvflow.core's validator: the field, its range with the unit, the value
    with pytest.raises(ValueError, match=r"^bead_radius must be > 0 µm, got 0\.0$"):
        RerunSink(rec, bead_radius=0.0)
    with pytest.raises(ValueError, match=r"^bead_radius must be finite, got nan$"):
        RerunSink(rec, bead_radius=float("nan"))
    with pytest.raises(ValueError, match=r"^log_candidates must be an integer >= 0, got -1$"):
        RerunSink(rec, log_candidates=-1)
    with pytest.raises(ValueError, match=r"^log_candidates must be an integer, got True"):
        RerunSink(rec, log_candidates=True)
    with pytest.raises(ValueError, match="RecordingStream"):
        RerunSink(None)


def test_engine_import_does_not_import_rerun():
    code = (
        "import sys, tvflow.engine, tvflow.viz, tvflow.viz._rerun_sink, tvflow.viz._rerun_output; "
        "assert 'rerun' not in sys.modules, 'rerun imported eagerly'"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)


def test_particle_colors_are_distinct_and_stable():
    from tvflow.viz._rerun_style import particle_colors

    c = particle_colors(40)
    assert c.shape == (40, 3) and c.dtype == np.uint8
    assert len({tuple(x) for x in c[:12]}) == 12
    np.testing.assert_array_equal(particle_colors(9), c[:9])


def test_a_served_session_logs_every_frame(tmp_path):
    """`tvflow serve`: the one `Runner` drives the LabVIEW bridge with the rig's rerun
    sink, so every served frame becomes a step of the recording (no wrapper of its own)."""
    sys.path.insert(0, str(Path(__file__).parent))
    from hardware_fakes import FakeController, FakeLabVIEW
    from tvflow.engine import MEASURED, Runner, RunParams
    from tvflow.hardware import BridgePlant, BridgeServer
    from tvflow.viz import RerunRigSink

    f = tmp_path / "serve.rrd"
    rec = rr.RecordingStream("tvflow-test", make_default=False, make_thread_default=False)
    rec.save(str(f))
    plant = BridgePlant(period=0.5, targets=[[0.0, 0.0], [10.0, 0.0]])
    params = RunParams(max_steps=100, stop_rms=0.0, max_stalled_steps=0, decision_time=MEASURED)
    runner = Runner(plant, FakeController(duration=0.25), None, params=params)
    runner.sinks.append(RerunRigSink(rec))
    with BridgeServer(plant) as srv:
        import threading

        t = threading.Thread(target=runner.run, daemon=True)
        t.start()
        with FakeLabVIEW(srv.address) as lab:
            for k in range(4):
                pts = [[-5.0 + k, 3.0], [14.0, -2.0 + k]]
                reply = lab.ask({"type": "positions", "frame": k, "positions": pts})
                assert reply["type"] == "scan" and reply["frame"] == k
    t.join(10)
    assert runner.summary is not None and runner.summary.steps == 4
    assert runner.summary.stop_reason == "cancelled"
    rec.flush()
    rec.disconnect()
    verify(f)
    assert_contract(read_recording(f), steps=4)


def test_goal_runs_log_the_placed_pattern_and_the_stage_changes(tmp_path):
    from dataclasses import replace

    from tvflow.engine import GoalRecord
    from tvflow.viz._rerun_sink import RerunSink

    start, records, result = _records()
    placed = np.array([[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]])
    stages = [0, 0, 1, 1]
    goal_records = [
        replace(r, goal=GoalRecord(stage=s, placed=placed + k, centre=placed.mean(0), rotation=0.1))
        for k, (r, s) in enumerate(zip(records, stages, strict=True))
    ]
    f = tmp_path / "goal.rrd"
    rec = rr.RecordingStream("tvflow-test", make_default=False, make_thread_default=False)
    rec.save(str(f))
    sink = RerunSink(rec)
    sink.on_start(start)
    for r in goal_records:
        sink.on_step(r)
    sink.on_end(result)
    rec.flush()
    rec.disconnect()
    verify(f)
    ents = read_recording(f)
    assert ents["/targets/placed"].rows == 4
    last = [p for p in ents["/targets/placed"].values["Points2D:positions"] if p][-1]
    np.testing.assert_allclose(np.array(last), placed + 3)
    # One line at the first step and one where stage 0 gives way to stage 1.
    assert sorted(ents["/stages"].steps) == [0, 2]
    texts = [t for t in ents["/stages"].values["TextLog:text"] if t]
    assert [t[0] for t in texts] == ["stage 0", "stage 1"]


def test_a_stuck_bead_gets_a_halo_and_a_label_from_the_step_it_was_found(tmp_path):
    from dataclasses import replace

    f = tmp_path / "stuck.rrd"
    _log(f, change=lambda r: replace(r, stuck=(1,) if r.step >= 2 else ()))
    verify(f)
    ents = read_recording(f)
    stuck = ents["/stuck"]
    assert stuck.static_rows == 1 and sorted(stuck.steps) == [2, 3]
    labels = [batch for batch in stuck.values["Points2D:labels"] if batch]
    assert labels and all(batch == ["stuck 1"] for batch in labels)
    positions = [batch for batch in stuck.values["Points2D:positions"] if batch]
    _, records, _ = _records()
    np.testing.assert_allclose(np.array(positions[-1]), records[-1].positions[[1]])
