"""Long Hypothesis fuzzing of the bridge's framing and messages (the CI test runs 500).

    python benchmarks/fuzz_bridge.py [--examples 100000] [--lying 5000] [--out FILE]

Invariants checked on every example (tests/bridge_fuzz.py): the server stays up, every
frame gets a reply or a documented close, every `error` is at most 1 KiB, and no `scan`
names a path outside the ±50 µm safe field (the controller proposes within ±1000 µm).
Prints a table and writes JSON (default benchmarks/results/fuzz-bridge.json).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "tests"))

from bridge_fuzz import (  # noqa: E402 - the strategies live with the tests
    bodies,
    check_session,
    frame,
    good_client_served,
    make_server,
)
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402


def _run(name: str, examples: int, test, outcomes: dict) -> dict:
    t0 = time.perf_counter()
    failure = None
    try:
        test()
    except Exception as exc:  # report, do not hide: the table shows it
        failure = f"{type(exc).__name__}: {exc}"[:2000]
    return {
        "name": name,
        "examples": examples,
        "seconds": time.perf_counter() - t0,
        "outcomes": dict(outcomes),
        "failure": failure,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--examples", type=int, default=100_000)
    ap.add_argument("--lying", type=int, default=5_000, help="examples with lying headers")
    ap.add_argument("--out", default=str(HERE / "results" / "fuzz-bridge.json"))
    args = ap.parse_args(argv)
    common = settings(
        deadline=None,
        database=None,
        suppress_health_check=list(HealthCheck),
    )
    server = make_server()
    rows = []
    try:
        honest: dict = {}

        @settings(common, max_examples=args.examples)
        @given(st.lists(bodies(), min_size=1, max_size=3))
        def honest_frames(frames):
            outcome = check_session(server, b"".join(frame(b) for b in frames))
            assert outcome == "answered"
            honest[outcome] = honest.get(outcome, 0) + 1

        rows.append(_run("honest headers", args.examples, honest_frames, honest))
        lying: dict = {}

        @settings(common, max_examples=args.lying)
        @given(bodies(), st.integers(-40, 120))
        def lying_headers(body, delta):
            outcome = check_session(server, frame(body, delta=delta))
            good_client_served(server)
            lying[outcome] = lying.get(outcome, 0) + 1

        rows.append(_run("lying headers", args.lying, lying_headers, lying))
        good_client_served(server)
        alive = True
    except Exception:
        alive = False
        raise
    finally:
        stats = {
            "messages": server.messages,
            "errors": server.errors,
            "clients_served": server.clients_served,
        }
        server.stop()
    print(f"{'run':<16}{'examples':>10}{'seconds':>9}  outcomes / failure")
    for r in rows:
        print(
            f"{r['name']:<16}{r['examples']:>10}{r['seconds']:>9.1f}  "
            f"{r['failure'] or r['outcomes']}"
        )
    print(f"server alive: {alive}; {stats}")
    result = {
        "machine": f"{platform.machine()} {os.cpu_count()} cores, {platform.python_version()}",
        "runs": rows,
        "server": stats,
        "alive": alive,
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.out}")
    return 0 if alive and not any(r["failure"] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
