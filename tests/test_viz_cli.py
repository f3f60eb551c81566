"""The rerun output flags: defaults without a display, --no-rerun, conflicts, Ctrl-C safety."""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

pytest.importorskip("rerun")

from hardware_fakes import ctrl_c_as_in_a_terminal
from test_viz_sink import read_recording, verify


def _args(*argv: str) -> argparse.Namespace:
    from tvflow._rerun_args import add_rerun_args

    p = argparse.ArgumentParser()
    add_rerun_args(p)
    return p.parse_args(list(argv))


def test_flags_parse():
    a = _args("--rrd", "x.rrd", "--connect")
    assert a.rrd == "x.rrd"
    assert a.connect.startswith("rerun+http://")
    assert not a.spawn and not a.serve_web and not a.no_rerun
    assert _args("--connect", "rerun+http://h:1/proxy").connect == "rerun+http://h:1/proxy"


def test_default_without_display_saves_named_file(tmp_path, monkeypatch, capsys):
    import rerun as rr
    from tvflow._rerun_args import rerun_from_args

    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    with rerun_from_args(_args(), "my scenario") as out:
        assert out.rrd_path is not None and out.rrd_path.name == "tvflow-my-scenario.rrd"
        out.recording.log("particles", rr.Points2D(np.zeros((2, 2))))
    err = capsys.readouterr().err
    assert "rerun tvflow-my-scenario.rrd" in err
    verify(tmp_path / "tvflow-my-scenario.rrd")
    assert "/particles" in read_recording(tmp_path / "tvflow-my-scenario.rrd")


def test_no_rerun_logs_nothing():
    from tvflow._rerun_args import rerun_from_args

    with rerun_from_args(_args("--no-rerun"), "x") as out:
        assert out.recording is None and out.sinks() == []


def test_spawn_and_serve_web_conflict():
    from tvflow._rerun_args import rerun_from_args

    with pytest.raises(ValueError, match="serve-web"):
        rerun_from_args(_args("--spawn", "--serve-web"), "x")


def test_recording_survives_an_error(tmp_path):
    import rerun as rr
    from tvflow._rerun_args import rerun_from_args

    f = tmp_path / "err.rrd"
    with pytest.raises(RuntimeError), rerun_from_args(_args("--rrd", str(f)), "x") as out:
        out.recording.log("particles", rr.Points2D(np.zeros((2, 2))))
        raise RuntimeError("boom")
    verify(f)
    assert read_recording(f)["/particles"].rows == 1


def test_recording_survives_ctrl_c(tmp_path):
    """SIGINT in the middle of a demo: exit 130, and the partial file still verifies.

    The file holds about 250 KB of styles and blueprint before the first step, and a few
    tens of KB per step after it.
    """
    f = tmp_path / "int.rrd"
    cmd = [
        sys.executable,
        "-m",
        "tvflow",
        "demo",
        "closed-loop-few",
        "--tiny",
        "--steps",
        "400",
        "--no-png",
        "--rrd",
        str(f),
    ]
    proc = subprocess.Popen(
        cmd,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=ctrl_c_as_in_a_terminal,
    )
    try:
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline and proc.poll() is None:
            if f.exists() and f.stat().st_size > 330_000:
                break
            time.sleep(0.2)
        assert proc.poll() is None, "the demo ended before it could be interrupted"
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGKILL)
    # 130 from the CLI; CPython kills itself with SIGINT instead (-2) when the signal
    # landed inside code run by PyRun_String (pybind11 in Taichi): Ctrl-C either way.
    assert proc.returncode in (130, -signal.SIGINT), err
    assert str(f) in err, "the partial recording's path is reported"
    verify(f)
    assert read_recording(f)["/particles"].rows >= 1
