"""The roots of every error tvflow raises on purpose; each layer subclasses them.

TvflowError                    root: ``except TvflowError`` catches every one
├── TvflowValueError           a bad argument or input (also a `ValueError`)
│   ├── ValidationError        (the validator's, `_validate.py`)
│   └── GoalSpecError          a goal key (scenario or bridge message), named
├── CalibrationError           a calibration could not be fitted, read or trusted
│                              (the hardware's scanner calibration and the engine's
│                              velocity calibration both subclass it)
├── PlantGlitch                a recoverable glitch of a plant (a dropped frame): the
│                              `Runner` skips the step and observes again
└── PlantClosed                the plant will show nothing more (a server stopped):
                               the `Runner` ends the run as cancelled
"""

from __future__ import annotations


class TvflowError(Exception):
    """Root of every error raised by tvflow on purpose."""


class TvflowValueError(TvflowError, ValueError):
    """A bad argument or input: out of range, wrong shape, wrong type, not finite.

    Also a `ValueError`, so the command line reports it as a usage error (exit 2).
    """


class GoalSpecError(TvflowValueError):
    """A goal key is invalid; the one-line message names it."""


class CalibrationError(TvflowError):
    """A calibration (scanner affine, velocity factor) could not be fitted, read or trusted."""


class PlantClosed(TvflowError):
    """The plant was closed while the `Runner` waited for a frame (a decision server
    stopped): nothing more will be observed, and the run ends as `StopReason.CANCELLED`."""


class PlantGlitch(TvflowError):
    """A recoverable glitch of a plant (a dropped frame, one failed detection).

    The `Runner` skips the step and observes again; `max_glitches` in a row end the run.
    """
