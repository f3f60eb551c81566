"""Why a run ended: `StopReason`, and the reasons that count as a normal end."""

from __future__ import annotations

import enum


class StopReason(str, enum.Enum):
    """Why a run ended."""

    CONVERGED = "converged"
    """The observed RMS distance fell below `stop_rms`."""
    MAX_STEPS = "max-steps"
    """`max_steps` steps were taken."""
    STALLED = "stalled"
    """`max_stalled_steps` consecutive steps applied no scan."""
    TIMEOUT = "timeout"
    """The wall-clock `timeout` passed."""
    CANCELLED = "cancelled"
    """`Runner.cancel()` was called (another thread, a signal handler)."""
    INTERRUPTED = "interrupted"
    """Ctrl-C (KeyboardInterrupt) ended the run; it propagates after the cleanup."""
    ERROR = "error"
    """An error ended the run; it propagates after the cleanup."""
    END_OF_RECORD = "end-of-record"
    """A replayed run has no more recorded steps."""


NORMAL_ENDS = frozenset(
    {
        StopReason.CONVERGED,
        StopReason.MAX_STEPS,
        StopReason.STALLED,
        StopReason.TIMEOUT,
        StopReason.CANCELLED,
        StopReason.END_OF_RECORD,
    }
)
"""Stop reasons of a run that ended as asked (exit status 0 on the command line)."""
