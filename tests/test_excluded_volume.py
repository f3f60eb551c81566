"""Excluded volume: hard-sphere beads in both simulated plants.

References are independent of the Taichi kernel and of the chunking: scipy's pdist for
the contact distances, the analytic projection of two overlapping spheres, a plain numpy
scan-by-scan reference (one scan, then the two-sphere projection) for a head-on push, on
the table and on quadrature, and a bead pushed head-on into one stuck to the glass (it
must end exactly touching it, on the line of centres).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.distance import pdist, squareform
from tvflow.engine import (
    PlantParams,
    ScenarioError,
    SimulatedSample,
    flow_model,
    load_scenario,
)
from tvflow.kernels import (
    ContactRule,
    FlowParams,
    PinnedFlow,
    advance_with_contacts,
    resolve_contacts,
)

FLOW = FlowParams(velocity_factor=9.0)


@pytest.fixture(scope="module")
def model():
    return flow_model(FLOW, mode="table")


def _contact_ratio(pos, radii):
    """Smallest r_ij / (R_i + R_j) over all pairs."""
    sums = radii[:, None] + radii[None, :]
    d = squareform(pdist(pos)) / sums
    np.fill_diagonal(d, np.inf)
    return float(d.min())


def test_a_dense_polydisperse_heap_is_resolved_within_the_tolerance():
    rng = np.random.default_rng(0)
    radii = np.clip(rng.normal(1.5, 0.2, 400), 0.75, 2.25)
    pos = rng.uniform(-35, 35, (400, 2))  # ~ 58 % area fraction: overlaps everywhere
    assert _contact_ratio(pos, radii) < 0.1
    out = resolve_contacts(pos, ContactRule(radii))
    assert _contact_ratio(out, radii) >= 0.99
    # Deterministic: the same input gives the same output, bit for bit.
    np.testing.assert_array_equal(resolve_contacts(pos, ContactRule(radii)), out)


def test_two_overlapping_spheres_split_symmetrically_along_their_line():
    radii = np.array([1.5, 1.0])
    pos = np.array([[0.0, 0.0], [1.2, 0.9]])  # 1.5 apart, contact at 2.5
    out = resolve_contacts(pos, ContactRule(radii))
    u = (pos[1] - pos[0]) / 1.5
    # Equal mobilities: each moves half the overlap (0.5 µm) along the line of centres.
    np.testing.assert_allclose(out[0], pos[0] - 0.5 * u, atol=1e-12)
    np.testing.assert_allclose(out[1], pos[1] + 0.5 * u, atol=1e-12)
    np.testing.assert_allclose(out.mean(axis=0), pos.mean(axis=0), atol=1e-12)


@pytest.mark.parametrize("mode", ["table", "exact"])
def test_a_head_on_push_matches_a_scan_by_scan_reference(mode):
    # The bead on the path moves faster towards -x than the one 3.6 µm behind it: it
    # catches up and pushes it (points would come within 2.7 µm).
    model = flow_model(FLOW, mode=mode)
    start = np.array([[0.0, 0.0], [-3.6, 0.05]])
    path = np.array([0.0, 0.0, 0.0])
    rule = ContactRule(np.full(2, 1.5))
    n = 250
    end, frames = advance_with_contacts(model, start, path, n, rule, record_every=10)
    free = model.trajectories(start, path[None], scan_count=n)[0]
    assert np.linalg.norm(free[0] - free[1]) < 2.8
    np.testing.assert_allclose(end, _two_spheres_scan_by_scan(model, start, path, n), atol=2e-3)
    gaps = [np.linalg.norm(frames[0, k] - frames[1, k]) for k in range(frames.shape[1])]
    assert min(gaps) >= 2.97


def _two_spheres_scan_by_scan(model, start, path, n):
    """Two 3 µm beads after n scans, one scan at a time, each followed by the analytic
    projection of the pair."""
    ref = start.copy()
    for _ in range(n):
        ref = model.trajectories(ref, path[None], scan_count=1)[0]
        d = ref[0] - ref[1]
        r = np.linalg.norm(d)
        if r < 3.0:
            ref[0] += 0.5 * (3.0 - r) * d / r
            ref[1] -= 0.5 * (3.0 - r) * d / r
    return ref


def test_a_collision_from_afar_runs_as_points_until_the_beads_meet(model):
    # 8 µm apart on the path's axis, the front bead runs into the one behind after ~800
    # scans (points would come within 2.1 µm).
    start = np.array([[0.0, 0.0], [-8.0, 0.05]])
    path = np.array([0.0, 0.0, 0.0])
    n = 1500
    free = model.trajectories(start, path[None], scan_count=n, record_every=10)[1][0]
    d = np.linalg.norm(free[0] - free[1], axis=1)
    assert d.min() < 2.2
    end, frames = advance_with_contacts(
        model, start, path, n, ContactRule(np.full(2, 1.5)), record_every=10
    )
    assert frames.shape == (2, n // 10 + 1, 2)
    apart = int(np.argmax(d < 3.0))  # the first frame at which points overlap
    np.testing.assert_array_equal(frames[:, : apart - 5], free[:, : apart - 5])
    assert _frame_ratios(frames, np.full(2, 1.5)).min() >= 0.99
    np.testing.assert_allclose(end, _two_spheres_scan_by_scan(model, start, path, n), atol=2e-3)


def _frame_ratios(frames, radii):
    """`_contact_ratio` of every frame of (N, K, 2)."""
    return np.array([_contact_ratio(frames[:, k], radii) for k in range(frames.shape[1])])


def test_a_bead_pushed_head_on_into_a_stuck_one_ends_exactly_touching(model):
    # On the path's axis the flow is along x: the bead at 0 runs towards -x, into the
    # stuck bead 3.6 µm away; points would pass it.
    start = np.array([[-3.6, 0.0], [0.0, 0.0]])
    path = np.array([0.0, 0.0, 0.0])
    n = 1500
    free = model.trajectories(start, path[None], scan_count=n)[0]
    assert free[1, 0] < -3.6 - 1.0  # the point bead runs past the stuck one
    flow = PinnedFlow(model, [0])
    rule = ContactRule(np.full(2, 1.5), fixed=(0,))
    end, frames = advance_with_contacts(flow, start, path, n, rule, record_every=50)
    np.testing.assert_array_equal(end[0], start[0])
    np.testing.assert_allclose(end[1], [-3.6 + 3.0, 0.0], atol=3e-3)  # touching, on the line
    assert np.linalg.norm(end[1] - end[0]) >= 3.0 * (1 - rule.tolerance)
    assert _frame_ratios(frames, rule.radii).min() >= 0.99


@pytest.mark.parametrize("sd", [0.0, 0.2])
def test_touching_beads_over_the_path_stay_apart_in_every_frame(model, sd):
    rng = np.random.default_rng(3)
    start = _grid(8, 3.0)  # 64 beads in contact
    radii = np.clip(rng.normal(1.5, sd, len(start)), 0.75, 2.25) if sd else np.full(64, 1.5)
    rule = ContactRule(radii)
    path = np.array([1.0, -0.5, 0.7])
    end, frames = advance_with_contacts(model, start, path, 1200, rule, record_every=40)
    assert frames.shape == (64, 31, 2)
    np.testing.assert_array_equal(frames[:, -1], end)
    assert _frame_ratios(frames, radii).min() >= 0.99
    assert np.linalg.norm(end - frames[:, 0], axis=1).max() > 3.0  # the flow pushed them
    again = advance_with_contacts(model, start, path, 1200, rule, record_every=40)
    np.testing.assert_array_equal(again[1], frames)  # deterministic


def test_a_heap_denser_than_the_first_neighbour_list_is_resolved():
    rng = np.random.default_rng(5)
    pos = rng.uniform(-1.0, 1.0, (90, 2))  # every bead within reach of every other
    radii = np.full(90, 1.0)
    assert _contact_ratio(resolve_contacts(pos, ContactRule(radii)), radii) >= 0.99


def _grid(n, spacing):
    k = (np.arange(n) - (n - 1) / 2) * spacing
    return np.stack(np.meshgrid(k, k), axis=-1).reshape(-1, 2)


@pytest.mark.parametrize("diffusion", [0.0, 0.05])
def test_the_engine_plant_keeps_beads_apart_in_every_sampled_frame(model, diffusion):
    start = _grid(5, 3.4) + np.array([1.0, 0.5])  # 25 beads, 0.4 µm gaps, over the path
    path = np.array([0.0, 0.0, 0.4])
    runs = []
    for _ in range(2):
        s = SimulatedSample(
            model, start, period=0.2, rng=4, params=PlantParams(diffusion=diffusion)
        )
        out = s.advance(path, scan_count=400, duration=0.2)
        runs.append(out.trajectory)
        for k in range(out.trajectory.shape[1]):
            assert pdist(out.trajectory[:, k]).min() >= 2.97, k
        assert out.min_pair_distance >= 2.97
    np.testing.assert_array_equal(runs[0], runs[1])  # deterministic under a seed
    points = SimulatedSample(
        model,
        start,
        period=0.2,
        rng=4,
        params=PlantParams(diffusion=diffusion, excluded_volume=False),
    )
    assert points.advance(path, scan_count=400, duration=0.2).min_pair_distance < 2.5


def test_the_simulated_microscope_keeps_beads_apart():
    from tvflow.hardware import ScanProgram, SimCameraSettings, SimMicroscope

    start = np.array([[0.0, 0.0], [-3.6, 0.05], [8.0, 8.0]])
    prog = ScanProgram((0.0, 0.0), 0.0, duration=2.0)  # v = 1: 3.6 µm closed in ~1.8 s
    kw = {"diffusion": 0.0, "seed": 0, "camera": SimCameraSettings(shape=(64, 64))}
    hard = SimMicroscope(start, **kw)
    soft = SimMicroscope(start, excluded_volume=False, **kw)
    for scope in (hard, soft):
        scope.scanner.apply(prog)
        scope.clock.sleep(2.1)
    assert pdist(hard.positions).min() >= 2.97
    assert pdist(soft.positions).min() < 2.5
    poly = SimMicroscope(start, radius_sd=0.2, **kw)
    assert poly.sample.radii is not None and np.ptp(poly.sample.radii) > 0


def test_scenario_keys_for_bead_size_and_excluded_volume(tmp_path):
    base = """
[particles]
positions = [[0.0, 0.0], [10.0, 0.0]]
{extra}
[targets]
positions = [[0.0, 5.0], [10.0, 5.0]]
[run]
{run}
"""
    f = tmp_path / "s.toml"
    f.write_text(base.format(extra="radius = 2.0\nradius_sd = 0.1", run="excluded_volume = false"))
    sc = load_scenario(f)
    assert sc.plant.radius == 2.0 and sc.plant.radius_sd == 0.1
    assert sc.plant.excluded_volume is False
    f.write_text(base.format(extra="", run=""))
    sc = load_scenario(f)
    assert sc.plant.excluded_volume is True and sc.plant.radius == 1.5
    for extra, run, word in (
        ("radius = 0.0", "", "particles.radius"),
        ("radius = -1.0", "", "particles.radius"),
        ("", "excluded_volume = 1", "run.excluded_volume"),
    ):
        f.write_text(base.format(extra=extra, run=run))
        with pytest.raises(ScenarioError, match=word):
            load_scenario(f)
