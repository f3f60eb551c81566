"""Kernel benchmark: one decision = C candidates × 9 particles × 3340 scans.

Prints a table and writes JSON. Cases: modes exact / table / map × f64 / f32, on the
arch given (CPU by default; CUDA with --arch cuda where present), C ∈ {256, 1024, 4096};
the paper's own method (Euler shortcut, 3 segments, direct quadrature, numpy) measured in
the same run; and the step map's build, load and look-up times for up to 10⁶ candidates.

    python benchmarks/kernels.py [--arch cpu|cuda] [--json OUT] [--quick]

Exact mode is slow: it runs fewer scans and extrapolates linearly (said in the table).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

PARTICLES = 9
SCANS = 3340


def _rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _problem(C: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    particles = rng.uniform(-66.6, 66.6, (PARTICLES, 2))
    paths = np.column_stack([rng.uniform(-88.8, 88.8, (C, 2)), rng.uniform(0, 2 * np.pi, C)])
    return particles, paths


def _time(fn, *args, repeats: int = 3, **kwargs):
    """(best wall time [s], result) of `repeats` calls of fn(*args, **kwargs)."""
    best, result = float("inf"), None
    for _ in range(repeats):
        t = time.perf_counter()
        result = fn(*args, **kwargs)
        best = min(best, time.perf_counter() - t)
    return best, result


def paper_euler_numpy(params, particles, paths, scan_count: int, segments: int = 3):
    """The paper's method: n/m scans' worth of ΔX(segment start) per segment, numpy.

    ΔX by direct quadrature of eq. (1)–(2): 64-node Gauss–Legendre over the scan with
    scipy's exp1 (what a careful numpy port of the paper's Python does).
    """
    from scipy.special import exp1

    l, a = params.half_length, params.heat_spot_radius
    x, w = np.polynomial.legendre.leggauss(64)
    tau, wt = l * x, l * w
    A2 = np.cos(np.pi * tau / (2 * l)) ** 4 if params.amplitude == "cos2" else np.ones_like(tau)
    scale = -0.25 * params.displacement_prefactor * params.velocity_factor
    c, s = np.cos(paths[:, 2]), np.sin(paths[:, 2])
    d = particles[None, :, :] - paths[:, None, :2]
    qx = c[:, None] * d[..., 0] + s[:, None] * d[..., 1]
    qy = -s[:, None] * d[..., 0] + c[:, None] * d[..., 1]
    per = scan_count / segments
    for _ in range(segments):
        xi = qx[..., None] - tau
        yy = qy[..., None]
        sq = (xi**2 + yy**2) / a**2
        sq = np.maximum(sq, 1e-300)
        g = (-np.expm1(-sq / 2) / sq) ** 2
        h = exp1(sq / 2) - exp1(sq)
        fr = np.sum(wt * A2 * (g * (xi**2 - yy**2) / a**2 + h), axis=-1)
        fi = np.sum(wt * A2 * (g * 2 * xi * yy / a**2), axis=-1)
        qx = qx + per * scale * fr
        qy = qy + per * scale * fi
    X = paths[:, None, 0] + c[:, None] * qx - s[:, None] * qy
    Y = paths[:, None, 1] + s[:, None] * qx + c[:, None] * qy
    return np.stack([X, Y], axis=-1)


def run(arch: str, quick: bool) -> dict:
    from tvflow.kernels import FlowModel, FlowParams, StepMapOptions, init

    info = init(arch)
    params = FlowParams(velocity_factor=9.0)
    sizes = [256] if quick else [256, 1024, 4096]
    rows = []

    def record(**row):
        rows.append(row)
        extra = f"  ({row['note']})" if row.get("note") else ""
        print(
            f"{row['method']:<28s} {row['precision']:>4s} {row['candidates']:>8d} "
            f"{row['ms_per_decision']:>12.2f} {row['updates_per_s'] / 1e6:>10.1f} "
            f"{row.get('warmup_s', 0.0):>8.2f} {row['peak_rss_mb']:>8.0f}{extra}",
            flush=True,
        )

    print(
        f"# tvflow kernel benchmark: {PARTICLES} particles × {SCANS} scans per candidate, "
        f"v = 9, arch = {info.arch}, CPU threads = {info.cpu_threads}"
    )
    print(
        f"{'method':<28s} {'prec':>4s} {'C':>8s} {'ms/decision':>12s} {'M upd/s':>10s} "
        f"{'warmup s':>8s} {'RSS MB':>8s}"
    )
    reference = {}
    for precision in ("f64", "f32"):
        for mode in ("exact", "table"):
            model = FlowModel(params, arch=arch, precision=precision, mode=mode)
            t = time.perf_counter()
            model.trajectories(*_problem(8), scan_count=2)
            warm = time.perf_counter() - t
            for C in sizes:
                particles, paths = _problem(C)
                scans = SCANS if mode == "table" else (SCANS // 20 if C > 256 else SCANS // 5)
                el, final = _time(
                    model.trajectories,
                    particles,
                    paths,
                    scan_count=scans,
                    repeats=1 if mode == "exact" else 3,
                )
                el_full = el * SCANS / scans
                note = "" if scans == SCANS else f"{scans} scans, extrapolated ×{SCANS / scans:g}"
                record(
                    method=f"{mode} (Taichi)",
                    precision=precision,
                    candidates=C,
                    ms_per_decision=el_full * 1e3,
                    updates_per_s=C * PARTICLES * SCANS / el_full,
                    warmup_s=warm,
                    peak_rss_mb=_rss_mb(),
                    scans_run=scans,
                    note=note,
                )
                warm = 0.0
                if mode == "table" and precision == "f64":
                    reference[C] = final  # table mode runs all SCANS scans
    # The paper's method, for comparison: same problems, numpy.
    for C in sizes:
        particles, paths = _problem(C)
        el, got = _time(paper_euler_numpy, params, particles, paths, SCANS, repeats=1)
        err = float(np.linalg.norm(got - reference[C], axis=-1).max())
        record(
            method="paper: Euler 3 seg (numpy)",
            precision="f64",
            candidates=C,
            ms_per_decision=el * 1e3,
            updates_per_s=C * PARTICLES * SCANS / el,
            peak_rss_mb=_rss_mb(),
            max_error_um=err,
            note=f"max error vs full trajectories {err:.3g} µm",
        )
    # The step map.
    with tempfile.TemporaryDirectory() as cache:
        opts = StepMapOptions(cache_dir=cache, progress=False)
        model = FlowModel(params, arch=arch, mode="map", map_options=opts)
        t = time.perf_counter()
        m = model.step_map(SCANS)
        build = time.perf_counter() - t
        t = time.perf_counter()
        loaded = FlowModel(params, arch=arch, mode="map", map_options=opts).step_map(SCANS)
        load = time.perf_counter() - t
        assert "loaded_s" in loaded.info
        map_info = dict(m.info, build_wall_s=build, load_s=load, nbytes=m.nbytes)
        print(
            f"# step map: built by squaring in {build:.2f} s ({m.info['nodes']} nodes on "
            f"{m.info['grids']} grids, {m.nbytes / 1e6:.1f} MB), "
            f"loaded from disk in {load * 1e3:.0f} ms"
        )
        model.trajectories(*_problem(8), scan_count=SCANS)
        for C in [1024, 10**4] if quick else [256, 1024, 4096, 10**4, 10**5, 10**6]:
            particles, paths = _problem(C)
            el, final = _time(
                model.trajectories,
                particles,
                paths,
                scan_count=SCANS,
                repeats=5 if C <= 10**5 else 2,
            )
            note = ""
            if C in reference:
                err = np.abs(final - reference[C]).max()
                note = f"max diff vs table scan-by-scan {err * 1e3:.3g} nm"
            record(
                method="map (Taichi)",
                precision="f64",
                candidates=C,
                ms_per_decision=el * 1e3,
                updates_per_s=C * PARTICLES * SCANS / el,
                peak_rss_mb=_rss_mb(),
                note=note,
            )
    return {
        "machine": {
            "platform": platform.platform(),
            "processor": platform.processor() or platform.machine(),
            "cpu_count": os.cpu_count(),
            "python": sys.version.split()[0],
        },
        "arch": info.arch,
        "cpu_threads": info.cpu_threads,
        "particles": PARTICLES,
        "scans": SCANS,
        "velocity_factor": 9.0,
        "rows": rows,
        "step_map": map_info,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--arch", default="cpu", choices=["cpu", "cuda"])
    ap.add_argument("--json", type=Path, default=None, help="where to write the results")
    ap.add_argument("--quick", action="store_true", help="small sizes, for a smoke test")
    args = ap.parse_args(argv)
    result = run(args.arch, args.quick)
    out = args.json or Path(__file__).with_name("results") / f"kernels-{args.arch}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2))
    print(f"# wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
