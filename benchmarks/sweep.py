"""A sweep against the same runs one after another (issue 13's bar).

2 settings × 4 seeds of a built-in scenario, two ways, each timed end to end:

1. **one after another**: eight `tvflow simulate FILE --seed S --json OUT` commands, each
   FILE being the built-in scenario with the setting written in by hand;
2. **sweep**: one `tvflow sweep SWEEP.toml --workers 2 --json OUT` command, Ray's start and
   shutdown included.

The rows of (2) must equal the summaries of (1) apart from the wall-clock fields
(`tvflow.engine.WALL_CLOCK_FIELDS`). Both use the same warm caches (step maps, Taichi's
compiled kernels): a warm-up runs each way once before the timing.

    python benchmarks/sweep.py                       # prints a table, writes JSON
    python benchmarks/sweep.py --json benchmarks/results/sweep.json
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import subprocess
import sys
import tempfile
import time
from importlib import resources
from pathlib import Path

SCENARIO = "grid3x3-approach"
KEY = "controller.required_improvement"
VALUES = (0.02, 0.05)
SEEDS = (0, 1, 2, 3)


def tvflow(*args: str) -> None:
    subprocess.run([sys.executable, "-m", "tvflow", *args], check=True, capture_output=True)


def scenario_file(folder: Path, value: float) -> Path:
    """The built-in scenario with `required_improvement` set to `value`, as a user writes it."""
    text = (resources.files("tvflow.engine") / "scenarios" / f"{SCENARIO}.toml").read_text()
    text, n = re.subn(r"(?m)^required_improvement = .*$", f"required_improvement = {value}", text)
    assert n == 1
    path = folder / f"p{value}.toml"
    path.write_text(text, encoding="utf-8")
    return path


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--json", default="benchmarks/results/sweep.json")
    args = ap.parse_args()
    from tvflow.studies import WALL_CLOCK_FIELDS

    tmp = Path(tempfile.mkdtemp(prefix="tvflow-bench-sweep-"))
    files = {v: scenario_file(tmp, v) for v in VALUES}
    sweep = tmp / "sweep.toml"
    sweep.write_text(
        f'scenario = "{SCENARIO}"\nseeds = {list(SEEDS)}\n[grid]\n"{KEY}" = {list(VALUES)}\n'
    )
    warm = tmp / "warm.toml"
    warm.write_text(f'scenario = "{SCENARIO}"\nseeds = [9]\n')

    # Warm-up: step maps and compiled kernels, for the one-thread workers too.
    tvflow("simulate", str(files[VALUES[0]]), "--seed", "9", "--no-rerun")
    tvflow("sweep", str(warm), "--workers", str(args.workers))

    t0 = time.perf_counter()
    direct = {}
    for v in VALUES:
        for s in SEEDS:
            out = tmp / f"direct-{v}-{s}.json"
            tvflow("simulate", str(files[v]), "--seed", str(s), "--json", str(out), "--no-rerun")
            direct[(v, s)] = json.loads(out.read_text())
    t_direct = time.perf_counter() - t0

    t0 = time.perf_counter()
    out = tmp / "sweep.json"
    tvflow("sweep", str(sweep), "--workers", str(args.workers), "--json", str(out))
    t_sweep = time.perf_counter() - t0
    rows = json.loads(out.read_text())["rows"]

    def strip(summary: dict) -> dict:
        return {k: v for k, v in summary.items() if k not in WALL_CLOCK_FIELDS}

    same = sum(
        "summary" in r and strip(r["summary"]) == strip(direct[(r["overrides"][KEY], r["seed"])])
        for r in rows
    )
    run_s = [d["wall_time_s"] for d in direct.values()]
    ratio = t_sweep / t_direct
    print(f"{SCENARIO}: {KEY} = {list(VALUES)} × seeds {list(SEEDS)}")
    print(f"{'way':32s} {'wall s':>8s} {'ratio':>7s}")
    print(f"{'8 × tvflow simulate, in turn':32s} {t_direct:8.1f} {1.0:7.2f}")
    print(f"{f'tvflow sweep --workers {args.workers}':32s} {t_sweep:8.1f} {ratio:7.2f}")
    print(f"rows identical to the direct runs (wall-clock fields aside): {same}/{len(direct)}")
    print(f"bar: ratio <= 0.75: {'PASS' if ratio <= 0.75 else 'FAIL'}")
    doc = {
        "scenario": SCENARIO,
        "key": KEY,
        "values": list(VALUES),
        "seeds": list(SEEDS),
        "workers": args.workers,
        "direct_wall_s": t_direct,
        "sweep_wall_s": t_sweep,
        "ratio": ratio,
        "rows_identical": same,
        "runs": len(direct),
        "run_wall_time_s": run_s,
        "machine": {
            "cpus": os.cpu_count(),
            "platform": platform.platform(),
            "load_average": os.getloadavg(),
        },
    }
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(doc, indent=2) + "\n")
    return 0 if same == len(direct) else 1


if __name__ == "__main__":
    sys.exit(main())
