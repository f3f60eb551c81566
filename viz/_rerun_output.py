"""An open rerun recording and where it goes: the native viewer, a running viewer, the web
viewer served from this process, an .rrd file, or several at once.

`open_recording` opens one; `RerunOutput` is a context manager that always closes it: the
recording is flushed and its file closed (footer written) on the way out, also on Ctrl-C
or an error, so a partial recording still verifies with ``rerun rrd verify``. What a user
should read (where the file is, how to open it) goes to the `notify` callback the caller
passes: the command line prints it. The flags that choose all this are the command line's
(`tvflow._rerun_args`).
"""

from __future__ import annotations

import enum
import os
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

DEFAULT_CONNECT_URL = "rerun+http://127.0.0.1:9876/proxy"
APPLICATION_ID = "tvflow"


class RerunTarget(str, enum.Enum):
    """Where a recording goes."""

    SPAWN = "spawn"
    """Open the native rerun viewer and stream to it."""
    CONNECT = "connect"
    """Stream to a running viewer at a URL."""
    SERVE_WEB = "serve-web"
    """Serve a web viewer from this process."""
    RRD = "rrd"
    """Save the recording to an .rrd file."""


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
        quiet: say nothing when closed, unless an error is on its way up.
        log_candidates: candidate paths per step that the sinks draw.
        notify: receives what the user should read (the command line prints it).
    """

    recording: Any | None
    targets: tuple[RerunTarget, ...] = ()
    rrd_path: Path | None = None
    connect_url: str | None = None
    web_url: str | None = None
    quiet: bool = False
    log_candidates: int = 0
    notify: Callable[[str], None] | None = None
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
                self._say(f"serving the web viewer at {self.web_url}; press Ctrl-C to stop")
                _wait_for_ctrl_c()
        finally:
            rec.disconnect()
        if self.rrd_path is not None and (failed or not self.quiet):
            self._say(self.describe())

    def _say(self, text: str) -> None:
        if self.notify is not None:
            self.notify(text)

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


def _wait_for_ctrl_c() -> None:
    try:
        while True:
            time.sleep(1.0)
    except KeyboardInterrupt:
        pass


def open_recording(
    name: str,
    targets: tuple[RerunTarget, ...],
    *,
    connect_url: str | None = None,
    rrd_path: Path | None = None,
    log_candidates: int = 0,
    quiet: bool = False,
    notify: Callable[[str], None] | None = None,
) -> RerunOutput:
    """Open a recording that goes to every one of `targets`.

    Args:
        name: the run's name (scenario or demo), the recording's name.
        targets: where it goes; `RerunTarget.SPAWN` and `RerunTarget.SERVE_WEB` exclude
            each other (both listen on port 9876). Empty: nothing is logged.
        connect_url: the viewer of `RerunTarget.CONNECT`.
        rrd_path: the file of `RerunTarget.RRD` (checked by the caller).
        log_candidates: candidate paths per step the sinks draw (`scan/candidates`).
        quiet: say nothing when closed, unless an error is on its way up.
        notify: receives what the user should read.
    """
    if not targets:
        return RerunOutput(recording=None, quiet=quiet, notify=notify)
    if RerunTarget.SPAWN in targets and RerunTarget.SERVE_WEB in targets:
        raise ValueError("--spawn and --serve-web both listen on port 9876; pick one")
    import rerun as rr

    rec = rr.RecordingStream(APPLICATION_ID, make_default=False, make_thread_default=False)
    out = RerunOutput(
        recording=rec,
        targets=tuple(targets),
        quiet=quiet,
        log_candidates=log_candidates,
        notify=notify,
    )
    sinks: list[Any] = []
    if RerunTarget.SPAWN in targets:
        rec.spawn(connect=False)
        out.connect_url = DEFAULT_CONNECT_URL
        sinks.append(rr.GrpcSink(DEFAULT_CONNECT_URL))
    if RerunTarget.CONNECT in targets and connect_url != out.connect_url:
        out.connect_url = connect_url
        sinks.append(rr.GrpcSink(connect_url or DEFAULT_CONNECT_URL))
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
