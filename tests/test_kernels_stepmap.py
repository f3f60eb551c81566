"""Mode "map": the tabulated step Φ against the exact scan-by-scan kernel."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from conftest import OTHER, PAPER
from tvflow.kernels import FlowModel, StepMapOptions

N = 3340
ORIGIN = np.zeros((1, 3))
QUIET = StepMapOptions(progress=False)


def _exact(v: float):
    return FlowModel(dataclasses.replace(PAPER, velocity_factor=v), mode="exact")


_MAPS: dict = {}


def _map(v: float) -> FlowModel:
    if v not in _MAPS:
        _MAPS[v] = FlowModel(
            dataclasses.replace(PAPER, velocity_factor=v), mode="map", map_options=QUIET
        )
    return _MAPS[v]


def _regions(rng) -> dict[str, np.ndarray]:
    """Path-frame test points [µm] in every region the issue names."""
    l = PAPER.half_length
    side = rng.choice([-1.0, 1.0], 300)
    return {
        "near the path": np.column_stack(
            [rng.uniform(-l - 2, l + 2, 300), rng.uniform(-2, 2, 300)]
        ),
        "beyond the ends": np.column_stack(
            [rng.choice([-1.0, 1.0], 200) * rng.uniform(l, l + 12, 200), rng.uniform(-1, 1, 200)]
        ),
        "cell orbits": np.column_stack([rng.uniform(-7, 7, 300), side * rng.uniform(1.5, 13, 300)]),
        "mid field": rng.uniform(-30, 30, (300, 2)),
        "far field": rng.uniform(-60, 60, (200, 2)),
        "outside the box": rng.uniform(60, 150, (100, 2)) * rng.choice([-1, 1], (100, 2)),
    }


def _table(v: float):
    return FlowModel(dataclasses.replace(PAPER, velocity_factor=v), mode="table")


@pytest.mark.parametrize(("n", "v"), [(837, 4.4), (3340, 9.0), (2047, 1.0)])
def test_map_within_one_nanometre_of_scan_by_scan(n, v):
    """Squared maps against the scan-by-scan table kernel, in every region; odd n and a
    non-integer v included."""
    rng = np.random.default_rng(n)
    ref_model = _table(v)
    model = _map(v)
    for region, q in _regions(rng).items():
        ref = ref_model.trajectories(q, ORIGIN, scan_count=n)[0]
        got = model.trajectories(q, ORIGIN, scan_count=n)[0]
        err_nm = np.linalg.norm(got - ref, axis=1) * 1e3
        assert err_nm.max() < 1.0, f"{region}: {err_nm.max():.3g} nm at {q[err_nm.argmax()]}"
    # and for rotated, shifted candidate paths in the lab frame
    particles = rng.uniform(-40, 40, (9, 2))
    paths = np.column_stack([rng.uniform(-50, 50, (64, 2)), rng.uniform(0, 2 * np.pi, 64)])
    ref = ref_model.trajectories(particles, paths, scan_count=n)
    got = model.trajectories(particles, paths, scan_count=n)
    assert np.abs(got - ref).max() < 1e-3


def test_map_for_other_parameters():
    """Another path length, spot radius, amplitude profile and frequency (no constant
    of the paper's hides in the layout)."""
    opts = StepMapOptions(progress=False, disk_cache=False)
    model = FlowModel(OTHER, mode="map", map_options=opts)
    ref_model = FlowModel(OTHER, mode="table")
    rng = np.random.default_rng(13)
    l = OTHER.half_length
    q = np.concatenate(
        [
            np.column_stack([rng.uniform(-l - 3, l + 3, 400), rng.uniform(-3, 3, 400)]),
            rng.uniform(-40, 40, (400, 2)),
            rng.uniform(60, 140, (100, 2)),
        ]
    )
    n = 1501
    err = np.linalg.norm(
        model.trajectories(q, ORIGIN, scan_count=n)[0]
        - ref_model.trajectories(q, ORIGIN, scan_count=n)[0],
        axis=1,
    )
    assert err.max() * 1e3 < 1.0, f"{err.max() * 1e3:.3g} nm at {q[err.argmax()]}"


def test_map_follows_the_exact_kernel():
    """The map's reference, the table kernel, is itself the exact quadrature to < 1 nm."""
    rng = np.random.default_rng(11)
    q = np.concatenate([rng.uniform(-20, 20, (200, 2)), rng.uniform(-60, 60, (100, 2))])
    got = _map(9.0).trajectories(q, ORIGIN, scan_count=N)[0]
    ref = _exact(9.0).trajectories(q, ORIGIN, scan_count=N)[0]
    assert np.linalg.norm(got - ref, axis=1).max() * 1e3 < 1.0


def test_y_mirror_is_exact_and_x_mirror_is_not():
    model = _exact(9.0)
    rng = np.random.default_rng(5)
    q = rng.uniform(-20, 20, (200, 2))
    up = model.trajectories(q, ORIGIN, scan_count=N)[0]
    down = model.trajectories(q * [1, -1], ORIGIN, scan_count=N)[0]
    np.testing.assert_allclose(down, up * [1, -1], atol=1e-11)
    left = model.trajectories(q * [-1, 1], ORIGIN, scan_count=N)[0]
    off = np.linalg.norm(left - up * [-1, 1], axis=1).max()
    assert off > 10.0, off  # measured 20–30 µm: the map is not x-symmetric


def test_map_depends_on_n_and_v_separately():
    rng = np.random.default_rng(6)
    q = rng.uniform(-15, 15, (300, 2))
    a = _exact(8.0).trajectories(q, ORIGIN, scan_count=N // 2)[0]
    b = _exact(4.0).trajectories(q, ORIGIN, scan_count=N)[0]
    diff_nm = np.linalg.norm(a - b, axis=1).max() * 1e3
    assert 1.0 < diff_nm < 100.0, diff_nm  # about 6 nm: a table serves only its own (n, v)


def test_outside_the_box_rk4_beats_euler():
    model = _exact(9.0)
    rng = np.random.default_rng(7)
    r = rng.uniform(61, 80, 200)
    phi = rng.uniform(0, 2 * np.pi, 200)
    q = np.column_stack([r * np.cos(phi), r * np.sin(phi)])
    q = q[np.max(np.abs(q), axis=1) > 60.5]
    ref = model.trajectories(q, ORIGIN, scan_count=N)[0]
    moved = np.linalg.norm(ref - q, axis=1)
    assert 0.1 < moved.max() < 1.0  # still up to ~0.4 µm per step out there
    euler = q + N * model.scan_displacement(q)
    assert np.linalg.norm(euler - ref, axis=1).max() * 1e3 > 1.0  # the shortcut: nm off
    got = _map(9.0).trajectories(q, ORIGIN, scan_count=N)[0]
    assert np.linalg.norm(got - ref, axis=1).max() * 1e3 < 0.01


def test_jacobian_matches_finite_differences():
    model = _map(9.0)
    exact = _exact(9.0)
    rng = np.random.default_rng(8)
    q = np.concatenate([rng.uniform(-30, 30, (12, 2)), [[75.0, -20.0], [-5.0, 90.0]]])
    jac = model.step_jacobian(q, ORIGIN, scan_count=N)[0]
    h = 1e-4
    for k in range(2):
        e = np.zeros(2)
        e[k] = h
        fd = (
            exact.trajectories(q + e, ORIGIN, scan_count=N)[0]
            - exact.trajectories(q - e, ORIGIN, scan_count=N)[0]
        ) / (2 * h)
        np.testing.assert_allclose(jac[:, :, k], fd, atol=2e-4)
    # rotated frame: J_lab = R J R^T
    path = np.array([[3.0, -4.0, 0.9]])
    pts = rng.uniform(-20, 20, (5, 2))
    j_lab = model.step_jacobian(pts, path, scan_count=N)[0]
    fd = np.stack(
        [
            (
                exact.trajectories(pts + e, path, scan_count=N)[0]
                - exact.trajectories(pts - e, path, scan_count=N)[0]
            )
            / (2 * h)
            for e in (np.array([h, 0.0]), np.array([0.0, h]))
        ],
        axis=-1,
    )
    np.testing.assert_allclose(j_lab, fd, atol=2e-4)


def test_least_smooth_region_is_beyond_the_path_end():
    model = _map(9.0)
    xs, ys = np.meshgrid(np.linspace(-30, 30, 241), np.linspace(-10, 10, 81))
    q = np.column_stack([xs.ravel(), ys.ravel()])
    jac = model.step_jacobian(q, ORIGIN, scan_count=N)[0]
    norm = np.linalg.norm(jac, ord=2, axis=(1, 2))
    worst = q[norm.argmax()]
    assert 4.0 < norm.max() < 20.0, norm.max()  # measured: about 9 at v = 9
    assert worst[0] > PAPER.half_length * 0.8 and abs(worst[1]) < 3.0, worst


def test_composition_matches_direct_scans():
    model = FlowModel(
        dataclasses.replace(PAPER, velocity_factor=9.0), mode="map", map_options=QUIET
    )
    rng = np.random.default_rng(9)
    q = np.concatenate([rng.uniform(-40, 40, (300, 2)), rng.uniform(-10, 10, (200, 2))])
    exact = _exact(9.0)
    for repeats in (2, 4):
        ref = exact.trajectories(q, ORIGIN, scan_count=repeats * (N // 4))[0]
        got = model.compose(q, ORIGIN, scan_count=N // 4, repeats=repeats)[0]
        assert np.linalg.norm(got - ref, axis=1).max() < 1e-3


def test_disk_cache_round_trip(tmp_path):
    opts = StepMapOptions(progress=False, cache_dir=str(tmp_path))
    p = dataclasses.replace(PAPER, velocity_factor=3.0)
    first = FlowModel(p, mode="map", map_options=opts)
    built = first.step_map(400)
    assert "build_s" in built.info and "loaded_s" not in built.info
    assert len(list(tmp_path.glob("stepmap-*.npz"))) == 1
    second = FlowModel(p, mode="map", map_options=opts)
    loaded = second.step_map(400)
    assert "loaded_s" in loaded.info
    np.testing.assert_array_equal(loaded.coefficients, built.coefficients)
    np.testing.assert_array_equal(loaded.index, built.index)
    q = np.random.default_rng(0).uniform(-30, 30, (50, 2))
    np.testing.assert_array_equal(
        second.trajectories(q, ORIGIN, scan_count=400),
        first.trajectories(q, ORIGIN, scan_count=400),
    )
    # every parameter that changes Φ changes the key, and so does the format version
    key = second._maps.key(400)
    other = FlowModel(dataclasses.replace(p, velocity_factor=3.5), mode="map", map_options=opts)
    assert other._maps.key(400) != key
    assert second._maps.key(401) != key
    for change in (
        {"tolerance_nm": 0.02},
        {"fine_spacing": 0.08},
        {"coarse_spacing": 0.4},
        {"max_refinements": 2},
        {"outer_half_width": 150.0},
    ):
        changed = dataclasses.replace(opts, **change)
        assert FlowModel(p, mode="map", map_options=changed)._maps.key(400) != key, change
    # where only the cache's own settings differ, the key stays
    same = dataclasses.replace(opts, memory_limit_mb=64.0, progress=True)
    assert FlowModel(p, mode="map", map_options=same)._maps.key(400) == key
    for name in ("heat_spot_radius", "scan_length", "peak_temperature_rise"):
        q_ = dataclasses.replace(p, **{name: getattr(p, name) * 1.1})
        assert FlowModel(q_, mode="map", map_options=opts)._maps.key(400) != key, name
    from tvflow.kernels import clear_step_map_cache

    assert clear_step_map_cache(tmp_path) == 1


def test_disk_cache_never_reads_another_format(tmp_path, monkeypatch):
    """A file written by another format version is rebuilt, not read."""
    from tvflow.kernels import _stepmap_disk

    opts = StepMapOptions(progress=False, cache_dir=str(tmp_path))
    p = dataclasses.replace(PAPER, velocity_factor=2.0)
    built = FlowModel(p, mode="map", map_options=opts).step_map(300)
    key_now = FlowModel(p, mode="map", map_options=opts)._maps.key(300)
    monkeypatch.setattr(_stepmap_disk, "FORMAT_VERSION", _stepmap_disk.FORMAT_VERSION + 1)
    assert FlowModel(p, mode="map", map_options=opts)._maps.key(300) != key_now
    # the same file name with a stale format inside is rebuilt
    f = FlowModel(p, mode="map", map_options=opts)._maps.path(300)
    np.savez(
        f,
        coefficients=built.coefficients * 0,
        grids=built.grids,
        index=built.index,
        meta=built.meta,
        info='{"format": 3}',
    )
    again = FlowModel(p, mode="map", map_options=opts).step_map(300)
    assert "build_s" in again.info
    np.testing.assert_allclose(again.coefficients, built.coefficients, rtol=0, atol=1e-15)


def test_memory_cache_is_bounded_by_bytes():
    from tvflow.kernels._stepmap_cache import MapStore

    store = MapStore(limit_bytes=100)
    for i in range(5):
        store.put(("k", i), object(), 40)
        assert store.nbytes <= 100 or len(store) == 1
    assert store.keys() == [("k", 3), ("k", 4)]
    store.get(("k", 3))  # a read makes it the newest
    store.put(("k", 5), object(), 40)
    assert store.keys() == [("k", 3), ("k", 5)]
    # through a model: a bound below one map keeps only the newest entry
    opts = StepMapOptions(progress=False, disk_cache=False, memory_limit_mb=0.5)
    model = FlowModel(dataclasses.replace(PAPER, velocity_factor=2.0), mode="map", map_options=opts)
    model.step_map(48)
    store = model._maps.store
    assert len(store) == 1 and store.nbytes > opts.memory_limit_mb * 2**20
    model.step_map(96)
    assert len(store) == 1


def test_with_velocity_factor_shares_table_and_cache():
    base = _map(9.0)
    other = base.with_velocity_factor(4.4)
    assert other.params.velocity_factor == 4.4 and other.mode == "map"
    assert other._maps.store is base._maps.store
    assert other._maps.constants.table is base._maps.constants.table
    fresh = FlowModel(
        dataclasses.replace(PAPER, velocity_factor=4.4), mode="map", map_options=QUIET
    )
    np.testing.assert_array_equal(
        other.step_map(837).coefficients, fresh.step_map(837).coefficients
    )
    # the original's maps are untouched
    q = np.random.default_rng(3).uniform(-20, 20, (40, 2))
    np.testing.assert_allclose(
        base.trajectories(q, ORIGIN, scan_count=837),
        _table(9.0).trajectories(q, ORIGIN, scan_count=837),
        atol=1e-3,
    )
    assert base.with_velocity_factor(9.0).params == base.params
    with pytest.raises(ValueError, match="velocity_factor must be > 0"):
        base.with_velocity_factor(0.0)
    with pytest.raises(ValueError, match="velocity_factor"):
        base.with_velocity_factor(float("nan"))
    table = _table(9.0).with_velocity_factor(2.0)
    assert table.mode == "table" and table.params.velocity_factor == 2.0


def test_map_mode_contract():
    model = _map(9.0)
    assert model.trajectories(np.zeros((0, 2)), ORIGIN, scan_count=N).shape == (1, 0, 2)
    with pytest.raises(ValueError, match="scan_count must be an integer >= 1"):
        model.trajectories([[0.0, 0.0]], ORIGIN, scan_count=0)
    with pytest.raises(ValueError, match="needs mode='map'"):
        _exact(1.0).step_jacobian([[0.0, 0.0]], ORIGIN, scan_count=N)
    with pytest.raises(ValueError, match="fine_spacing"):
        StepMapOptions(coarse_spacing=0.1, fine_spacing=0.5)
    with pytest.raises(ValueError, match="max_refinements"):
        StepMapOptions(max_refinements=-1)
    with pytest.raises(ValueError, match="memory_limit_mb"):
        StepMapOptions(memory_limit_mb=0)
    # record_every draws the chosen path's trajectories scan by scan
    final, hist = model.trajectories([[5.0, 1.0]], ORIGIN, scan_count=N, record_every=334)
    assert hist.shape == (1, 1, 11, 2)
    assert np.abs(final - model.trajectories([[5.0, 1.0]], ORIGIN, scan_count=N)).max() < 1e-3


@pytest.mark.cuda
def test_cuda_map_and_fused_scores_match_cpu():
    """The squaring build, the fused kernel and the program kernel on CUDA, against the
    CPU's table kernel and the CPU's map."""
    from conftest import cuda_or_skip

    cuda_or_skip()
    import json
    import subprocess
    import sys

    rng = np.random.default_rng(12)
    q = np.concatenate([rng.uniform(-20, 20, (300, 2)), rng.uniform(-80, 80, (100, 2))])
    paths = np.column_stack([rng.uniform(-50, 50, (200, 2)), rng.uniform(0, 6.3, 200)])
    targets = rng.uniform(-20, 20, (9, 2))
    code = (
        "import numpy as np, json\n"
        "from tvflow.kernels import FlowModel, FlowParams, StepMapOptions\n"
        "m = FlowModel(FlowParams(velocity_factor=9.0), arch='cuda', mode='map',\n"
        "              map_options=StepMapOptions(progress=False, disk_cache=False))\n"
        f"q = np.array({q.tolist()})\n"
        f"paths = np.array({paths.tolist()})\n"
        f"t = np.array({targets.tolist()})\n"
        f"r = m.trajectories(q, np.zeros((1, 3)), scan_count={N})[0]\n"
        f"s = m.score_candidates(q[:9], paths, scan_counts={N}, targets=t, rms_weight=0.023,\n"
        "                       repulsion_weight=0.5)\n"
        "x, j = m.program(np.stack([q[:9], q[9:18]]), np.stack([paths[:3], paths[3:6]]),\n"
        f"              scan_counts=[{N}, {N}, {N}])\n"
        "print(json.dumps([r.tolist(), s.sigma.tolist(), x.tolist(), j.tolist()]))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    got, sigma, x, j = json.loads(out.stdout.strip().splitlines()[-1])
    # the program kernel (a pipelined check's joint refinement) runs the same on CUDA
    x_cpu, j_cpu = _map(9.0).program(
        np.stack([q[:9], q[9:18]]), np.stack([paths[:3], paths[3:6]]), scan_counts=[N, N, N]
    )
    np.testing.assert_allclose(x, x_cpu, atol=1e-6)
    np.testing.assert_allclose(j, j_cpu, atol=1e-6)
    ref = _table(9.0).trajectories(q, ORIGIN, scan_count=N)[0]
    assert np.linalg.norm(np.array(got) - ref, axis=1).max() * 1e3 < 1.0
    cpu = _map(9.0).score_candidates(
        q[:9], paths, scan_counts=N, targets=targets, rms_weight=0.023, repulsion_weight=0.5
    )
    np.testing.assert_allclose(sigma, cpu.sigma, rtol=1e-6)
