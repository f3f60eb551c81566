"""The real-time bars of issue 18: deadlines held under load, fast periods, bounded memory.

Every case is the simulated sample of `benchmarks/periods.py` (D = 0.01 µm²/s, detection
noise 0.02 µm, model = plant, beads starting on their grid, decisions charged at their
measured wall time, pipelined, the default controller):

* ``load``: T = 0.2 s, 9 beads, 300 steps with two busy processes competing:
  overruns ≤ 2 %, steady RMS (last 150 steps) ≤ 0.15 µm, deadline misses ≤ 2 %;
* ``fast``: T = 0.05 s, 9 beads: steady RMS ≤ 1.5 √(4DT), overruns ≤ 2 %; T = 0.1 s,
  25 beads: the same;
* ``memory``: a 20,000-step run at T = 0.02 s: the resident memory in the last quarter
  within 10 MB of the second quarter.

Prints a table and writes JSON (default `benchmarks/results/realtime.json`) with the
machine, the date and the 1-minute load average before and after each case.

    python benchmarks/realtime.py                      # every case
    python benchmarks/realtime.py --cases load fast    # some
    python benchmarks/realtime.py --memory-steps 4000  # a shorter memory run
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np

try:
    from benchmarks import periods
except ImportError:  # run as a script from the repository root
    import periods  # type: ignore[no-redef]

CASES = ("load", "fast", "memory")


def _rss_mb() -> float:
    """Resident memory of this process [MB] (Linux /proc)."""
    with open("/proc/self/statm", encoding="ascii") as fh:
        return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 1e6


def _bar_row(name: str, row: dict, *, rms_bar: float, steps: int) -> dict:
    over = row["overruns"] / max(1, row["steps"])
    miss = row["deadline_misses"] / max(1, row["steps"])
    ok = row["steady_rms_um"] <= rms_bar and over <= 0.02 and miss <= 0.02
    out = dict(row, case=name, rms_bar_um=rms_bar, overrun_share=over, miss_share=miss)
    out["meets_bar"] = bool(ok)
    return out


def run_case(
    name: str,
    *,
    count: int,
    period: float,
    steps: int,
    last: int,
    busy: int,
    rms_bar: float | None,
    seed: int,
    method: str | None = None,
) -> dict:
    sc = periods.scenario(
        count=count,
        period=period,
        steps=steps,
        seed=seed,
        candidates=8192,
        serial=False,
        method=method,
    )
    load = os.getloadavg()[0]
    with periods.busy(busy):
        row = periods.measure(sc, seed=seed, last=last)
    bar = rms_bar if rms_bar is not None else 1.5 * row["floor_um"]
    out = _bar_row(name, row, rms_bar=bar, steps=steps)
    out.update(busy_processes=busy, load_average_1min=[load, os.getloadavg()[0]])
    return out


def run_memory(steps: int, seed: int, method: str | None = None) -> dict:
    """RSS per step of a long run at T = 0.02 s; the quarters' medians compared."""
    from tvflow.engine import simulate_scenario

    sc = periods.scenario(
        count=9, period=0.02, steps=steps, seed=seed, candidates=8192, serial=False, method=method
    )
    rss: list[float] = []

    class Probe:
        def on_step(self, record) -> None:
            rss.append(_rss_mb())

    load = os.getloadavg()[0]
    t0 = time.perf_counter()
    summary = simulate_scenario(sc, seed=seed, sinks=[Probe()])
    q = max(1, len(rss) // 4)
    second = float(np.median(rss[q : 2 * q]))
    last = float(np.median(rss[3 * q :]))
    return {
        "case": "memory",
        "steps": summary.steps,
        "period_s": 0.02,
        "rss_mb_second_quarter": second,
        "rss_mb_last_quarter": last,
        "rss_growth_mb": last - second,
        "meets_bar": bool(last - second <= 10.0),
        "wall_s": time.perf_counter() - t0,
        "load_average_1min": [load, os.getloadavg()[0]],
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cases", nargs="+", default=list(CASES), choices=CASES)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--memory-steps", type=int, default=20_000)
    ap.add_argument("--method", default=None, help="controller (default: the scenario default)")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    rows = []
    print(periods.HEADER + "  bar")
    if "load" in args.cases:
        rows.append(
            run_case(
                "load",
                count=9,
                period=0.2,
                steps=300,
                last=150,
                busy=2,
                rms_bar=0.15,
                seed=args.seed,
                method=args.method,
            )
        )
    if "fast" in args.cases:
        for count, period in ((9, 0.05), (25, 0.1)):
            rows.append(
                run_case(
                    "fast",
                    count=count,
                    period=period,
                    steps=300,
                    last=150,
                    busy=0,
                    rms_bar=None,
                    seed=args.seed,
                    method=args.method,
                )
            )
    for row in rows:
        print(periods.line(row) + ("  met" if row["meets_bar"] else "  MISSED"))
    if "memory" in args.cases:
        mem = run_memory(args.memory_steps, args.seed, args.method)
        rows.append(mem)
        print(
            f"# memory: {mem['steps']} steps at 0.02 s: RSS {mem['rss_mb_second_quarter']:.1f} MB "
            f"(2nd quarter) → {mem['rss_mb_last_quarter']:.1f} MB (last quarter): "
            f"{'met' if mem['meets_bar'] else 'MISSED'}"
        )
    out = args.json or Path(__file__).with_name("results") / "realtime.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    doc = {**periods.machine(), "method": args.method or "default", "rows": rows}
    out.write_text(json.dumps(doc, indent=2) + "\n")
    print(f"# wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
