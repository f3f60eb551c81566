"""Visualisation: the rerun sinks and where a recording goes, the progress bar of a run,
the summary tables and checks as text, and the plots. It reads the records the engine and
the hardware produce; nothing below it imports rerun, and it prints nothing (the command
line prints what it returns, and owns the flags: `tvflow._rerun_args`).

rerun and matplotlib are imported only when a recording or a figure is made: importing
`tvflow.viz` imports neither.

Typical use, in a command::

    from tvflow._rerun_args import add_rerun_args, rerun_from_args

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
from ._report import Check, checks_exit_code, checks_report, checks_verdict, summary_table
from ._rerun_output import (
    DEFAULT_CONNECT_URL,
    RerunOutput,
    RerunTarget,
    default_rrd_path,
    display_available,
    open_recording,
)
from ._rerun_sink import RerunRigSink, RerunSink
from ._rerun_style import default_blueprint
from ._sweep_plot import png_sweep

__all__ = [
    "DEFAULT_CONNECT_URL",
    "Check",
    "FrameRecorder",
    "ProgressSink",
    "RecordedFrames",
    "RerunOutput",
    "RerunRigSink",
    "RerunSink",
    "RerunTarget",
    "checks_exit_code",
    "checks_report",
    "checks_verdict",
    "default_blueprint",
    "default_rrd_path",
    "display_available",
    "histogram_view",
    "log_histogram",
    "log_loglog",
    "loglog_view",
    "open_recording",
    "png_available",
    "png_histogram",
    "png_loglog",
    "png_series",
    "png_sweep",
    "summary_table",
]
