"""What a command or a demo prints at the end: a summary table and the checks of its outcome."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass


@dataclass(frozen=True)
class Check:
    """One physical outcome a demo promises.

    Attributes:
        name: what is checked, in words.
        passed: whether it holds.
        detail: the measured value against the threshold.
    """

    name: str
    passed: bool
    detail: str


def print_summary(title: str, rows: Sequence[tuple[str, str]], *, file=None) -> None:
    """A two-column table: quantity, value (to `file`, default stdout)."""
    width = max((len(k) for k, _ in rows), default=0)
    print(f"\n{title}", file=file)
    print("-" * max(len(title), width + 24), file=file)
    for key, value in rows:
        print(f"  {key:<{width}}  {value}", file=file)
    if file is not None:
        file.flush()


def print_checks(checks: Sequence[Check]) -> int:
    """Print PASS/FAIL per check; returns the exit code (0 when all pass, else 1)."""
    print("\nchecks")
    for c in checks:
        print(f"  [{'PASS' if c.passed else 'FAIL'}] {c.name}: {c.detail}")
    print(checks_verdict(checks))
    return 0 if all(c.passed for c in checks) else 1


def checks_verdict(checks: Sequence[Check]) -> str:
    """One line: "all 3 checks passed", "the check passed", "1 of 2 checks failed"."""
    failed = sum(not c.passed for c in checks)
    if not checks:
        return "no checks"
    if len(checks) == 1:
        return "the check failed" if failed else "the check passed"
    if failed:
        return f"{failed} of {len(checks)} checks failed"
    return f"all {len(checks)} checks passed"
