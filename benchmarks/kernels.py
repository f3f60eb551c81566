"""Kernel benchmark: trajectories, step-map builds and fused decisions.

Prints tables and writes JSON (default `benchmarks/results/kernels-<arch>.json`).
Sections (``--sections``, default all):

* ``kernels``: one decision = C candidates × 9 particles × 3340 scans. Modes exact / table
  / map × f64 / f32, C ∈ {256, 1024, 4096}; the paper's own method (Euler shortcut, 3
  segments, direct quadrature, numpy) in the same run; the step map's load and look-up
  times for up to 10⁶ candidates. Exact mode runs fewer scans and extrapolates linearly
  (said in the table).
* ``builds``: step maps by squaring for (n, v) ∈ {(837, 4.4), (3340, 4), (3340, 9),
  (6700, 9), (10000, 9)}: build time for a new v after the one-off Taichi start and kernel
  compiles (a fresh model per case, so every squaring level is built), the extra time of
  one more dose at the same v, memory, and the largest error against scan by scan
  (`table` mode) in every region: near the path, beyond its ends, the cell orbits around
  (0, ±7 µm) (densely sampled), mid field, far field, outside the box.
* ``decisions``: best-of-batch decisions as the engine reports them (`decision_ms`,
  median), one duration (n = 3340, v = 9), N ∈ {9, 25, 100} particles × C ∈ {10⁴, 10⁵}
  candidates in one batch: the fused kernel against today's path (look-up, then numpy σ)
  in the same run, with the chosen candidates' σ compared.
* ``fused``: the fused-decision bars of issue 18: best-of-batch decision_ms for
  (N, C) ∈ {(9, 10⁵), (25, 10⁵), (100, 10⁴)} as a ratio to the paper's numpy Euler-3 at
  1024 × 9 in the same run, interleaved (bars 0.05, 0.125, 0.125).

    python benchmarks/kernels.py [--arch cpu|cuda] [--json OUT] [--quick] [--sections ...]
"""

from __future__ import annotations

import argparse
import json
import math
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


BUILD_CASES = [(837, 4.4), (3340, 4.0), (3340, 9.0), (6700, 9.0), (10000, 9.0)]
DECISION_PARTICLES = [9, 25, 100]
DECISION_CANDIDATES = [10**4, 10**5]
PERIOD_S = 1.67


def region_points(half_length: float, rng, scale: int = 1) -> dict[str, np.ndarray]:
    """Path-frame test points [µm] per region; `scale` multiplies the counts."""
    l = half_length
    k, band = 2000 * scale, 8000 * scale

    def sym(count):
        return rng.choice([-1.0, 1.0], count)

    return {
        "near the path": np.column_stack([rng.uniform(-l - 2, l + 2, k), rng.uniform(-2, 2, k)]),
        "beyond the ends": np.column_stack(
            [sym(k) * rng.uniform(l, l + 12, k), rng.uniform(-1.5, 1.5, k)]
        ),
        "cell orbits": np.column_stack(
            [rng.uniform(-7, 7, band), sym(band) * rng.uniform(1.5, 13, band)]
        ),
        "mid field": rng.uniform(-30, 30, (k, 2)),
        "far field": rng.uniform(-60, 60, (k, 2)),
        "outside the box": rng.uniform(60, 150, (k // 2, 2)) * rng.choice([-1, 1], (k // 2, 2)),
    }


def run_builds(arch: str, quick: bool) -> list[dict]:
    """Step-map builds by squaring, with their errors against scan by scan."""
    from dataclasses import replace

    from tvflow.kernels import FlowModel, FlowParams, StepMapOptions

    opts = StepMapOptions(disk_cache=False, progress=False)
    base = FlowParams()
    # The one-off costs: Taichi start, per-scan table, kernel compiles (a throwaway build).
    t = time.perf_counter()
    warm = FlowModel(replace(base, velocity_factor=1.0), arch=arch, mode="map", map_options=opts)
    warm.step_map(7)
    warm.trajectories(np.zeros((1, 2)), np.zeros((1, 3)), scan_count=7)
    print(f"# one-off: Taichi start, per-scan table and compiles {time.perf_counter() - t:.2f} s")
    print(
        f"{'n':>6s} {'v':>5s} {'build s':>8s} {'+1 dose ms':>10s} {'MB':>6s} {'grids':>5s}  "
        "max error vs scan by scan [nm] per region"
    )
    rows = []
    cases = BUILD_CASES[:1] + BUILD_CASES[2:3] if quick else BUILD_CASES
    for n, v in cases:
        params = replace(base, velocity_factor=v)
        model = FlowModel(params, arch=arch, mode="map", map_options=opts)  # fresh levels
        t = time.perf_counter()
        m = model.step_map(n)
        build = time.perf_counter() - t
        t = time.perf_counter()
        model.step_map(n + 3)  # another dose at the same v: the levels are kept
        extra = time.perf_counter() - t
        ref = FlowModel(params, arch=arch, mode="table")
        errors = {}
        rng = np.random.default_rng(n)
        for region, q in region_points(base.half_length, rng, 1 if quick else 2).items():
            if quick:
                q = q[: len(q) // 8]
            exact = ref.trajectories(q, np.zeros((1, 3)), scan_count=n)[0]
            got = model.trajectories(q, np.zeros((1, 3)), scan_count=n)[0]
            errors[region] = float(np.linalg.norm(got - exact, axis=1).max() * 1e3)
        row = {
            "scan_count": n,
            "velocity_factor": v,
            "build_s": build,
            "another_dose_ms": extra * 1e3,
            "map_mb": m.nbytes / 1e6,
            "grids": m.info["grids"],
            "nodes": m.info["nodes"],
            "worst_estimate_nm": m.info["worst_estimate_nm"],
            "max_error_nm": errors,
        }
        rows.append(row)
        errs = "  ".join(f"{k} {e:.3f}" for k, e in errors.items())
        print(
            f"{n:6d} {v:5.1f} {build:8.3f} {extra * 1e3:10.1f} {m.nbytes / 1e6:6.1f} "
            f"{m.info['grids']:5d}  {errs}",
            flush=True,
        )
    return rows


class NumpyPath:
    """A map-mode model without its fused kernel: controllers fall back to today's path
    (one look-up per candidate × particle into a (C, N, 2) array, then numpy σ)."""

    def __init__(self, model) -> None:
        self._model = model
        self.params = model.params
        self.mode = model.mode

    def trajectories(self, *args, **kwargs):
        return self._model.trajectories(*args, **kwargs)


def run_decisions(arch: str, quick: bool) -> list[dict]:
    """Best-of-batch decisions (engine's decision_ms): fused kernel against numpy."""
    from tvflow.engine import ControllerParams, ObjectiveParams, make_controller
    from tvflow.kernels import FlowModel, FlowParams, StepMapOptions

    model = FlowModel(
        FlowParams(velocity_factor=9.0),
        arch=arch,
        mode="map",
        map_options=StepMapOptions(disk_cache=False, progress=False),
    )
    model.step_map(model.params.scan_count(PERIOD_S))
    print(
        f"{'N':>4s} {'C':>7s} {'fused ms':>9s} {'numpy ms':>9s} {'speed-up':>8s}  "
        "chosen σ (fused, numpy)"
    )
    rows = []
    repeats = 3 if quick else 7
    for N in DECISION_PARTICLES[:1] if quick else DECISION_PARTICLES:
        rng = np.random.default_rng(N)
        side = math.ceil(math.sqrt(N))
        g = (np.arange(side) - (side - 1) / 2) * 10.0
        targets = np.array([[x, y] for x in g for y in g])[:N]
        positions = targets + rng.normal(0, 6.0, (N, 2))
        for C in DECISION_CANDIDATES[:1] if quick else DECISION_CANDIDATES:
            params = ControllerParams(method="best-of-batch", max_candidates=C, batch=C)
            out = {}
            for name, m in (("fused", model), ("numpy", NumpyPath(model))):
                ctl = make_controller(
                    params, model=m, objective=ObjectiveParams(), period=PERIOD_S, rng=0
                )
                ctl.propose(positions, targets)  # warm-up (compiles, allocations)
                ds = [ctl.propose(positions, targets) for _ in range(repeats)]
                out[name] = (
                    float(np.median([d.decision_ms for d in ds])),
                    [d.predicted_objective for d in ds],
                )
            (f_ms, f_sig), (n_ms, n_sig) = out["fused"], out["numpy"]
            rel = max(abs(a - b) / abs(b) for a, b in zip(f_sig, n_sig, strict=True))
            rows.append(
                {
                    "particles": N,
                    "candidates": C,
                    "scan_count": model.params.scan_count(PERIOD_S),
                    "fused_decision_ms": f_ms,
                    "numpy_decision_ms": n_ms,
                    "chosen_sigma_max_rel_diff": rel,
                    "repeats": repeats,
                }
            )
            print(
                f"{N:4d} {C:7d} {f_ms:9.2f} {n_ms:9.2f} {n_ms / f_ms:8.1f}  "
                f"{f_sig[0]:.6g}, {n_sig[0]:.6g} (max rel diff {rel:.1e})",
                flush=True,
            )
    return rows


FUSED_CASES = [(9, 10**5, 0.05), (25, 10**5, 0.125), (100, 10**4, 0.125)]
"""(particles, candidates, bar): the fused decision's time as a ratio to the paper's numpy
Euler-3 at 1024 candidates × 9 particles, in the same run (issue 18, item 4)."""


def _fused_case(model, N: int, C: int, objective):
    """(rng, positions (N, 2), targets (N, 2), a warmed best-of-batch controller of C
    candidates) of one fused-decision case: N beads 6 µm off a 10 µm grid."""
    from tvflow.engine import ControllerParams, make_controller

    rng = np.random.default_rng(N)
    side = math.ceil(math.sqrt(N))
    g = (np.arange(side) - (side - 1) / 2) * 10.0
    targets = np.array([[x, y] for x in g for y in g])[:N]
    positions = targets + rng.normal(0, 6.0, (N, 2))
    ctl = make_controller(
        ControllerParams(method="best-of-batch", max_candidates=C, batch=C),
        model=model,
        objective=objective,
        period=PERIOD_S,
        rng=0,
    )
    ctl.propose(positions, targets)  # warm-up
    return rng, positions, targets, ctl


def run_fused(arch: str, quick: bool) -> dict:
    """Best-of-batch decisions on the fused kernel (the engine's decision_ms, and the
    kernel alone) as ratios to the paper's numpy method (1024 × 9, 3340 scans), measured
    interleaved so that load changes hit both."""
    from tvflow.engine import ObjectiveParams
    from tvflow.kernels import FlowModel, FlowParams, StepMapOptions

    params = FlowParams(velocity_factor=9.0)
    model = FlowModel(
        params, arch=arch, mode="map", map_options=StepMapOptions(disk_cache=False, progress=False)
    )
    n = params.scan_count(PERIOD_S)
    model.step_map(n)
    o = ObjectiveParams()
    cases = FUSED_CASES[:1] if quick else FUSED_CASES
    rounds = 1 if quick else 3
    paper: list[float] = []
    times: dict[tuple[int, int], dict[str, list[float]]] = {}
    particles, paths = _problem(1024)
    for _ in range(rounds):
        t = time.perf_counter()
        paper_euler_numpy(params, particles, paths, n)
        paper.append(time.perf_counter() - t)
        for N, C, _bar in cases:
            rng, positions, targets, ctl = _fused_case(model, N, C, o)
            got = times.setdefault((N, C), {"decision": [], "kernel": []})
            got["decision"].append(
                min(ctl.propose(positions, targets).decision_ms for _ in range(3))
            )
            cand = np.column_stack([rng.uniform(-60, 60, (C, 2)), rng.uniform(0, 2 * np.pi, C)])
            kernel = []
            for _ in range(3):
                t = time.perf_counter()
                model.score_candidates(
                    positions,
                    cand,
                    scan_counts=n,
                    targets=targets,
                    rms_weight=o.rms_weight,
                    repulsion_weight=o.repulsion_weight,
                    critical_distance=o.critical_distance,
                    well_depth=o.well_depth,
                )
                kernel.append(1e3 * (time.perf_counter() - t))
            got["kernel"].append(min(kernel))
    paper_ms = 1e3 * float(np.median(paper))
    print(f"# paper's numpy Euler-3, 1024 × 9, {n} scans: {paper_ms:.0f} ms (median of {rounds})")
    print(f"{'N':>4s} {'C':>7s} {'decision ms':>11s} {'ratio':>7s} {'bar':>6s} {'kernel ms':>9s}")
    rows = []
    for N, C, bar in cases:
        d = float(np.median(times[(N, C)]["decision"]))
        k = float(np.median(times[(N, C)]["kernel"]))
        rows.append(
            {
                "particles": N,
                "candidates": C,
                "decision_ms": d,
                "kernel_ms": k,
                "ratio": d / paper_ms,
                "kernel_ratio": k / paper_ms,
                "bar": bar,
                "meets_bar": d / paper_ms <= bar,
            }
        )
        print(f"{N:4d} {C:7d} {d:11.1f} {d / paper_ms:7.3f} {bar:6.3f} {k:9.1f}", flush=True)
    _profile_fused(model, cases, n, o, rows)
    return {"paper_ms": paper_ms, "scan_count": n, "rounds": rounds, "rows": rows}


def _profile_fused(model, cases, n: int, objective, rows: list[dict]) -> None:
    """Where each case's decision time goes (`fused_profile`), into rows[i]["profile"]."""
    from dataclasses import asdict

    try:
        from benchmarks.fused_profile import HEADER, profile_case, row_line
    except ImportError:  # run as a script from the repository root
        from fused_profile import HEADER, profile_case, row_line  # type: ignore[no-redef]

    print("# where the time goes [ms]: one score_candidates call on the controller's candidates,")
    print("# with and without the far-field tail (wall, process CPU), outside = decision - score")
    print(HEADER)
    for row, (N, C, _bar) in zip(rows, cases, strict=True):
        _, positions, targets, ctl = _fused_case(model, N, C, objective)
        row["profile"] = profile_case(model, ctl, positions, targets, n, asdict(objective))
        print(row_line(N, C, row["profile"]), flush=True)


def run(arch: str, quick: bool, sections=("kernels", "builds", "decisions", "fused")) -> dict:
    from tvflow.kernels import init

    info = init(arch)
    result = {
        "machine": {
            "platform": platform.platform(),
            "processor": platform.processor() or platform.machine(),
            "cpu_count": os.cpu_count(),
            "python": sys.version.split()[0],
        },
        "arch": info.arch,
        "cpu_threads": info.cpu_threads,
        "load_average_1min": os.getloadavg()[0],
    }
    if "kernels" in sections:
        result.update(run_kernels(arch, quick))
    if "builds" in sections:
        print("# step maps by squaring, after the one-off start (fresh levels per case)")
        result["step_map_builds"] = run_builds(arch, quick)
    if "decisions" in sections:
        print("# best-of-batch decisions, decision_ms as the engine reports it")
        result["decisions"] = run_decisions(arch, quick)
    if "fused" in sections:
        print("# fused decisions as ratios to the paper's numpy method (issue 18, item 4)")
        result["fused"] = run_fused(arch, quick)
    result["load_average_1min_end"] = os.getloadavg()[0]
    return result


def run_kernels(arch: str, quick: bool) -> dict:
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
    ap.add_argument(
        "--sections",
        nargs="+",
        default=["kernels", "builds", "decisions", "fused"],
        choices=["kernels", "builds", "decisions", "fused"],
        help="which parts to run (default all)",
    )
    args = ap.parse_args(argv)
    result = run(args.arch, args.quick, tuple(args.sections))
    out = args.json or Path(__file__).with_name("results") / f"kernels-{args.arch}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2))
    print(f"# wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
