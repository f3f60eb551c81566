"""Excluded volume: hard-sphere beads in both simulated plants.

References are independent of the Taichi kernel and of the chunking: scipy's pdist for
the contact distances, the analytic projection of two overlapping spheres, and a plain
numpy scan-by-scan reference (one scan, then the two-sphere projection) for a head-on
push.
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
from tvflow.kernels import ContactRule, FlowParams, advance_with_contacts, resolve_contacts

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


def test_a_head_on_push_matches_a_scan_by_scan_reference(model):
    # The bead on the path moves faster towards -x than the one 3.6 µm behind it: it
    # catches up and pushes it (points would come within 2.7 µm).
    start = np.array([[0.0, 0.0], [-3.6, 0.05]])
    path = np.array([0.0, 0.0, 0.0])
    rule = ContactRule(np.full(2, 1.5))
    n = 250
    end, frames = advance_with_contacts(model, start, path, n, rule, record_every=10)
    free = model.trajectories(start, path[None], scan_count=n)[0]
    assert np.linalg.norm(free[0] - free[1]) < 2.8
    ref = start.copy()
    for _ in range(n):
        ref = model.trajectories(ref, path[None], scan_count=1)[0]
        d = ref[0] - ref[1]
        r = np.linalg.norm(d)
        if r < 3.0:
            ref[0] += 0.5 * (3.0 - r) * d / r
            ref[1] -= 0.5 * (3.0 - r) * d / r
    np.testing.assert_allclose(end, ref, atol=2e-3)
    gaps = [np.linalg.norm(frames[0, k] - frames[1, k]) for k in range(frames.shape[1])]
    assert min(gaps) >= 2.97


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
