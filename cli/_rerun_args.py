"""Where a command's rerun recording goes: the flags shared by simulate, run, serve, replay
and every demo.

    --spawn          open the native viewer and stream to it
    --connect [URL]  stream to a running viewer (default rerun+http://127.0.0.1:9876/proxy)
    --serve-web      serve the web viewer from this process (stays up until Ctrl-C)
    --rrd FILE       save the recording to FILE
    --no-rerun       log nothing

Several may be combined (e.g. ``--spawn --rrd run.rrd``). With none: spawn the viewer
where a display is available, else save ``tvflow-<name>.rrd`` and say how to open it.

Use as ``with rerun_from_args(args, name) as out: ... sinks=out.sinks() ...``
(`tvflow.viz.RerunOutput`).
"""

from __future__ import annotations

import argparse
import sys

from tvflow import viz
from tvflow.core import count, output_path


def add_rerun_args(parser: argparse.ArgumentParser) -> None:
    """Add the rerun output flags (see the module docstring) to `parser`."""
    g = parser.add_argument_group(
        "rerun output",
        "where the live view goes; default: the native viewer if a display is available, "
        "else tvflow-<name>.rrd",
    )
    g.add_argument("--spawn", action="store_true", help="open the native rerun viewer")
    g.add_argument(
        "--connect",
        nargs="?",
        const=viz.DEFAULT_CONNECT_URL,
        default=None,
        metavar="URL",
        help=f"stream to a running viewer (default {viz.DEFAULT_CONNECT_URL})",
    )
    g.add_argument(
        "--serve-web",
        action="store_true",
        help="serve the web viewer from this process (until Ctrl-C)",
    )
    g.add_argument("--rrd", metavar="FILE", default=None, help="save the recording to FILE")
    g.add_argument("--no-rerun", action="store_true", help="log nothing to rerun")
    g.add_argument(
        "--log-candidates",
        type=int,
        default=0,
        metavar="K",
        help="also draw K of each step's evaluated candidate paths at scan/candidates",
    )


def _say(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


def rerun_from_args(args: argparse.Namespace, name: str, *, quiet: bool = False) -> viz.RerunOutput:
    """Open the recording the flags of `add_rerun_args` ask for.

    Args:
        args: parsed arguments holding the rerun flags.
        name: the run's name (scenario or demo): the recording's name and default file
            ``tvflow-<name>.rrd``.
        quiet: do not print where the recording went.
    """
    if getattr(args, "no_rerun", False):
        return viz.open_recording(name, (), quiet=quiet, notify=_say)
    log_candidates = count("--log-candidates", getattr(args, "log_candidates", 0) or 0)
    targets: list[viz.RerunTarget] = []
    if getattr(args, "spawn", False):
        targets.append(viz.RerunTarget.SPAWN)
    if getattr(args, "connect", None):
        targets.append(viz.RerunTarget.CONNECT)
    if getattr(args, "serve_web", False):
        targets.append(viz.RerunTarget.SERVE_WEB)
    rrd = getattr(args, "rrd", None)
    if rrd:
        targets.append(viz.RerunTarget.RRD)
    chosen = False
    if not targets:
        if viz.display_available():
            targets.append(viz.RerunTarget.SPAWN)
        else:
            targets.append(viz.RerunTarget.RRD)
            rrd = viz.default_rrd_path(name)
            chosen = True
    rrd_path = None
    if rrd:
        # Checked before anything runs: a bad path fails now, not after the run.
        rrd_path = output_path("--rrd", rrd)
        again = " (overwriting the recording there)" if rrd_path.exists() else ""
        if chosen and not quiet:
            _say(f"no display: saving the rerun recording to {rrd_path}{again}")
        elif again and not quiet:
            _say(f"rerun: overwriting {rrd_path}")
    return viz.open_recording(
        name,
        tuple(targets),
        connect_url=getattr(args, "connect", None),
        rrd_path=rrd_path,
        log_candidates=log_candidates,
        quiet=quiet,
        notify=_say,
    )
