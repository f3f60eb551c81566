"""Long Hypothesis fuzzing of scenario + `[hardware]` config files (the CI test runs 300).

    python benchmarks/fuzz_config.py [--examples 10000] [--runs 5] [--out FILE]

Each drawn config (tests/config_fuzz.py) is loaded as `tvflow run` loads it: it must be
valid, or refused with a ValueError carrying a message (exit 2), never any other
exception. The first `--runs` valid ones also run through the command line for one step
(`tvflow run CFG --max-steps 1 --no-rerun`): exit 0, 1 (a runtime fault, one line) or 2,
never a traceback. Prints a table and writes JSON (default
benchmarks/results/fuzz-config.json).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "tests"))

from config_fuzz import check_config, config_texts  # noqa: E402 - lives with the tests
from hypothesis import HealthCheck, given, settings  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--examples", type=int, default=10_000)
    ap.add_argument("--runs", type=int, default=5, help="valid configs also run one step")
    ap.add_argument("--out", default=str(HERE / "results" / "fuzz-config.json"))
    args = ap.parse_args(argv)
    counts = {"valid": 0, "refused": 0}
    runs: list[dict] = []
    tmp = Path(tempfile.mkdtemp())

    @settings(
        max_examples=args.examples,
        deadline=None,
        database=None,
        suppress_health_check=list(HealthCheck),
    )
    @given(config_texts())
    def fuzz(text):
        path = tmp / "fuzz.toml"
        path.write_text(text, encoding="utf-8")
        outcome = check_config(str(path))
        counts[outcome] += 1
        if outcome == "valid" and len(runs) < args.runs:
            keep = tmp / f"valid-{len(runs)}.toml"
            keep.write_text(text, encoding="utf-8")
            runs.append({"config": str(keep)})

    t0 = time.perf_counter()
    failure = None
    try:
        fuzz()
    except Exception as exc:
        failure = f"{type(exc).__name__}: {exc}"[:3000]
    fuzz_s = time.perf_counter() - t0
    for r in runs:
        proc = subprocess.run(
            [
                sys.executable,
                "-m",
                "tvflow",
                "run",
                r["config"],
                "--max-steps",
                "1",
                "--no-rerun",
                "--quiet",
            ],
            capture_output=True,
            text=True,
            timeout=900,
            cwd=tmp,
        )
        r.update(
            returncode=proc.returncode,
            traceback="Traceback" in proc.stderr,
            stderr=proc.stderr.strip()[-300:],
        )
    print(f"{'examples':>9}{'valid':>7}{'refused':>9}{'seconds':>9}  failure")
    print(
        f"{args.examples:>9}{counts['valid']:>7}{counts['refused']:>9}{fuzz_s:>9.0f}  "
        f"{failure or '-'}"
    )
    for r in runs:
        print(
            f"  one-step run of a valid config: exit {r['returncode']}, traceback {r['traceback']}"
        )
    ok = failure is None and not any(r["traceback"] for r in runs)
    ok &= all(r["returncode"] in (0, 1, 2) for r in runs)
    result = {
        "machine": f"{platform.machine()} {os.cpu_count()} cores, {platform.python_version()}",
        "examples": args.examples,
        "counts": counts,
        "seconds": fuzz_s,
        "failure": failure,
        "runs": runs,
        "ok": bool(ok),
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.out}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
