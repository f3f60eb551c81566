"""Raw camera frames as an OME-Zarr image, written as they come (`tvflow run --frames`).

Layout of RUN.zarr (Zarr v3, OME-NGFF 0.5, written with `zarr` and `ome-zarr`):

- ``0``: the frames, uint16, shape (T, H, W), axes ``t, y, x``, one chunk per frame; T grows
  by one per frame written (an open-ended t axis). The multiscales metadata carries the
  period [s] and the pixel size [µm] as the scale.
- ``tvflow/frames``: per-frame metadata, float64, shape (T, 10), columns (`META_COLUMNS`):
  ``time_s`` (the plant's clock when the frame was observed), ``timestamp_s`` (the
  camera's or driver's own timestamp, NaN where it gives none), ``exposure_s``, ``step``
  (the loop step the frame was decided on) and the calibration affine pixel (column, row,
  1) → sample µm, row-major (``a00 a01 a02 a10 a11 a12``).
- the group's ``tvflow`` attribute: ``{"format": "tvflow-frames", "version": 1, ...}``.

Writing stays off the control path: `FrameRecorder.on_step` hands the frame to a bounded
queue and returns at once; a writer thread appends it. When the queue is full (the disk
is behind) the frame is dropped and counted (``frames_dropped``). Each frame's image is
appended before its metadata row, so a row in ``tvflow/frames`` always names a complete
image: after SIGTERM the loop's cleanup drains the queue; after a hard crash every frame
whose row was written is readable (`RecordedFrames.count`).
"""

from __future__ import annotations

import math
import os
import queue
import threading
import time
import warnings
from dataclasses import dataclass

import numpy as np

FORMAT = "tvflow-frames"
VERSION = 1
META_COLUMNS = (
    "time_s",
    "timestamp_s",
    "exposure_s",
    "step",
    "a00",
    "a01",
    "a02",
    "a10",
    "a11",
    "a12",
)
"""Columns of ``tvflow/frames`` (see the module docstring)."""

_STOP = object()


def import_zarr():
    """`zarr` and `ome_zarr.writer`, or ImportError naming the extra to install."""
    try:
        import zarr

        with warnings.catch_warnings():
            # ome-zarr 0.12+ builds a deprecated `Scaler()` default at import time
            warnings.simplefilter("ignore", DeprecationWarning)
            import ome_zarr.writer
    except ImportError as exc:
        raise ImportError(
            f"writing frames needs zarr and ome-zarr: pip install 'tvflow[frames]' ({exc})"
        ) from None
    return zarr, ome_zarr.writer


def _meta_row(record) -> np.ndarray:
    """One ``tvflow/frames`` row for a step record (see `META_COLUMNS`)."""
    affine = record.pixel_to_sample
    a = np.full(6, np.nan) if affine is None else np.asarray(affine, dtype=np.float64).ravel()
    stamp = record.frame_time
    exposure = record.exposure
    return np.array(
        [
            float(record.time),
            math.nan if stamp is None else float(stamp),
            math.nan if exposure is None else float(exposure),
            float(record.step),
            *a[:6],
        ],
        dtype=np.float64,
    )


class FrameRecorder:
    """A sink writing every step's camera frame to an OME-Zarr image (module docstring).

    Args:
        path: the ``.zarr`` folder to create (an existing one is replaced).
        queue_size: frames that may wait for the disk before new ones are dropped.
        write_delay: seconds added to every frame write (a slow disk, for tests:
            ``[hardware.sim.faults] slow_writer_s``).
        drain_timeout: at the end, how long [s] to wait for the queued frames.
        drop_when_full: True (a real clock): a frame that finds the queue full is dropped,
            so that the loop is never slowed; False (a virtual clock, whose simulated time
            a wait does not change): `on_step` waits for room, and no frame is dropped.
    """

    def __init__(
        self,
        path: str | os.PathLike,
        *,
        queue_size: int = 16,
        write_delay: float = 0.0,
        drain_timeout: float = 60.0,
        drop_when_full: bool = True,
    ) -> None:
        from tvflow.core import count, finite_real

        self.path = os.fspath(path)
        self.queue_size = count("queue_size", queue_size, lo=1)
        self.write_delay = finite_real("write_delay", write_delay, lo=0.0, unit="s")
        self.drain_timeout = finite_real("drain_timeout", drain_timeout, lo=0.0, unit="s")
        self.drop_when_full = bool(drop_when_full)
        self.frames_written = 0
        """Frames on disk, image and metadata row."""
        self.frames_dropped = 0
        """Frames not written: the queue was full (or the writer had failed)."""
        self.error: str | None = None
        """The writer's error, if it failed (later frames are dropped)."""
        self._queue: queue.Queue = queue.Queue(maxsize=self.queue_size)
        self._thread: threading.Thread | None = None
        self._queued = 0
        self._last: tuple[int, int | None] = (-1, None)
        self._period = math.nan
        self._closed = False

    # -- the sink ------------------------------------------------------------------------
    def on_start(self, start) -> None:
        """Start the writer thread (the store is created at the first frame, for its shape)."""
        import_zarr()  # fail now, before the run, if the extra is missing
        self._period = float(start.period)
        self._thread = threading.Thread(target=self._write_loop, name="tvflow-frames", daemon=True)
        self._thread.start()

    def on_step(self, record) -> None:
        """Queue the record's frame; a full queue drops it (or, with `drop_when_full`
        False, is waited for)."""
        index: int | None = None
        if record.frame is not None:
            if self.error is None and not self._closed:
                item = (self._queued, record.frame, _meta_row(record))
                try:
                    self._queue.put(item, block=not self.drop_when_full)
                    index = self._queued
                    self._queued += 1
                except queue.Full:
                    self.frames_dropped += 1
            else:
                self.frames_dropped += 1
        self._last = (int(record.step), index)

    def on_end(self, summary) -> None:
        """Write what is queued and close (also done by `summary_extra`)."""
        self.close()

    def summary_extra(self) -> dict:
        """The run summary's keys: frames_written, frames_dropped, frames_path
        (and frames_error); the queued frames are written first."""
        self.close()
        out: dict = {
            "frames_written": int(self.frames_written),
            "frames_dropped": int(self.frames_dropped),
            "frames_path": self.path,
        }
        if self.error is not None:
            out["frames_error"] = self.error
        return out

    def frame_index(self, step: int) -> int | None:
        """The t index in the store of step `step`'s frame (asked right after its
        `on_step`); None when it had no frame or it was dropped."""
        last_step, index = self._last
        return index if last_step == int(step) else None

    def close(self) -> None:
        """Wait (at most `drain_timeout`) for the queued frames, then stop the writer."""
        if self._closed:
            return
        self._closed = True
        thread = self._thread
        if thread is None:
            return
        deadline = time.monotonic() + self.drain_timeout
        while thread.is_alive():
            try:
                self._queue.put(_STOP, timeout=0.1)
                break
            except queue.Full:
                if time.monotonic() > deadline:
                    break
        thread.join(max(0.0, deadline - time.monotonic()))
        if thread.is_alive():
            self.error = self.error or f"frames still queued after {self.drain_timeout:g} s"
        # queued but not written (the writer failed or timed out): dropped as well
        self.frames_dropped += self._queued - self.frames_written

    # -- the writer thread ---------------------------------------------------------------
    def _write_loop(self) -> None:
        store = None
        while True:
            item = self._queue.get()
            if item is _STOP:
                return
            if self.error is not None:
                continue
            _, image, row = item
            try:
                if self.write_delay > 0:
                    time.sleep(self.write_delay)
                if store is None:
                    store = _FrameStore.create(self.path, image.shape, row, self._period)
                store.append(image, row)
                self.frames_written += 1
            except Exception as exc:  # the run goes on; later frames are dropped
                self.error = f"{type(exc).__name__}: {exc}"


class _FrameStore:
    """The zarr arrays of one run: the image and the metadata rows."""

    def __init__(self, image, meta) -> None:
        self.image = image
        self.meta = meta

    @classmethod
    def create(cls, path: str, shape, row: np.ndarray, period: float) -> _FrameStore:
        zarr, writer = import_zarr()
        h, w = (int(s) for s in shape)
        root = zarr.open_group(path, mode="w", zarr_format=3)
        image = root.create_array(
            "0",
            shape=(0, h, w),
            chunks=(1, h, w),
            dtype="uint16",
            fill_value=0,
            dimension_names=("t", "y", "x"),
        )
        group = root.create_group("tvflow")
        meta = group.create_array(
            "frames",
            shape=(0, len(META_COLUMNS)),
            chunks=(1024, len(META_COLUMNS)),
            dtype="float64",
            fill_value=math.nan,
            dimension_names=("t", "column"),
        )
        meta.attrs["columns"] = list(META_COLUMNS)
        a = row[4:10].reshape(2, 3)
        pixel = float(np.sqrt(abs(np.linalg.det(a[:, :2])))) if np.isfinite(a).all() else 1.0
        dt = period if math.isfinite(period) and period > 0 else 1.0
        writer.write_multiscales_metadata(
            root,
            [
                {
                    "path": "0",
                    "coordinateTransformations": [{"type": "scale", "scale": [dt, pixel, pixel]}],
                }
            ],
            axes=[
                {"name": "t", "type": "time", "unit": "second"},
                {"name": "y", "type": "space", "unit": "micrometer"},
                {"name": "x", "type": "space", "unit": "micrometer"},
            ],
            name="tvflow frames",
        )
        root.attrs["tvflow"] = {
            "format": FORMAT,
            "version": VERSION,
            "meta": "tvflow/frames",
            "columns": list(META_COLUMNS),
        }
        return cls(image, meta)

    def append(self, image: np.ndarray, row: np.ndarray) -> None:
        """The image first, then its row: a row always names a complete image."""
        self.image.append(np.asarray(image, dtype=np.uint16)[None], axis=0)
        self.meta.append(row[None], axis=0)


@dataclass(frozen=True, eq=False)
class RecordedFrames:
    """A frames store read back (lazily: `image(i)` reads one frame).

    Attributes:
        path: the ``.zarr`` folder.
        count: frames complete on disk (the metadata rows; ≤ the image's t length).
        shape: (H, W) [px].
        time: plant clock at each frame [s] (count,).
        timestamp: the camera's timestamps [s] (count,), NaN where none.
        exposure: [s] (count,).
        step: the loop step of each frame (count,) int.
        pixel_to_sample: the affine of each frame (count, 2, 3).
    """

    path: str
    count: int
    shape: tuple[int, int]
    time: np.ndarray
    timestamp: np.ndarray
    exposure: np.ndarray
    step: np.ndarray
    pixel_to_sample: np.ndarray
    _image: object

    @classmethod
    def read(cls, path: str | os.PathLike) -> RecordedFrames:
        """Open a frames store (ValueError naming the path if it is not one)."""
        zarr, _ = import_zarr()
        path = os.fspath(path)
        try:
            root = zarr.open_group(path, mode="r")
            info = dict(root.attrs.get("tvflow") or {})
            image = root["0"]
            meta = np.asarray(root["tvflow/frames"][:], dtype=np.float64)
        except (FileNotFoundError, KeyError) as exc:
            raise ValueError(f"{path}: not a tvflow frames store ({exc})") from None
        if info.get("format") != FORMAT:
            raise ValueError(f"{path}: not a tvflow frames store (no {FORMAT!r} attribute)")
        n = min(len(meta), int(image.shape[0]))
        meta = meta[:n]
        return cls(
            path=path,
            count=n,
            shape=(int(image.shape[1]), int(image.shape[2])),
            time=meta[:, 0],
            timestamp=meta[:, 1],
            exposure=meta[:, 2],
            step=meta[:, 3].astype(np.int64),
            pixel_to_sample=meta[:, 4:10].reshape(n, 2, 3),
            _image=image,
        )

    def image(self, i: int) -> np.ndarray:
        """Frame `i` (H, W) uint16."""
        if not 0 <= i < self.count:
            raise IndexError(f"frame {i} out of range 0..{self.count - 1}")
        return np.asarray(self._image[i])  # type: ignore[index]
