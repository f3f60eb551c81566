"""The step-map disk cache is safe to share between processes: write-then-rename.

A sweep's workers share one cache folder. A reader must never find a half-written map,
and a writer that fails (disk full, killed) must leave nothing at the map's path. Two
workers that build the same map at once each write their own temporary file; see
`tests/test_sweep_ray.py` for two real workers doing so.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from tvflow.kernels import FlowModel, FlowParams, StepMapOptions
from tvflow.kernels import _stepmap_disk as disk

P = dataclasses.replace(FlowParams(), velocity_factor=3.0)
N = 200


def test_a_failed_write_leaves_no_map_and_no_temporary_file(tmp_path, monkeypatch):
    opts = StepMapOptions(progress=False, cache_dir=str(tmp_path))
    maps = FlowModel(P, mode="map", map_options=opts)._maps
    m = maps._build(N)
    real_savez = np.savez
    calls = []

    def savez_then_fail(file, **arrays):
        calls.append(file)
        real_savez(file, **arrays)
        with open(file, "r+b") as f:  # half the bytes, as a killed writer leaves them
            f.truncate(f.seek(0, 2) // 2)
        raise OSError("disk full")

    monkeypatch.setattr(np, "savez", savez_then_fail)
    disk.save_map(maps.path(N), m)  # a failed save only costs a rebuild next time
    assert len(calls) == 1
    assert list(tmp_path.iterdir()) == []  # neither a partial map nor a temporary file
    assert disk.load_map(maps.path(N), N) is None

    monkeypatch.setattr(np, "savez", real_savez)
    disk.save_map(maps.path(N), m)
    [saved] = list(tmp_path.iterdir())
    assert saved.name.startswith("stepmap-") and ".tmp" not in saved.name
    loaded = disk.load_map(maps.path(N), N)
    assert loaded is not None
    np.testing.assert_array_equal(loaded.coefficients, m.coefficients)


def test_two_writers_of_one_map_interleaved(tmp_path, monkeypatch):
    """B writes and renames the whole map while A is between its write and its rename."""
    opts = StepMapOptions(progress=False, cache_dir=str(tmp_path))
    a = FlowModel(P, mode="map", map_options=opts)
    b = FlowModel(P, mode="map", map_options=opts)
    m = a._maps._build(N)
    real_savez = np.savez
    seen: list[list[str]] = []

    def savez_then_other_writer(file, **arrays):
        real_savez(file, **arrays)
        monkeypatch.setattr(np, "savez", real_savez)
        disk.save_map(b._maps.path(N), m)  # the other worker, start to finish
        seen.append(sorted(p.name for p in tmp_path.iterdir()))

    monkeypatch.setattr(np, "savez", savez_then_other_writer)
    disk.save_map(a._maps.path(N), m)
    # While A's file was still temporary, the map's path already held B's whole map.
    [names] = seen
    assert len(names) == 2 and sum(".tmp." in n for n in names) == 1
    [final] = list(tmp_path.iterdir())
    assert ".tmp" not in final.name
    loaded = disk.load_map(a._maps.path(N), N)
    assert loaded is not None
    np.testing.assert_array_equal(loaded.coefficients, m.coefficients)
    np.testing.assert_array_equal(loaded.grids, m.grids)


def test_small_launches_on_one_thread_give_the_parallel_launches_numbers(monkeypatch):
    """Trajectories and Jacobians are the same bit for bit whether a launch runs on one
    CPU thread (small) or on the pool (large): only the loop's scheduling differs."""
    from tvflow.kernels import _stepmap_cache

    model = FlowModel(P, mode="map", map_options=StepMapOptions(progress=False))
    rng = np.random.default_rng(1)
    beads = rng.uniform(-20.0, 20.0, (9, 2))
    paths = np.column_stack([rng.uniform(-10.0, 10.0, (5, 2)), rng.uniform(0.0, 6.3, 5)])
    out = {}
    for lookups in (0, 10**9):  # every launch parallel, then every launch serial
        monkeypatch.setattr(_stepmap_cache, "SERIAL_LOOKUPS", lookups)
        out[lookups] = (
            model.trajectories(beads, paths, scan_count=N),
            model.step_jacobian(beads, paths, scan_count=N),
        )
    for a, b in zip(out[0], out[10**9], strict=True):
        np.testing.assert_array_equal(a, b)
    assert not np.allclose(out[0][0], beads[None])  # the beads did move
