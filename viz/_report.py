"""What a command or a demo prints at the end, as text: a summary table and the checks of
its outcome (the caller prints it)."""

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


def summary_table(title: str, rows: Sequence[tuple[str, str]]) -> str:
    """A two-column table: quantity, value, after a blank line and the title (to print)."""
    width = max((len(k) for k, _ in rows), default=0)
    lines = ["", title, "-" * max(len(title), width + 24)]
    lines += [f"  {key:<{width}}  {value}" for key, value in rows]
    return "\n".join(lines)


def checks_report(checks: Sequence[Check]) -> str:
    """PASS/FAIL per check, then the verdict (to print)."""
    lines = ["", "checks"]
    lines += [f"  [{'PASS' if c.passed else 'FAIL'}] {c.name}: {c.detail}" for c in checks]
    lines.append(checks_verdict(checks))
    return "\n".join(lines)


def checks_exit_code(checks: Sequence[Check]) -> int:
    """0 when every check passed, else 1."""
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
