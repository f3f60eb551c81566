"""`tvflow export RUN.jsonl --tracks tracks.csv`: a recorded run's tracked positions as a
trackpy-style table.

Columns: ``frame`` (the step), ``particle`` (the tracked bead's index), ``x``, ``y`` (camera
px, column and row, pixel centres at integers, as trackpy; empty for a run without a
camera), ``x_um``, ``y_um`` (sample µm), ``fresh`` (1: detected in that frame, 0: a last
known position) and ``frame_index`` (the frame in ``--frames`` RUN.zarr, empty if none).
`trackpy` reads it with ``pandas.read_csv``; ``trackpy.motion.msd(df, mpp, fps)`` works on it
as on `trackpy.link`'s output.
"""

from __future__ import annotations

import argparse
import csv

COLUMNS = ("frame", "particle", "x", "y", "x_um", "y_um", "fresh", "frame_index")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("recording", metavar="RUN.jsonl", help="a recorded run (--record)")
    parser.add_argument(
        "--tracks", required=True, metavar="tracks.csv", help="write the tracks here (CSV)"
    )


def run(args: argparse.Namespace) -> int:
    import numpy as np
    from tvflow.core import output_path
    from tvflow.engine import RecordedRun

    recorded = RecordedRun.read(args.recording)
    out = output_path("--tracks", args.tracks)
    affine = recorded.header.get("pixel_to_sample")
    to_px = None
    if affine is not None:
        m = np.vstack([np.asarray(affine, dtype=np.float64), [0.0, 0.0, 1.0]])
        to_px = np.linalg.inv(m)[:2]
    rows = 0
    with open(out, "w", newline="", encoding="utf-8") as fh:
        writer = csv.writer(fh)
        writer.writerow(COLUMNS)
        for k, line in enumerate(recorded.steps):
            um = recorded.observed[k]
            px = None if to_px is None else um @ to_px[:, :2].T + to_px[:, 2]
            fresh = line.get("fresh")
            index = line.get("frame_index")
            for i, (x_um, y_um) in enumerate(um):
                xy = ("", "") if px is None else (f"{px[i, 0]:.4f}", f"{px[i, 1]:.4f}")
                seen = 1 if fresh is None or fresh[i] else 0
                writer.writerow(
                    (line["step"], i, *xy, f"{x_um:.6f}", f"{y_um:.6f}", seen, _blank(index))
                )
                rows += 1
    print(f"tvflow export: {rows} rows ({recorded.step_count} frames) written to {out}")
    return 0


def _blank(value) -> str:
    return "" if value is None else str(value)
