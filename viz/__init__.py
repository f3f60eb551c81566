"""Visualisation: the rerun sinks and their command-line flags, the progress display, the
console summary tables and the plots. It reads the records the engine and the hardware
produce; nothing below it imports rerun.

rerun and matplotlib are imported only when a recording or a figure is made: importing
`tvflow.viz` imports neither.

Typical use, in a command::

    from tvflow.viz import add_rerun_args, rerun_from_args

    add_rerun_args(parser)                    # --spawn, --connect, --serve-web, --rrd, --no-rerun
    with rerun_from_args(args, scenario.name) as out:
        result = simulate_scenario(out.prepare(scenario), sinks=out.sinks())
"""

from ._frames import FrameRecorder, RecordedFrames
from ._plots import (
    histogram_view,
    log_histogram,
    log_loglog,
    loglog_view,
    png_available,
    png_histogram,
    png_loglog,
    png_series,
)
from ._progress import ProgressSink
from ._report import Check, checks_verdict, print_checks, print_summary
from ._rerun_cli import RerunOutput, RerunTarget, add_rerun_args, rerun_from_args
from ._rerun_sink import RerunRigSink, RerunSink, default_blueprint
from ._sweep_plot import png_sweep

__all__ = [
    "Check",
    "FrameRecorder",
    "ProgressSink",
    "RecordedFrames",
    "RerunOutput",
    "RerunRigSink",
    "RerunSink",
    "RerunTarget",
    "add_rerun_args",
    "checks_verdict",
    "default_blueprint",
    "histogram_view",
    "log_histogram",
    "log_loglog",
    "loglog_view",
    "png_available",
    "png_histogram",
    "png_loglog",
    "png_series",
    "png_sweep",
    "print_checks",
    "print_summary",
    "rerun_from_args",
]
