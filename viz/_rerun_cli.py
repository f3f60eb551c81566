"""Where a command's rerun recording goes: flags shared by simulate, run, serve and demo.

    --spawn          open the native viewer and stream to it
    --connect [URL]  stream to a running viewer (default rerun+http://127.0.0.1:9876/proxy)
    --serve-web      serve the web viewer from this process (stays up until Ctrl-C)
    --rrd FILE       save the recording to FILE
    --no-rerun       log nothing

Several may be combined (e.g. ``--spawn --rrd run.rrd``). With none: spawn the viewer
where a display is available, else save ``tvflow-<name>.rrd`` and say how to open it.

Use as ``with rerun_from_args(args, name) as out: ... sinks=out.sinks() ...``: the
recording is flushed and its file closed (footer written) on the way out, also on Ctrl-C
or an error, so a partial recording still verifies with ``rerun rrd verify``.
"""

from __future__ import annotations

import argparse
import enum
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tvflow.core import count, output_path

DEFAULT_CONNECT_URL = "rerun+http://127.0.0.1:9876/proxy"
APPLICATION_ID = "tvflow"


class RerunTarget(str, enum.Enum):
    """Where a recording goes."""

    SPAWN = "spawn"
    CONNECT = "connect"
    SERVE_WEB = "serve-web"
    RRD = "rrd"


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
        const=DEFAULT_CONNECT_URL,
        default=None,
        metavar="URL",
        help=f"stream to a running viewer (default {DEFAULT_CONNECT_URL})",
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


def display_available() -> bool:
    """True where a native viewer window can open (a display on Linux; always elsewhere)."""
    if sys.platform.startswith("linux") or "bsd" in sys.platform:
        return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    return True


def default_rrd_path(name: str) -> Path:
    """``tvflow-<name>.rrd`` in the working directory (name made file-safe)."""
    safe = "".join(c if c.isalnum() or c in "-_." else "-" for c in name) or "run"
    return Path(f"tvflow-{safe}.rrd")


@dataclass
class RerunOutput:
    """An open rerun recording and where it goes; a context manager that always closes it.

    Attributes:
        recording: the `rerun.RecordingStream`, or None with ``--no-rerun``.
        targets: the `RerunTarget` values in use.
        rrd_path: the file being written, if any.
        connect_url: the viewer streamed to, if any.
        web_url: the web viewer's address with ``--serve-web``.
    """

    recording: Any | None
    targets: tuple[RerunTarget, ...] = ()
    rrd_path: Path | None = None
    connect_url: str | None = None
    web_url: str | None = None
    quiet: bool = False
    log_candidates: int = 0
    _closed: bool = field(default=False, repr=False)

    def sinks(self, **options) -> list:
        """``[RerunSink(recording, **options)]``, or [] with ``--no-rerun``."""
        if self.recording is None:
            return []
        from ._rerun_sink import RerunSink

        options.setdefault("log_candidates", self.log_candidates)
        return [RerunSink(self.recording, **options)]

    def rig_sinks(self, **options) -> list:
        """``[RerunRigSink(recording, **options)]`` for the hardware `Runner`, or []."""
        if self.recording is None:
            return []
        from ._rerun_sink import RerunRigSink

        options.setdefault("log_candidates", self.log_candidates)
        return [RerunRigSink(self.recording, **options)]

    def prepare(self, scenario, *, record_every: int = 100):
        """`scenario` with `run.record_every` set while logging (predicted trajectories)."""
        if self.recording is None or scenario.run.record_every is not None:
            return scenario
        from dataclasses import replace

        return replace(scenario, run=replace(scenario.run, record_every=record_every))

    def close(self, *, interrupted: bool = False, failed: bool = False) -> None:
        """Flush and disconnect (writes the .rrd footer); say how to open the file.

        Args:
            interrupted: Ctrl-C is on its way up (do not wait for it with --serve-web).
            failed: an exception is on its way up (say where the partial file is, even
                when quiet).
        """
        if self._closed or self.recording is None:
            return
        self._closed = True
        rec = self.recording
        try:
            rec.flush(timeout_sec=30.0)
            if RerunTarget.SERVE_WEB in self.targets and not interrupted:
                _wait_for_ctrl_c(self.web_url)
        finally:
            rec.disconnect()
        if self.rrd_path is not None and (failed or not self.quiet):
            print(self.describe(), file=sys.stderr)

    def describe(self) -> str:
        """Where the recording went, and how to open a saved file."""
        lines = []
        if self.connect_url:
            lines.append(f"rerun: streamed to the viewer at {self.connect_url}")
        if self.web_url:
            lines.append(f"rerun: served the web viewer at {self.web_url}")
        if self.rrd_path is not None:
            lines.append(
                f"rerun recording saved to {self.rrd_path}; open it with:\n"
                f"    rerun {self.rrd_path}"
            )
        return "\n".join(lines) if lines else "rerun: nothing logged (--no-rerun)"

    def __enter__(self) -> RerunOutput:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close(interrupted=exc_type is KeyboardInterrupt, failed=exc_type is not None)


def _wait_for_ctrl_c(url: str | None) -> None:
    print(f"serving the web viewer at {url}; press Ctrl-C to stop", file=sys.stderr)
    try:
        while True:
            time.sleep(1.0)
    except KeyboardInterrupt:
        pass


def rerun_from_args(args: argparse.Namespace, name: str, *, quiet: bool = False) -> RerunOutput:
    """Open the recording the flags of `add_rerun_args` ask for.

    Args:
        args: parsed arguments holding the rerun flags.
        name: the run's name (scenario or demo): the recording's name and default file
            ``tvflow-<name>.rrd``.
        quiet: do not print where the recording went.
    """
    if getattr(args, "no_rerun", False):
        return RerunOutput(recording=None, quiet=quiet)
    log_candidates = count("--log-candidates", getattr(args, "log_candidates", 0) or 0)
    targets: list[RerunTarget] = []
    if getattr(args, "spawn", False):
        targets.append(RerunTarget.SPAWN)
    if getattr(args, "connect", None):
        targets.append(RerunTarget.CONNECT)
    if getattr(args, "serve_web", False):
        targets.append(RerunTarget.SERVE_WEB)
    rrd = getattr(args, "rrd", None)
    if rrd:
        targets.append(RerunTarget.RRD)
    chosen = False
    if not targets:
        if display_available():
            targets.append(RerunTarget.SPAWN)
        else:
            targets.append(RerunTarget.RRD)
            rrd = default_rrd_path(name)
            chosen = True
    if RerunTarget.SPAWN in targets and RerunTarget.SERVE_WEB in targets:
        raise ValueError("--spawn and --serve-web both listen on port 9876; pick one")
    rrd_path = None
    if rrd:
        # Checked before anything runs: a bad path fails now, not after the run.
        rrd_path = output_path("--rrd", rrd)
        again = " (overwriting the recording there)" if rrd_path.exists() else ""
        if chosen and not quiet:
            print(f"no display: saving the rerun recording to {rrd_path}{again}", file=sys.stderr)
        elif again and not quiet:
            print(f"rerun: overwriting {rrd_path}", file=sys.stderr)
    import rerun as rr

    rec = rr.RecordingStream(APPLICATION_ID, make_default=False, make_thread_default=False)
    out = RerunOutput(
        recording=rec,
        targets=tuple(targets),
        quiet=quiet,
        log_candidates=log_candidates,
    )
    sinks: list[Any] = []
    if RerunTarget.SPAWN in targets:
        rec.spawn(connect=False)
        out.connect_url = DEFAULT_CONNECT_URL
        sinks.append(rr.GrpcSink(DEFAULT_CONNECT_URL))
    if RerunTarget.CONNECT in targets and args.connect != out.connect_url:
        out.connect_url = args.connect
        sinks.append(rr.GrpcSink(args.connect))
    if RerunTarget.SERVE_WEB in targets:
        server = rr.GrpcServerSink()
        sinks.append(server)
    if rrd_path is not None:
        out.rrd_path = rrd_path
        sinks.append(rr.FileSink(str(rrd_path)))
    rec.set_sinks(*sinks)
    rec.send_recording_name(name)
    if RerunTarget.SERVE_WEB in targets:
        grpc_url = server.uri.replace("0.0.0.0", "127.0.0.1")
        rr.serve_web_viewer(open_browser=False, connect_to=grpc_url)
        out.web_url = f"http://127.0.0.1:9090/?url={grpc_url}"
    return out
