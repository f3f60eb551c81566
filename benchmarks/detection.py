"""Detection in low light: tvflow against trackpy on the same rendered frames.

512 × 512 frames from the simulated camera's renderer (3 µm beads, 0.162 µm pixels,
default optics and noise, background 100 e⁻/px per 10 ms), 20 beads per frame, across
bead signal (1 ms exposure: 100 e⁻/px over 10 e⁻ of background, down to a third;
10 ms: 400, 100 and 30 over 100), spacing (isolated, touching pairs 3.1 and 3.05 µm apart)
and motion blur (each bead swept over 0.5–2 µm during the exposure). Per case: recall,
RMSE against the truth [nm], false positives and the median ms per frame, and the ratios
tvflow / trackpy. trackpy: `locate(diameter=21, separation=15, preprocess=True,
topn=<count>)`.

Bars (issue 19, low light): from 100 e⁻/px at 1 ms down to a third, on touching pairs and
blurred beads, recall ≥ 0.99, RMSE ≤ 1.5 × trackpy's, time ≤ 0.25 × trackpy's.

    python benchmarks/detection.py [--frames 10] [--json benchmarks/results/detection.json]

Timings depend on the machine and its load (recorded with the results).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "tests"))

from lowlight_frames import Case, compare  # noqa: E402 - lives with the tests

SHAPE = (512, 512)
BEADS = 20


def cases() -> list[tuple[Case, bool]]:
    """(case, in the bar) for every row of the table."""
    out = []
    for signal in (100.0, 200.0 / 3, 100.0 / 3):
        for pair, blur in ((0.0, 0.0), (3.1, 0.0), (3.05, 0.0), (0.0, 0.5), (0.0, 1.5)):
            out.append((Case(signal, pair=pair, blur=blur, beads=BEADS, shape=SHAPE), True))
    out.append((Case(100.0 / 3, pair=3.1, blur=1.0, beads=BEADS, shape=SHAPE), True))
    out.append((Case(100.0 / 3, blur=2.0, beads=BEADS, shape=SHAPE), False))
    for signal in (400.0, 100.0, 30.0):
        out.append((Case(signal, exposure=0.01, beads=BEADS, shape=SHAPE), False))
    out.append((Case(400.0, exposure=0.01, pair=3.1, beads=BEADS, shape=SHAPE), False))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=10, help="frames per case")
    ap.add_argument("--json", type=Path, default=HERE / "results" / "detection.json")
    args = ap.parse_args(argv)
    rows = []
    head = f"{'case':<28}{'tvflow rmse/recall/ms':>26}{'trackpy rmse/recall/ms':>28}  ratios"
    print(f"load {os.getloadavg()}\n{head}")
    for case, bar in cases():
        r = compare(case, args.frames, seed=0)
        tv, tp = r["tvflow"], r["trackpy"]
        rmse_ratio = tv["rmse_nm"] / tp["rmse_nm"] if tv["rmse_nm"] and tp["rmse_nm"] else None
        time_ratio = tv["ms_per_frame"] / tp["ms_per_frame"]
        ok = (
            tv["recall"] >= 0.99
            and rmse_ratio is not None
            and rmse_ratio <= 1.5
            and time_ratio <= 0.25
        )
        rows.append(
            {
                "case": case.name,
                "signal_e_per_px": case.signal,
                "exposure_s": case.exposure,
                "pair_um": case.pair,
                "blur_um": case.blur,
                "in_bar": bar,
                "tvflow": tv,
                "trackpy": tp,
                "rmse_ratio": rmse_ratio,
                "time_ratio": time_ratio,
                "meets_bar": ok if bar else None,
            }
        )

        def cell(x):
            e = "none" if x["rmse_nm"] is None else f"{x['rmse_nm']:.1f}nm"
            return f"{e}/{x['recall']:.3f}/{x['ms_per_frame']:.0f}"

        ratio = "-" if rmse_ratio is None else f"{rmse_ratio:.2f}"
        mark = "" if not bar else (" ok" if ok else " MISS")
        print(f"{case.name:<28}{cell(tv):>26}{cell(tp):>28}  {ratio} {time_ratio:.3f}{mark}")
    result = {
        "benchmark": "detection",
        "frames_per_case": args.frames,
        "shape": list(SHAPE),
        "beads_per_frame": BEADS,
        "machine": platform.platform(),
        "cpus": os.cpu_count(),
        "load_after": list(os.getloadavg()),
        "rows": rows,
        "bar_met": all(r["meets_bar"] for r in rows if r["in_bar"]),
    }
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(result, indent=1) + "\n")
    print(f"bar met: {result['bar_met']}; wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
