"""Step maps built in the background: the controller keeps deciding on the maps it has.

A controller in mode "map" looks up one step map per scan count (`FlowModel.step_map`),
built on first use: a second or more per velocity factor on 2 cores. Online calibration
hands the controller a model at a new v, and a new dose needs a new map; a decision that
builds them blocks for that long. `MapBuilds` instead has the maps of a model the
controller does not use yet built elsewhere, and hands the model over at the next `poll`
after they are ready. Decisions meanwhile use the model, and the maps, they had. The
newest model asked for wins: one asked for while a build runs is built next, and any
finished in between is handed over on the way.

The default builder is a worker process (`MapWorker`: Taichi is not thread-safe); a
thread of this process only waits for it, and the hand-over loads the maps it wrote to
the disk cache. A model whose maps are all in memory (or that needs none: modes "exact"
and "table") is handed over at once, as is every model of a synchronous request (a
simulation whose decisions are charged a fixed time: the build costs no simulated time,
and a seed then reproduces the run exactly) and one whose options turn the disk cache
off (built on the loop's thread, as before).

`prebuild` builds the controller's own maps, every scan count of its schedule (dose
ladder), on this thread; `warm_up` also makes one throw-away decision that compiles the
kernels. `tvflow serve` does, before it says "listening", and so does a `Runner` whose
decisions are charged their measured time, before its first frame, so that the first
decision is as fast as the rest.
"""

from __future__ import annotations

import threading
from typing import Any


def scan_counts(controller) -> tuple[int, ...]:
    """The scan counts whose step maps `controller`'s decisions look up: those of its
    `schedule` (durations or dose ladder), else the one of its period (none without)."""
    schedule = getattr(controller, "schedule", None)
    if schedule:
        return tuple(sorted({int(n) for _, n in schedule}))
    period = getattr(controller, "period", None)
    if period is None:
        return ()
    return (int(controller.model.params.scan_count(period)),)


def maps_ready(model, counts) -> bool:
    """Whether `model` can decide on every scan count of `counts` without a build."""
    from ._map_worker import MapWorker

    return MapWorker.ready(model, counts)


class MapBuilds:
    """Has a controller's next model's step maps built in the background.

    Args:
        controller: an engine `Controller` (its `.model` is replaced by `poll`).
        builder: what builds: ``ready(model, counts)`` (nothing to build),
            ``accepts(model)`` (can be built in the background), ``build(model, counts)``
            (on the waiting thread, blocking), ``load(model, counts) -> bool`` (at the
            hand-over, on the loop's thread) and ``build_here(model, counts)``; None =
            the process's `MapWorker`. Tests pass a slow fake.
    """

    def __init__(self, controller, *, builder=None) -> None:
        if builder is None:
            from ._map_worker import WORKER

            builder = WORKER
        self.controller = controller
        self.builder = builder
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._queued: tuple[int, Any] | None = None
        self._done: tuple[int, Any, tuple[int, ...]] | None = None
        self._seq = 0
        self._applied = 0
        self._target: Any = None
        self.builds = 0
        """Models whose maps were built in the background."""
        self.switches = 0
        """Models handed to the controller."""
        self.errors: list[str] = []
        """Builds that failed (the controller kept its model)."""

    @property
    def target(self):
        """The newest model asked for (the controller's own when none is pending)."""
        with self._lock:
            return self._target if self._target is not None else self.controller.model

    @property
    def building(self) -> bool:
        """Whether a build runs or waits its turn."""
        with self._lock:
            return self._thread is not None

    def prebuild(self) -> None:
        """Build the controller's own maps now, on this thread: before a server says it
        is listening."""
        model = getattr(self.controller, "model", None)
        if model is not None:  # (a controller of one's own may have none)
            self.builder.build_here(model, scan_counts(self.controller))

    def warm_up(self, targets=None, *, record_every: int | None = None) -> None:
        """`prebuild`, and one throw-away decision 1 µm beside `targets` ((N, 2) µm; one
        bead near the origin without) that compiles the kernels the decisions use, so
        that the first real decision is as fast as the rest. With `record_every`, the
        recorded trajectory of that decision too (another kernel). The controller's random
        stream is put back as it was, and its measured cost per unit of work forgotten
        (it held the compilation).
        """
        import numpy as np

        from ._latency import LatencyCompensation

        self.prebuild()
        c = self.controller
        model = getattr(c, "model", None)
        if model is not None:
            LatencyCompensation.warm(model)
        goal = np.zeros((1, 2)) if targets is None or not len(targets) else np.asarray(targets)
        goal = np.asarray(goal, dtype=np.float64)
        rng = getattr(c, "rng", None)
        state = rng.bit_generator.state if isinstance(rng, np.random.Generator) else None
        decision = c.propose(goal + 1.0, goal)
        if record_every is not None and hasattr(c, "predicted_trajectory"):
            c.predicted_trajectory(goal + 1.0, decision, record_every=record_every)
        if isinstance(rng, np.random.Generator) and state is not None:
            rng.bit_generator.state = state  # the decisions that count draw as before
        work = getattr(c, "work", None)
        if work is not None and hasattr(work, "cost"):
            work.cost = None

    def request(self, model, *, background: bool = True) -> None:
        """Give the controller `model` once its maps are built: at once when it needs
        no build, or built here first when not `background` (or the builder cannot);
        else after a build in the background, at a later `poll`."""
        counts = scan_counts(self.controller)
        b = self.builder
        quick = b.ready(model, counts)
        here = not quick and not (background and b.accepts(model))
        with self._lock:
            self._seq += 1
            seq = self._seq
            self._target = model
            if not (quick or here):
                self._queued = (seq, model)
                if self._thread is None:
                    self._thread = threading.Thread(
                        target=self._work, args=(counts,), name="tvflow-map-build", daemon=True
                    )
                    self._thread.start()
                return
        if here:
            b.build_here(model, counts)
        self._hand_over(seq, model)

    def poll(self) -> bool:
        """Hand the controller a model whose build has finished (its maps loaded now);
        True when it did."""
        with self._lock:
            done, self._done = self._done, None
        if done is None:
            return False
        seq, model, counts = done
        if not self.builder.load(model, counts):
            self.errors.append("the built step maps were not found in the disk cache")
            return False
        return self._hand_over(seq, model)

    def wait(self, timeout: float | None = None) -> bool:
        """Wait for the builds in flight (tests, benchmarks), then `poll`; True when none
        is left."""
        with self._lock:
            thread = self._thread
        if thread is not None:
            thread.join(timeout)
        self.poll()
        return not self.building

    # ------------------------------------------------------------------ internals
    def _hand_over(self, seq: int, model) -> bool:
        with self._lock:
            if seq <= self._applied:
                return False  # a newer model is in place already
            self._applied = seq
            if seq == self._seq:
                self._target = None
        self.controller.model = model
        self.switches += 1
        return True

    def _work(self, counts: tuple[int, ...]) -> None:
        """The waiting thread: have the newest queued model built, offer it, repeat."""
        while True:
            with self._lock:
                job, self._queued = self._queued, None
                if job is None:
                    self._thread = None
                    return
            seq, model = job
            try:
                self.builder.build(model, counts)
            except Exception as exc:  # the controller keeps its maps; say why
                with self._lock:
                    self.errors.append(f"{type(exc).__name__}: {exc}")
                    if self._target is model:
                        self._target = None
                continue
            with self._lock:
                self.builds += 1
                if self._done is None or self._done[0] < seq:
                    self._done = (seq, model, counts)
