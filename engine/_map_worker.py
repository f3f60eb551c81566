"""A worker process that builds step maps, so that no second thread of the loop's process
runs Taichi.

Taichi keeps one runtime per process, and its Python front end is not thread-safe: a
kernel compiled on one thread while another uploads an array fails ("from_numpy cannot
be called in Taichi-scope") or hangs the loop. So `MapBuilds` has its builds done here:
one process, spawned on first use, with its own Taichi on the same arch and half the
cores. It writes the maps to the disk cache (`StepMapOptions.cache_dir`, the same file
names as the loop's model computes), and the loop's process loads them from there when
it hands the new model over (`FlowModel.load_step_map`: milliseconds). A model whose
options turn the disk cache off cannot be handed over this way: it is built on the
loop's thread (`accepts` says False).
"""

from __future__ import annotations

import os
import threading
from dataclasses import replace


class MapWorker:
    """The step-map builder of `MapBuilds` (see the module docstring)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._proc = None
        self._conn = None

    # -- what MapBuilds asks ------------------------------------------------------------
    @staticmethod
    def ready(model, counts) -> bool:
        """Whether `model` decides on `counts` without any build (in memory, or not mode
        "map")."""
        if getattr(model, "mode", None) != "map":
            return True
        return all(model.has_step_map(int(n)) for n in counts)

    @staticmethod
    def accepts(model) -> bool:
        """Whether `model`'s maps can be built here and handed over through the disk."""
        options = getattr(model, "map_options", None)
        return options is not None and bool(options.disk_cache)

    @staticmethod
    def build_here(model, counts) -> None:
        """Build (or load) the maps on the calling thread (a prebuild; a fixed decision
        time)."""
        if getattr(model, "mode", None) == "map":
            for n in counts:
                model.step_map(int(n))

    @staticmethod
    def load(model, counts) -> bool:
        """The maps the worker wrote, into `model`'s memory; False where one is missing."""
        if getattr(model, "mode", None) != "map":
            return True
        return all(model.load_step_map(int(n)) for n in counts)

    def build(self, model, counts) -> None:
        """Have the worker build `model`'s maps for `counts` into the disk cache; blocks
        until it has (run it on a thread). Raises RuntimeError with the worker's error."""
        job = {
            "params": model.params,
            "arch": model.arch,
            "precision": model.precision,
            "table_spacing": model.table_spacing,
            "map_options": replace(model.map_options, progress=False),
            "counts": tuple(int(n) for n in counts),
        }
        with self._lock:
            conn = self._connection()
            try:
                conn.send(job)
                status, message = conn.recv()
            except (EOFError, OSError) as exc:
                self._forget()
                raise RuntimeError(f"the step-map worker stopped: {exc}") from exc
        if status != "ok":
            raise RuntimeError(message)

    def close(self) -> None:
        """Stop the worker process (it also stops with this one)."""
        with self._lock:
            if self._conn is not None:
                try:
                    self._conn.send(None)
                except OSError:
                    pass
            if self._proc is not None:
                self._proc.join(5)
            self._forget()

    # ------------------------------------------------------------------ internals
    def _connection(self):
        if self._proc is not None and self._proc.is_alive():
            return self._conn
        import multiprocessing as mp

        ctx = mp.get_context("spawn")  # a forked Taichi runtime is not usable
        parent, child = ctx.Pipe()
        threads = max(1, (os.cpu_count() or 2) // 2)
        self._proc = ctx.Process(
            target=serve_builds, args=(child, threads), name="tvflow-map-worker", daemon=True
        )
        self._proc.start()
        child.close()
        self._conn = parent
        return parent

    def _forget(self) -> None:
        if self._conn is not None:
            self._conn.close()
        self._proc = self._conn = None


def serve_builds(conn, threads: int) -> None:
    """The worker process: build every job's maps (they land in the disk cache) and
    answer ("ok", "") or ("error", why), until the pipe closes or a None job."""
    started = False
    while True:
        try:
            job = conn.recv()
        except (EOFError, OSError):
            return
        if job is None:
            return
        try:
            from tvflow.kernels import FlowModel, init

            if not started:
                init(job["arch"], cpu_threads=threads)
                started = True
            model = FlowModel(
                job["params"],
                arch=job["arch"],
                precision=job["precision"],
                mode="map",
                table_spacing=job["table_spacing"],
                map_options=job["map_options"],
            )
            for n in job["counts"]:
                model.step_map(n)
            conn.send(("ok", ""))
        except Exception as exc:  # the loop keeps its maps; it is told why
            conn.send(("error", f"{type(exc).__name__}: {exc}"))


WORKER = MapWorker()
"""The process's one step-map worker (spawned on its first build)."""
