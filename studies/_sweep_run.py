"""Running a sweep: one Ray (actor) task per run, on a local Ray or a cluster.

Ray is imported inside the functions that need it. The runs go to a pool of long-lived
worker actors, one process each, so Taichi starts, the kernels load and the step maps are
read once per worker, not once per run. Each worker pins Taichi to its share of the CPU
threads (`tvflow.kernels.init(cpu_threads=...)`) before its first run builds a flow model,
and finalises Taichi when the sweep ends, so that the kernels it compiled reach Taichi's
offline cache (a Ray worker is killed, and would never write it).
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import socket
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

from tvflow.core import count

from ._sweep import BaseScenario, SweepSpec, aggregate_rows, apply_overrides


@dataclass(frozen=True)
class SweepProgress:
    """Where a sweep stands: runs finished, in flight and not yet started; ETA [s]."""

    finished: int
    running: int
    left: int
    errors: int
    elapsed_s: float
    eta_s: float | None

    @property
    def total(self) -> int:
        return self.finished + self.running + self.left


@dataclass(frozen=True)
class RunInfo:
    """Where and how one run was made (not part of its row)."""

    node_id: str
    pid: int
    cpu_threads: int
    seconds: float


@dataclass
class SweepResult:
    """The rows of the finished runs, in the sweep's run order, and their aggregate.

    Attributes:
        rows: ``{"seed", "overrides", "summary"}`` per finished run, or
            ``{"seed", "overrides", "error"}`` for a run that failed.
        aggregate: `aggregate_rows(rows, spec.metrics)`.
        info: where each row's run was made (same order as `rows`; None if Ray lost it).
        total: how many runs the sweep holds.
        interrupted: Ctrl-C stopped the sweep; `rows` holds the runs finished by then.
        interruption: the KeyboardInterrupt that stopped it (re-raise it once the rows are
            saved, so that the caller exits as for that signal).
        workers: how many runs were in flight at most.
        cpu_threads: Taichi's threads per run.
        wall_s: the sweep's wall time [s] (without starting Ray).
    """

    rows: list[dict]
    aggregate: list[dict]
    info: list[RunInfo | None]
    total: int
    interrupted: bool = False
    workers: int = 0
    cpu_threads: int = 0
    wall_s: float = 0.0
    interruption: KeyboardInterrupt | None = None

    def to_dict(self) -> dict:
        """The `tvflow sweep --json` document: ``{"rows": [...], "aggregate": [...]}``."""
        return {"rows": self.rows, "aggregate": self.aggregate}


# ------------------------------------------------------------------ one run
def run_one(
    base: BaseScenario,
    overrides: dict,
    seed: int,
    *,
    arch: str = "cpu",
    mode: str | None = None,
) -> dict:
    """One run's row: the scenario document with `overrides`, run with `seed`.

    The summary is what `tvflow simulate --seed SEED --json` writes for the same document.
    Any exception (a bad override value, a fault in the run) gives an error row instead.
    """
    from tvflow.engine import scenario_from_dict, simulate_scenario

    row: dict = {"seed": int(seed), "overrides": dict(overrides)}
    try:
        scenario = scenario_from_dict(
            apply_overrides(base.document, overrides), source=base.source, name=base.name
        )
        result = simulate_scenario(scenario, seed=seed, arch=arch, mode=mode)
        row["summary"] = result.to_dict()
    except Exception as exc:
        row["error"] = f"{type(exc).__name__}: {exc}"
    return row


class SweepWorker:
    """One long-lived worker process (a Ray actor): Taichi starts once, runs follow.

    Args:
        arch: Taichi arch.
        cpu_threads: Taichi's CPU threads in this process.
        cache_dir: the step-map cache folder to share (`TVFLOW_CACHE_DIR`); None = the
            worker's default.
    """

    def __init__(self, arch: str, cpu_threads: int, cache_dir: str | None) -> None:
        from tvflow.kernels import init

        if cache_dir is not None:
            os.environ["TVFLOW_CACHE_DIR"] = cache_dir
        self.arch = arch
        self.error: str | None = None
        self.cpu_threads = 0
        try:
            self.cpu_threads = init(arch, cpu_threads=cpu_threads).cpu_threads
        except Exception as exc:
            self.error = f"{type(exc).__name__}: {exc}"

    def run(self, base: BaseScenario, overrides: dict, seed: int, mode: str | None):
        """(row, RunInfo) of one run."""
        import ray

        t0 = time.perf_counter()
        if self.error is not None:
            row = {"seed": int(seed), "overrides": dict(overrides), "error": self.error}
        else:
            row = run_one(base, overrides, seed, arch=self.arch, mode=mode)
        node = ray.get_runtime_context().get_node_id()
        return row, RunInfo(node, os.getpid(), self.cpu_threads, time.perf_counter() - t0)

    def close(self) -> None:
        """Finalise Taichi so that its compiled kernels reach the offline cache."""
        close_worker_runtime()


def close_worker_runtime() -> None:
    """Drop this process's flow models and finalise Taichi (see `tvflow.kernels.shutdown`)."""
    from tvflow.engine import clear_flow_models
    from tvflow.kernels import shutdown

    clear_flow_models()
    shutdown()


# ------------------------------------------------------------------ Ray
@dataclass(frozen=True)
class RaySession:
    """The Ray this process talks to: its CPUs, and whether we started it."""

    cpus: int
    started: bool
    address: str | None


def check_reachable(address: str, *, timeout_s: float = 5.0) -> None:
    """Fail fast where nothing listens at a "HOST:PORT" or "ray://HOST:PORT" address.

    (Ray itself keeps retrying a dead address for minutes.) "auto" and other forms are
    left to Ray.
    """
    hostport = address.removeprefix("ray://")
    host, sep, port = hostport.rpartition(":")
    if not sep or not port.isdigit() or not host:
        return
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=timeout_s).close()
    except OSError as exc:
        raise ConnectionError(
            f"cannot connect to Ray at {address!r}: {exc} (start one with `ray start --head`)"
        ) from None


@contextlib.contextmanager
def _keep_signal_handlers() -> Iterator[None]:
    """Restore this process's SIGTERM and SIGHUP handlers after `ray.init` replaced them.

    Ray's driver installs a handler that ends the process at once; the command line's own
    handler turns the signal into an interruption that keeps the finished rows.
    """
    names = ("SIGTERM", "SIGHUP")
    saved = {}
    if threading.current_thread() is threading.main_thread():
        for name in names:
            signum = getattr(signal, name, None)
            if signum is not None:
                handler = signal.getsignal(signum)
                if handler is not None:
                    saved[signum] = handler
    try:
        yield
    finally:
        for signum, handler in saved.items():
            signal.signal(signum, handler)


@contextlib.contextmanager
def ray_session(*, address: str | None = None, workers: int | None = None) -> Iterator[RaySession]:
    """Connect to Ray at `address`, or start a quiet local one with `workers` CPUs.

    A Ray already initialised in this process (a test's, or the caller's) is used as it is
    and left running. A local Ray has no dashboard, no usage statistics and no worker logs
    on the console; it is shut down on exit.
    """
    if workers is not None:
        count("workers", workers, lo=1)
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    import ray

    if ray.is_initialized():
        yield RaySession(int(ray.cluster_resources().get("CPU", 1)), False, address)
        return
    quiet: dict[str, Any] = {
        "include_dashboard": False,
        "logging_level": logging.WARNING,
        "log_to_driver": False,
        "configure_logging": True,
    }
    with _keep_signal_handlers():
        if address is not None:
            check_reachable(address)
            try:
                ray.init(address=address, **quiet)
            except (ConnectionError, RuntimeError, ValueError) as exc:
                raise ConnectionError(f"cannot connect to Ray at {address!r}: {exc}") from None
        else:
            ray.init(num_cpus=workers or (os.cpu_count() or 1), **quiet)
    try:
        yield RaySession(int(ray.cluster_resources().get("CPU", 1)), True, address)
    finally:
        ray.shutdown()


def task_threads(
    session: RaySession, address: str | None, cpu_threads: int | None, *, concurrent: int
) -> tuple[int, int]:
    """(cpu_threads, task_cpus): Taichi's CPU threads per task and the Ray CPUs each task
    reserves. On a Ray started here for this machine, the cores are shared among the
    `concurrent` tasks and each reserves 1 CPU; on a cluster a task runs 1 thread unless
    told, and reserves as many CPUs as threads (at most the cluster's)."""
    local = session.started and address is None
    if cpu_threads is None:
        cpu_threads = max(1, (os.cpu_count() or 1) // concurrent) if local else 1
    cpu_threads = count("cpu_threads", cpu_threads, lo=1)
    return cpu_threads, 1 if local else min(cpu_threads, session.cpus)


def run_sweep(
    spec: SweepSpec,
    *,
    address: str | None = None,
    workers: int | None = None,
    cpu_threads: int | None = None,
    arch: str = "cpu",
    mode: str | None = None,
    on_progress: Callable[[SweepProgress], None] | None = None,
    progress_every_s: float = 1.0,
) -> SweepResult:
    """Run every run of `spec` on a pool of Ray worker actors and collect its rows.

    Args:
        spec: the validated sweep.
        address: a Ray cluster's address ("auto", "HOST:6379", "ray://HOST:10001");
            None = a local Ray with `workers` CPUs (or the Ray already running here).
        workers: worker processes, i.e. runs in flight at most; None = one per Ray CPU
            (one per `cpu_threads` CPUs on a cluster).
        cpu_threads: Taichi's CPU threads per worker; None = this machine's cores divided by
            `workers` on a local Ray, 1 on a cluster, where each worker reserves as many
            Ray CPUs.
        arch: Taichi arch ("cpu" or "cuda").
        mode: overrides every run's [model] mode.
        on_progress: called after each finished run, and every `progress_every_s` while
            waiting; it may raise KeyboardInterrupt to stop the sweep.

    A failed run is an error row and never stops the sweep. Ctrl-C (KeyboardInterrupt)
    cancels the runs in flight and returns the finished rows with `interrupted=True`.
    """
    import ray

    runs = spec.runs()
    with ray_session(address=address, workers=workers) as session:
        cpu_threads, task_cpus = task_threads(
            session, address, cpu_threads, concurrent=workers or session.cpus
        )
        worker_count = min(len(runs), workers or max(1, session.cpus // task_cpus))
        actor_cls = ray.remote(SweepWorker).options(
            num_cpus=task_cpus, max_restarts=0, scheduling_strategy="SPREAD"
        )
        cache_dir = os.environ.get("TVFLOW_CACHE_DIR")
        pool = _Pool(
            runs,
            base=ray.put(spec.base),
            mode=mode,
            new_worker=lambda: actor_cls.remote(arch, cpu_threads, cache_dir),
            worker_count=worker_count,
        )
        interruption: KeyboardInterrupt | None = None
        try:
            pool.submit()
            while pool.pending:
                pool.collect(progress_every_s)
                pool.submit()
                if on_progress is not None:
                    on_progress(pool.progress())
        except KeyboardInterrupt as exc:  # Ctrl-C, or SIGTERM/SIGHUP raised the same way
            interruption = exc
        wall = time.perf_counter() - pool.t0
        pool.close(graceful=interruption is None)

    order = sorted(pool.done)
    rows = [pool.done[i][0] for i in order]
    return SweepResult(
        rows=rows,
        aggregate=aggregate_rows(rows, spec.metrics),
        info=[pool.done[i][1] for i in order],
        total=len(runs),
        interrupted=interruption is not None,
        interruption=interruption,
        workers=worker_count,
        cpu_threads=cpu_threads,
        wall_s=wall,
    )


class _Pool:
    """The sweep's Ray worker actors and its runs: queued, in flight, done."""

    def __init__(self, runs, *, base, mode, new_worker, worker_count: int) -> None:
        self.runs = runs
        self.base, self.mode, self.new_worker = base, mode, new_worker
        self.done: dict[int, tuple[dict, RunInfo | None]] = {}
        self.pending: dict = {}  # ref -> (run index, worker)
        self.idle = [new_worker() for _ in range(worker_count)]
        self.queue = list(enumerate(runs))
        self.errors = 0
        self.t0 = time.perf_counter()

    def submit(self) -> None:
        """Hand queued runs to idle workers."""
        while self.queue and self.idle:
            i, run = self.queue.pop(0)
            worker = self.idle.pop()
            ref = worker.run.remote(self.base, run.overrides, run.seed, self.mode)
            self.pending[ref] = (i, worker)

    def collect(self, timeout_s: float) -> None:
        """Take a finished run's row, waiting at most `timeout_s` [s]; a failed call is
        an error row, and a dead worker is replaced."""
        import ray
        from ray.exceptions import RayActorError

        ready, _ = ray.wait(list(self.pending), num_returns=1, timeout=timeout_s)
        for ref in ready:
            i, worker = self.pending.pop(ref)
            try:
                row, info = ray.get(ref)
                self.idle.append(worker)
            except Exception as exc:  # the worker died, or Ray failed the call
                run = self.runs[i]
                row = {"seed": run.seed, "overrides": dict(run.overrides)}
                row["error"] = f"{type(exc).__name__}: {exc}"
                info = None
                if isinstance(exc, RayActorError):
                    ray.kill(worker)
                    self.idle.append(self.new_worker())
                else:
                    self.idle.append(worker)
            self.errors += "error" in row
            self.done[i] = (row, info)

    def progress(self) -> SweepProgress:
        """Where the sweep is, with an ETA from the mean time per finished run."""
        elapsed = time.perf_counter() - self.t0
        n = len(self.done)
        eta = elapsed / n * (len(self.runs) - n) if n else None
        return SweepProgress(n, len(self.pending), len(self.queue), self.errors, elapsed, eta)

    def close(self, *, graceful: bool) -> None:
        """End every worker; `graceful` lets idle ones close their runtime first."""
        import ray

        busy = [w for _, w in self.pending.values()]
        if graceful:
            with contextlib.suppress(Exception):
                ray.get([w.close.remote() for w in self.idle], timeout=60)
        for w in self.idle + busy:
            with contextlib.suppress(Exception):
                ray.kill(w)
