"""Progress of slow kernel work: silent under 2 s, a bar with ETA on a terminal, one line
otherwise."""

from __future__ import annotations

import io
import time

from tvflow.kernels import _progress


class _Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_quick_work_prints_nothing():
    out = io.StringIO()
    p = _progress.Progress("building", stream=out)
    for k in range(5):
        p("stage", (k + 1) / 5)
    p.done()
    assert out.getvalue() == ""


def test_slow_work_one_line_without_a_terminal(monkeypatch):
    monkeypatch.setattr(_progress, "QUIET_S", 0.0)
    out = io.StringIO()
    p = _progress.Progress("building step map (n = 6700 scans, v = 9)", stream=out)
    for k in range(10):
        p(f"level {k}", (k + 1) / 10)
    p.done()
    lines = out.getvalue().splitlines()
    assert len(lines) == 1, lines
    assert "building step map (n = 6700 scans, v = 9)" in lines[0] and "ETA" in lines[0]


def test_slow_work_bar_with_eta_on_a_terminal(monkeypatch):
    monkeypatch.setattr(_progress, "QUIET_S", 0.0)
    out = _Tty()
    p = _progress.Progress("building", stream=out)
    p("first", 0.25)
    time.sleep(0.12)
    p("last", 1.0)
    p.done()
    text = out.getvalue()
    assert text.count("\r") >= 2 and "[######" in text and "ETA" in text
    assert "100.0%" in text and text.rstrip().endswith("s") and "done in" in text


def test_waiting_says_what_it_waits_for(monkeypatch):
    monkeypatch.setattr(_progress, "QUIET_S", 0.02)
    out = io.StringIO()
    with _progress.Waiting("starting Taichi on 'cuda'", stream=out):
        time.sleep(0.3)
    assert out.getvalue().count("\n") == 1 and "starting Taichi on 'cuda'" in out.getvalue()
    quiet = io.StringIO()
    monkeypatch.setattr(_progress, "QUIET_S", 5.0)
    with _progress.Waiting("quick", stream=quiet):
        pass
    assert quiet.getvalue() == ""
