"""The `tvflow` command line: one subcommand per job, each in `cli/_cmd_<name>.py`.

The libraries (`tvflow.kernels`, `tvflow.engine`, `tvflow.hardware`) parse no arguments and
print nothing; the commands here parse, wire the pieces and print. Each subcommand module
exposes ``add_arguments(parser)`` and ``run(args) -> int``. They are imported only when
their subcommand runs, so ``tvflow --help`` stays fast.
"""

from __future__ import annotations

import argparse
import importlib
import os
import signal
import sys

# name -> (module, one-line help)
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "simulate": ("tvflow._cmd_simulate", "run a scenario on the simulated sample"),
    "run": ("tvflow._cmd_run", "closed loop against a microscope (sim, labview, nidaq)"),
    "serve": ("tvflow._cmd_serve", "serve decisions to LabVIEW over TCP"),
    "replay": ("tvflow._cmd_replay", "re-decide a recorded run and measure the model's residual"),
    "export": ("tvflow._cmd_export", "write a recorded run's tracks as a trackpy-style CSV"),
    "napari": ("tvflow._cmd_napari", "open napari with the live loop and targets drawn by hand"),
    "demo": ("tvflow._cmd_demo", "run a demo scenario with the live rerun view"),
    "bench": ("tvflow._cmd_bench", "measure kernel performance on this machine"),
    "sweep": ("tvflow._cmd_sweep", "run a grid of settings × seeds on Ray (local or a cluster)"),
    "tune": ("tvflow._cmd_tune", "tune controller settings with Ray Tune and Optuna"),
}


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="tvflow", description="Move microparticles with thermoviscous flows."
    )
    from tvflow import __version__

    parser.add_argument("--version", action="version", version=f"tvflow {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module, help_text) in SUBCOMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        p.set_defaults(_module=module)
        # Parsers are completed lazily (below) so that --help of one subcommand
        # imports only that subcommand's module.
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run one subcommand; its exit code.

    0 success; 2 a usage or configuration error (bad flag, bad value, bad or missing file:
    `ValueError`, `FileNotFoundError`, `UsageError`); 1 a runtime fault (a device, a driver,
    anything else); 128 + n on signal n (130 for Ctrl-C). Errors print one line,
    ``tvflow NAME: error: ...``, and no traceback (``TVFLOW_TRACEBACK=1`` shows it).
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = _parser()
    if not argv or argv[0] not in SUBCOMMANDS:
        args = parser.parse_args(argv)
        parser.print_help()
        return 0 if not argv else 2
    name = argv[0]
    module = importlib.import_module(SUBCOMMANDS[name][0])
    sub = argparse.ArgumentParser(prog=f"tvflow {name}", description=SUBCOMMANDS[name][1])
    module.add_arguments(sub)
    args = sub.parse_args(argv[1:])
    from ._progress import kernel_progress

    restore = _signals_interrupt()
    try:
        with kernel_progress():
            return int(module.run(args) or 0)
    except KeyboardInterrupt as exc:
        signum = getattr(exc, "signum", signal.SIGINT)
        if signum == signal.SIGINT:
            print("interrupted", file=sys.stderr)
        else:
            print(f"terminated ({signal.Signals(signum).name})", file=sys.stderr)
        return 128 + int(signum)
    except Exception as exc:
        if os.environ.get("TVFLOW_TRACEBACK"):
            raise
        code = exit_code(exc)
        print(f"tvflow {name}: error: {_one_line(exc, usage=code == 2)}", file=sys.stderr)
        return code
    finally:
        restore()


class RuntimeFault(Exception):
    """A fault once a run is under way (a controller error, a NaN path, a device): exit 1
    with one line, whatever the underlying exception (a ValueError there is no usage
    error)."""


class SignalExit(KeyboardInterrupt):
    """SIGTERM or SIGHUP, raised like Ctrl-C so that every command cleans up the same way
    (laser blanked, recording flushed and closed, end line written); exit 128 + signum."""

    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = int(signum)


def _raise_signal_exit(signum, frame) -> None:
    raise SignalExit(signum)


def _signals_interrupt():
    """Route SIGTERM and SIGHUP to `SignalExit` (main thread only); returns a restorer."""
    import threading

    if threading.current_thread() is not threading.main_thread():
        return lambda: None
    saved = {}
    for name in ("SIGTERM", "SIGHUP"):
        signum = getattr(signal, name, None)
        if signum is not None:
            saved[signum] = signal.signal(signum, _raise_signal_exit)

    def restore() -> None:
        for signum, handler in saved.items():
            signal.signal(signum, handler)

    return restore


class UsageError(ValueError):
    """A command-line or configuration mistake the user can fix (exit 2)."""


def exit_code(exc: BaseException) -> int:
    """2 for a usage or configuration error, 1 for a runtime fault.

    A hardware fault (`HardwareError` that is not a `HardwareValueError`: a timeout, a
    driver, a calibration that cannot be fitted) is a runtime fault even where it is also
    an `OSError`.
    """
    if isinstance(exc, RuntimeFault) or _is_hardware_fault(exc):
        return 1
    return 2 if isinstance(exc, (UsageError, ValueError, FileNotFoundError)) else 1


def _one_line(exc: BaseException, *, usage: bool) -> str:
    text = " ".join(str(exc).split()) or type(exc).__name__
    # A runtime fault of no project class says what kind it is.
    if not usage and not (isinstance(exc, RuntimeFault) or _is_hardware_fault(exc)):
        text = f"{type(exc).__name__}: {text}"
    return text


def _is_hardware_fault(exc: BaseException) -> bool:
    """A `HardwareError` that is not a bad value (`HardwareValueError` is a usage error)."""
    errors = sys.modules.get("tvflow.hardware._errors")
    if errors is None or isinstance(exc, ValueError):
        return False
    return isinstance(exc, errors.HardwareError)
