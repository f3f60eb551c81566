"""Full scan-by-scan trajectories against a numpy float64 reference loop."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from conftest import OTHER, PAPER, cuda_or_skip
from flow_reference import trajectories_reference
from tvflow.kernels import FlowModel

PATHS = np.array(
    [
        [0.0, 0.0, 0.0],
        [5.0, -3.0, 0.7],
        [-12.0, 20.0, 2.9],
        [30.0, 10.0, -1.9],
    ]
)
PARTICLES = np.array(
    [
        [0.0, 0.0],  # starts on the first path, at the spot centre
        [7.5, 0.2],  # near the first path's end
        [-3.0, 4.0],
        [12.0, -9.0],
        [-25.0, 18.0],
        [45.0, 40.0],
    ]
)
SCANS = 3340

_REF: dict = {}


def reference(params):
    if params not in _REF:
        _REF[params] = trajectories_reference(params, PARTICLES, PATHS, SCANS)
    return _REF[params]


CASES = [
    pytest.param(mode, prec, v, id=f"{mode}-{prec}-v{v:g}")
    for mode in ("exact", "table")
    for prec in ("f64", "f32")
    for v in (1.0, 4.0, 9.0)
]


@pytest.mark.parametrize(("mode", "precision", "v"), CASES)
def test_trajectories_match_scan_by_scan_reference(mode, precision, v):
    params = dataclasses.replace(PAPER, velocity_factor=v)
    got = FlowModel(params, mode=mode, precision=precision).trajectories(
        PARTICLES, PATHS, scan_count=SCANS
    )
    ref = reference(params)
    moved = np.linalg.norm(ref - PARTICLES[None], axis=-1)
    assert moved.max() > 5.0  # the cases include real motion, not only the far field
    bar = 1e-6 if (mode, precision) == ("exact", "f64") else 5e-3
    err = np.linalg.norm(got - ref, axis=-1)
    assert err.max() < bar, f"worst error {err.max():.3g} µm"


@pytest.mark.parametrize("mode", ["exact", "table"])
def test_other_parameter_set(mode):
    got = FlowModel(OTHER, mode=mode).trajectories(PARTICLES, PATHS, scan_count=1500)
    ref = trajectories_reference(OTHER, PARTICLES, PATHS, 1500)
    bar = 1e-6 if mode == "exact" else 5e-3
    assert np.abs(got - ref).max() < bar


@pytest.mark.parametrize("mode", ["exact", "table"])
def test_equivariance(mode):
    """Rotating and translating path and particles together moves the result alike."""
    model = FlowModel(dataclasses.replace(PAPER, velocity_factor=4.0), mode=mode)
    base = model.trajectories(PARTICLES, PATHS, scan_count=500)
    psi, shift = 1.1, np.array([17.0, -42.0])
    R = np.array([[math.cos(psi), -math.sin(psi)], [math.sin(psi), math.cos(psi)]])
    moved_paths = PATHS.copy()
    moved_paths[:, :2] = PATHS[:, :2] @ R.T + shift
    moved_paths[:, 2] += psi
    got = model.trajectories(PARTICLES @ R.T + shift, moved_paths, scan_count=500)
    np.testing.assert_allclose(got, base @ R.T + shift, atol=1e-8)


@pytest.mark.parametrize("mode", ["exact", "table"])
def test_record_every_gives_intermediate_positions(mode):
    model = FlowModel(dataclasses.replace(PAPER, velocity_factor=9.0), mode=mode)
    final, hist = model.trajectories(PARTICLES, PATHS[:2], scan_count=300, record_every=100)
    assert hist.shape == (2, len(PARTICLES), 4, 2)
    np.testing.assert_array_equal(hist[:, :, 0], np.broadcast_to(PARTICLES, (2, 6, 2)))
    np.testing.assert_allclose(hist[:, :, -1], final, atol=0)
    mid = model.trajectories(PARTICLES, PATHS[:2], scan_count=200)
    np.testing.assert_allclose(hist[:, :, 2], mid, atol=1e-12)


def test_empty_inputs_return_empty_arrays():
    model = FlowModel(PAPER, mode="table")
    assert model.trajectories(np.zeros((0, 2)), PATHS, scan_count=5).shape == (4, 0, 2)
    assert model.trajectories(PARTICLES, np.zeros((0, 3)), scan_count=5).shape == (0, 6, 2)
    final, hist = model.trajectories(PARTICLES, np.zeros((0, 3)), scan_count=6, record_every=2)
    assert final.shape == (0, 6, 2) and hist.shape == (0, 6, 4, 2)
    assert model.scan_displacement(np.zeros((0, 2))).shape == (0, 2)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"particles": [[0, np.nan]]}, "particles must be finite"),
        ({"particles": [[0, 1, 2]]}, r"particles must have shape \(M, 2\)"),
        ({"paths": [[0, 0]]}, r"paths must have shape \(M, 3\)"),
        ({"paths": [[0, 0, np.inf]]}, "paths must be finite"),
        ({"scan_count": 0}, "scan_count must be an integer >= 1, got 0"),
        ({"scan_count": -3}, "scan_count must be an integer >= 1, got -3"),
        ({"scan_count": 2.5}, "scan_count must be an integer, got 2.5"),
        ({"record_every": 0}, "record_every must be an integer >= 1, got 0"),
    ],
)
def test_bad_input_names_the_argument(kwargs, match):
    model = FlowModel(PAPER, mode="table")
    args = {"particles": PARTICLES, "paths": PATHS, "scan_count": 10} | kwargs
    with pytest.raises(ValueError, match=match):
        model.trajectories(args.pop("particles"), args.pop("paths"), **args)


def test_bad_model_options():
    from tvflow.kernels import FlowParams

    with pytest.raises(ValueError, match="mode must be one of"):
        FlowModel(PAPER, mode="euler")
    with pytest.raises(ValueError, match="precision must be one of"):
        FlowModel(PAPER, precision="f16")
    with pytest.raises(ValueError, match="arch must be one of 'cpu', 'cuda', got 'tpu'"):
        FlowModel(PAPER, arch="tpu")
    with pytest.raises(ValueError, match="heat_spot_radius must be > 0, got -1"):
        FlowParams(heat_spot_radius=-1)
    with pytest.raises(ValueError, match="scan_frequency must be finite, got nan"):
        FlowParams(scan_frequency=float("nan"))
    with pytest.raises(ValueError, match="amplitude must be one of"):
        FlowParams(amplitude="gauss")
    bad_t = r"t \(the time within the scan, ±t0\) must be in \[-0.00025, 0.00025\] s, got 1"
    with pytest.raises(ValueError, match=bad_t):
        FlowModel(PAPER).velocity([[0, 0]], 1.0)


@pytest.mark.cuda
@pytest.mark.parametrize("mode", ["exact", "table"])
def test_cuda_matches_cpu_reference(mode):
    cuda_or_skip()
    # One process holds one Taichi arch: run the CUDA model in a child process.
    import subprocess
    import sys

    code = (
        "import numpy as np, json, sys\n"
        "from tvflow.kernels import FlowModel, FlowParams\n"
        f"m = FlowModel(FlowParams(velocity_factor=9.0), arch='cuda', mode={mode!r})\n"
        f"r = m.trajectories(np.array({PARTICLES.tolist()}), np.array({PATHS.tolist()}),"
        f" scan_count={SCANS})\n"
        "print(json.dumps(r.tolist()))\n"
    )
    out = (
        subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
        .stdout.strip()
        .splitlines()[-1]
    )
    import json

    got = np.array(json.loads(out))
    ref = reference(dataclasses.replace(PAPER, velocity_factor=9.0))
    assert np.abs(got - ref).max() < (1e-6 if mode == "exact" else 5e-3)
