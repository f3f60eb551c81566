"""Progress of slow kernel work: the kernels report events to the one installed callback
and print nothing; the command line's receiver is silent under 2 s, draws a bar with an
ETA on a terminal, and one line otherwise."""

from __future__ import annotations

import io
import itertools
import time

import pytest
from tvflow import _progress as cli_progress
from tvflow.kernels import ProgressEvent, _progress, set_progress_callback


class _Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


@pytest.fixture
def events():
    got: list[ProgressEvent] = []
    previous = set_progress_callback(got.append)
    yield got
    set_progress_callback(previous)


def test_kernels_report_fractions_and_the_end_to_the_callback(events, capsys):
    p = _progress.Progress("building")
    for k in range(4):
        p(f"level {k}", (k + 1) / 4)
    p.done()
    assert [e.fraction for e in events] == [0.25, 0.5, 0.75, 1.0, 1.0]
    assert [e.done for e in events] == [False] * 4 + [True]
    assert events[0].stage == "level 0" and events[0].title == "building"
    assert all(b.elapsed_s >= a.elapsed_s for a, b in itertools.pairwise(events))
    assert capsys.readouterr() == ("", "")  # the kernels print nothing


def test_disabled_work_and_no_callback_report_nothing(events, capsys):
    p = _progress.Progress("building", enabled=False)
    p("stage", 0.5)
    p.done()
    assert events == []
    set_progress_callback(None)
    _progress.Progress("building")("stage", 0.5)
    assert capsys.readouterr() == ("", "")


def test_waiting_reports_a_start_and_an_end_without_a_fraction(events):
    with _progress.Waiting("starting Taichi on 'cuda'"):
        pass
    assert [(e.fraction, e.done) for e in events] == [(None, False), (None, True)]


def _feed(receiver, title: str, fractions, elapsed_s: float) -> None:
    for f in fractions:
        receiver(ProgressEvent(title, f"at {f}", f, elapsed_s))
    receiver(ProgressEvent(title, "", 1.0, elapsed_s, done=True))


def test_quick_work_prints_nothing():
    out = _Tty()
    _feed(cli_progress.KernelProgress(out), "building", [0.2, 0.6, 1.0], elapsed_s=0.5)
    assert out.getvalue() == ""


def test_slow_work_one_line_without_a_terminal():
    out = io.StringIO()
    title = "building step map (n = 6700 scans, v = 9)"
    _feed(cli_progress.KernelProgress(out), title, [0.1 * k for k in range(1, 11)], 3.0)
    lines = out.getvalue().splitlines()
    assert len(lines) == 1, lines
    assert title in lines[0] and "ETA" in lines[0] and "10%" in lines[0]


def test_slow_work_bar_with_eta_on_a_terminal():
    out = _Tty()
    receiver = cli_progress.KernelProgress(out)
    receiver(ProgressEvent("building", "first", 0.25, 2.5))
    time.sleep(0.12)
    receiver(ProgressEvent("building", "last", 1.0, 3.0))
    receiver(ProgressEvent("building", "", 1.0, 3.0, done=True))
    text = out.getvalue()
    assert "\r" in text and "ETA" in text and "building" in text
    assert "100.0%" in text and " 25.0%" in text
    assert text.rstrip().endswith("done in 3.0 s")


def test_waiting_says_what_it_waits_for(monkeypatch):
    monkeypatch.setattr(cli_progress, "QUIET_S", 0.02)
    out = io.StringIO()
    previous = set_progress_callback(cli_progress.KernelProgress(out))
    try:
        with _progress.Waiting("starting Taichi on 'cuda'"):
            time.sleep(0.3)
        monkeypatch.setattr(cli_progress, "QUIET_S", 5.0)
        quiet = io.StringIO()
        set_progress_callback(cli_progress.KernelProgress(quiet))
        with _progress.Waiting("quick"):
            pass
    finally:
        set_progress_callback(previous)
    assert out.getvalue().count("\n") == 1 and "starting Taichi on 'cuda'" in out.getvalue()
    assert quiet.getvalue() == ""


def test_the_command_line_installs_its_receiver_for_the_block_only(events):
    out = io.StringIO()
    with cli_progress.kernel_progress(out):
        _progress.Progress("inside")("stage", 0.5)
    _progress.Progress("after")("stage", 0.5)
    assert [e.title for e in events] == ["after"]  # the previous receiver is back
