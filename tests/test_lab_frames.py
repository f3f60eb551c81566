"""`tvflow run --frames`: raw frames as OME-Zarr, replay from frames, crash safety, the
writer's back-pressure and `tvflow export --tracks`."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import threading
import time
from types import SimpleNamespace
from typing import ClassVar

import numpy as np
import pytest

pytest.importorskip("zarr")
pytest.importorskip("ome_zarr")

from tvflow._cli import main
from tvflow.viz import FrameRecorder, RecordedFrames

SHAPE = (160, 160)
CONFIG = f"""
seed = 4
[flow]
velocity_factor = 3.0
[step]
duration = 0.2
[controller]
method = "best-of-batch"
durations = [0.1, 0.2]
window = [-8.0, -8.0, 8.0, 8.0]
max_candidates = 64
batch = 64
[particles]
positions = [[-5.0, 3.0], [5.0, -3.0]]
[targets]
positions = [[-3.0, 0.0], [3.0, 0.0]]
[model]
mode = "table"
calibrate = "off"
[run]
max_steps = 100
stop_rms = 0.0
diffusion = 0.01
[hardware]
calibration = "true"
[hardware.sim]
shape = [{SHAPE[0]}, {SHAPE[1]}]
"""


def _lines(path) -> list[dict]:
    if not os.path.exists(path):
        return []
    out = []
    with open(path, encoding="utf-8") as fh:
        text = fh.read()
    for line in text.splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            break  # a line being written
    return out


@pytest.fixture(scope="module")
def run100(tmp_path_factory):
    """One 100-step `tvflow run --hardware sim --frames R.zarr` (virtual clock)."""
    d = tmp_path_factory.mktemp("frames")
    cfg = d / "rig.toml"
    cfg.write_text(CONFIG)
    argv = ["run", str(cfg), "--quiet", "--no-rerun", "--frames", str(d / "R.zarr")]
    argv += ["--record", str(d / "R.jsonl"), "--json", str(d / "S.json")]
    assert main(argv) == 0
    return SimpleNamespace(dir=d, zarr=d / "R.zarr", jsonl=d / "R.jsonl", json=d / "S.json")


def test_frames_open_with_ome_zarr_and_plain_zarr(run100):
    import zarr
    from ome_zarr.io import parse_url
    from ome_zarr.reader import Multiscales, Reader

    summary = json.loads(run100.json.read_text())
    assert summary["steps"] == 100
    assert summary["frames_written"] == 100 and summary["frames_dropped"] == 0
    # ome-zarr's own reader: one multiscale image, axes t, y, x
    nodes = list(Reader(parse_url(str(run100.zarr)))())
    image = next(n for n in nodes if any(isinstance(s, Multiscales) for s in n.specs))
    axes = [a["name"] for a in image.metadata["axes"]]
    assert axes == ["t", "y", "x"]
    assert tuple(image.data[0].shape) == (100, *SHAPE)
    # plain zarr
    arr = zarr.open_array(str(run100.zarr / "0"), mode="r")
    assert arr.shape == (100, *SHAPE) and arr.dtype == np.uint16 and arr.chunks == (1, *SHAPE)
    frame = np.asarray(arr[7])
    assert frame.max() > frame.min()  # beads, not an empty chunk
    meta = RecordedFrames.read(run100.zarr)
    assert meta.count == 100 and meta.shape == SHAPE
    assert np.isfinite(meta.timestamp).all() and (np.diff(meta.timestamp) > 0).all()
    np.testing.assert_allclose(np.diff(meta.time), 0.2, rtol=1e-6)  # the virtual clock's period
    assert (meta.exposure == 0.01).all()  # [hardware] exposure's default
    assert (meta.step == np.arange(100)).all()
    # the calibration affine: 0.162 µm px, image centre at 0 ("true" calibration)
    a = meta.pixel_to_sample[0]
    np.testing.assert_allclose(a[:, :2], 0.162 * np.eye(2), atol=1e-12)
    np.testing.assert_allclose(a[:, :2] @ [(SHAPE[1] - 1) / 2, (SHAPE[0] - 1) / 2] + a[:, 2], 0)


def test_the_record_links_each_step_to_its_frame(run100):
    steps = [r for r in _lines(run100.jsonl) if r["type"] == "step"]
    assert [r["frame_index"] for r in steps] == list(range(100))
    end = _lines(run100.jsonl)[-1]
    assert end["type"] == "end" and end["frames_written"] == 100


def test_replay_from_frames_finds_the_recorded_positions(run100, capsys):
    out = run100.dir / "replay.json"
    argv = ["replay", str(run100.jsonl), "--frames", str(run100.zarr), "--no-rerun"]
    assert main([*argv, "--json", str(out)]) == 0
    got = json.loads(out.read_text())
    assert got["redetect_frames"] == 100 and got["redetect_missing"] == 0
    assert got["redetect_rms_um"] <= 0.01
    assert "re-detected with tvflow on 100 frames" in capsys.readouterr().out


def test_trackpy_finds_the_recorded_positions(run100):
    pytest.importorskip("trackpy")
    from tvflow.engine import RecordedRun
    from tvflow.hardware import redetect

    frames = RecordedFrames.read(run100.zarr)
    rec = RecordedRun.read(run100.jsonl)
    few = range(0, 100, 20)  # trackpy takes ~0.1–1 s per frame here
    found = redetect(
        ((frames.image(i), frames.pixel_to_sample[i]) for i in few),
        rec.observed[list(few)],
        detector="trackpy",
    )
    assert found.frames == 5 and found.missing == 0
    assert found.rms_um <= 0.1


def test_export_tracks_in_trackpy_columns(run100):
    out = run100.dir / "tracks.csv"
    assert main(["export", str(run100.jsonl), "--tracks", str(out)]) == 0
    with out.open(encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0])[:6] == ["frame", "particle", "x", "y", "x_um", "y_um"]
    assert len(rows) == 200
    rec = _lines(run100.jsonl)[1 + 42]
    r = next(r for r in rows if r["frame"] == "42" and r["particle"] == "1")
    x_um, y_um = rec["observed_um"][1]
    assert (float(r["x_um"]), float(r["y_um"])) == pytest.approx((x_um, y_um), abs=1e-6)
    # px back through the recorded affine (0.162 µm/px, centre at (79.5, 79.5) px)
    assert float(r["x"]) == pytest.approx(x_um / 0.162 + 79.5, abs=1e-3)
    assert float(r["y"]) == pytest.approx(y_um / 0.162 + 79.5, abs=1e-3)


def _record(step: int, frame) -> SimpleNamespace:
    return SimpleNamespace(
        step=step,
        time=0.2 * step,
        frame=frame,
        frame_time=0.2 * step,
        exposure=0.01,
        pixel_to_sample=np.array([[0.1, 0, 0], [0, 0.1, 0]]),
    )


def test_a_slow_disk_drops_frames_and_never_blocks_the_loop(tmp_path):
    rec = FrameRecorder(tmp_path / "slow.zarr", queue_size=2, write_delay=0.3)
    rec.on_start(SimpleNamespace(period=0.2))
    frame = np.arange(64, dtype=np.uint16).reshape(8, 8)
    indices = []
    for k in range(10):
        rec.on_step(_record(k, frame))
        indices.append(rec.frame_index(k))
    # the writer holds at most one frame and the queue two: the other 7 are dropped
    assert rec.frames_dropped >= 7
    extra = rec.summary_extra()  # drains the queue
    assert extra["frames_written"] + extra["frames_dropped"] == 10
    assert extra["frames_written"] == sum(i is not None for i in indices)
    stored = RecordedFrames.read(tmp_path / "slow.zarr")
    assert stored.count == extra["frames_written"]
    kept = [k for k, i in enumerate(indices) if i is not None]
    assert stored.step.tolist() == kept
    np.testing.assert_array_equal(stored.image(stored.count - 1), frame)


class _Watched(FrameRecorder):
    """`tvflow run --frames`'s recorder with a 2-frame queue, watching the control loop:
    the thread of every `on_step`, whether its queue put could block, and the frames in
    flight (queued, not yet written) when it came."""

    made: ClassVar[list[_Watched]] = []

    def __init__(self, *args, **kw) -> None:
        super().__init__(*args, **{**kw, "queue_size": 2})
        self.step_threads: set[int] = set()
        self.blocking_puts = 0
        self.in_flight: list[int] = []
        self._in_step = False
        put = self._queue.put

        def watched_put(item, block=True, timeout=None):
            if self._in_step:
                self.blocking_puts += bool(block)
            return put(item, block, timeout)

        self._queue.put = watched_put  # type: ignore[method-assign]
        _Watched.made.append(self)

    def on_step(self, record) -> None:
        self.step_threads.add(threading.get_ident())
        self.in_flight.append(self._queued - self.frames_written)
        self._in_step = True
        try:
            super().on_step(record)
        finally:
            self._in_step = False


def test_a_slow_disk_in_a_run_drops_frames_and_the_loop_never_waits(tmp_path, monkeypatch):
    """Issue 21's back-pressure bar, functionally (its timing is
    benchmarks/frames_backpressure.py): a real-clock sim-rig run at T = 0.2 s whose every
    frame write takes 1 s. Frames are dropped and counted; the control loop only ever
    offers a frame without blocking, the frames in flight never pass the queue's bound,
    every write happens off the control thread, and every step's frame is accounted for
    (written, with its index in the JSONL, or dropped, with null)."""
    import tvflow.viz
    from tvflow.viz import _frames

    writers: set[int] = set()
    append = _frames._FrameStore.append

    def watched_append(store, image, row):
        writers.add(threading.get_ident())
        return append(store, image, row)

    monkeypatch.setattr(_frames._FrameStore, "append", watched_append)
    monkeypatch.setattr(tvflow.viz, "FrameRecorder", _Watched)
    _Watched.made.clear()
    cfg = tmp_path / "slow.toml"
    text = CONFIG.replace('calibration = "true"', 'calibration = "true"\nclock = "real"')
    cfg.write_text(text + "[hardware.sim.faults]\nslow_writer_s = 1.0\n")
    store, record, out = tmp_path / "S.zarr", tmp_path / "S.jsonl", tmp_path / "S.json"
    argv = ["run", str(cfg), "--quiet", "--no-rerun", "--max-steps", "15"]
    argv += ["--frames", str(store), "--record", str(record), "--json", str(out)]
    assert main(argv) == 0
    (rec,) = _Watched.made
    summary = json.loads(out.read_text())
    assert summary["steps"] == 15
    assert summary["frames_dropped"] > 0
    assert summary["frames_written"] + summary["frames_dropped"] == 15
    assert rec.blocking_puts == 0  # the loop never waited for room
    assert max(rec.in_flight) <= rec.queue_size + 1  # the queue and the frame being written
    assert writers and not writers & rec.step_threads  # no write on the control thread
    index = [s["frame_index"] for s in _lines(record) if s["type"] == "step"]
    assert sum(i is None for i in index) == summary["frames_dropped"]
    assert [i for i in index if i is not None] == list(range(summary["frames_written"]))
    assert RecordedFrames.read(store).count == summary["frames_written"]


def test_on_a_virtual_clock_the_recorder_waits_instead(tmp_path):
    rec = FrameRecorder(tmp_path / "wait.zarr", queue_size=1, drop_when_full=False)
    rec.on_start(SimpleNamespace(period=0.2))
    for k in range(5):
        rec.on_step(_record(k, np.full((8, 8), k, dtype=np.uint16)))
    rec.on_end(None)
    stored = RecordedFrames.read(tmp_path / "wait.zarr")
    assert rec.frames_dropped == 0 and stored.count == 5
    assert [int(stored.image(k)[0, 0]) for k in range(5)] == list(range(5))


def test_a_missing_store_is_a_clear_error(tmp_path):
    with pytest.raises(ValueError, match="not a tvflow frames store"):
        RecordedFrames.read(tmp_path / "none.zarr")


def test_sigterm_at_step_50_leaves_every_written_frame_readable(tmp_path):
    cfg = tmp_path / "rig.toml"
    cfg.write_text(CONFIG.replace("max_steps = 100", "max_steps = 1000"))
    record, store = tmp_path / "R.jsonl", tmp_path / "R.zarr"
    cmd = [sys.executable, "-m", "tvflow", "run", str(cfg), "--quiet", "--no-rerun"]
    cmd += ["--frames", str(store), "--record", str(record)]
    proc = subprocess.Popen(
        cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=dict(os.environ)
    )
    try:
        deadline = time.monotonic() + 240
        while sum(r.get("type") == "step" for r in _lines(record)) < 50:
            assert proc.poll() is None, proc.communicate()[1]
            assert time.monotonic() < deadline, "the run made no 50 steps"
            time.sleep(0.05)
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
    assert proc.returncode == 128 + signal.SIGTERM, err
    end = _lines(record)[-1]
    assert end["type"] == "end" and end["stop_reason"] == "interrupted"
    stored = RecordedFrames.read(store)
    assert stored.count == end["frames_written"] >= 50
    # the step the signal cut short may have reached no sink
    assert end["steps"] - 1 <= end["frames_written"] + end["frames_dropped"] <= end["steps"]
    for i in range(stored.count):
        img = stored.image(i)
        assert img.shape == SHAPE and img.max() > img.min()
