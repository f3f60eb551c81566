"""The command line as a new user meets it (issue 10, item 5): every mistake ends with one
line that names the bad value and exit 2, before any long work starts; faults exit 1."""

from __future__ import annotations

import io
import json
import socket
import sys

import numpy as np
import pytest
from hardware_fakes import FakeController
from test_engine_scenario import CLI_SCENARIO
from tvflow._cli import main

RIG = """
seed = 4
[step]
duration = 0.5
[controller]
method = "best-of-batch"
window = [-20.0, -20.0, 20.0, 20.0]
max_candidates = 64
batch = 64
[particles]
positions = [[-6.0, 3.0], [7.0, -4.0]]
[targets]
positions = [[0.0, 0.0], [10.0, 0.0]]
[run]
max_steps = 2
[hardware]
calibration = "auto"
[hardware.sim]
shape = [320, 320]
"""


def one_line_error(err: str, *words: str) -> str:
    """The single stderr line of a failed command, checked to name `words`."""
    assert "Traceback" not in err, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    for w in words:
        assert w in lines[0], lines[0]
    return lines[0]


@pytest.fixture
def nothing_runs(monkeypatch):
    """Fail the test if a loop would be built: errors must come before the work."""

    def forbidden(*args, **kwargs):
        raise AssertionError("the command started its work before checking its inputs")

    import tvflow._rig_setup
    import tvflow.engine

    monkeypatch.setattr(tvflow.engine, "simulate_scenario", forbidden)
    monkeypatch.setattr(tvflow.engine, "loop_setup", forbidden)
    monkeypatch.setattr(tvflow._rig_setup, "sim_rig", forbidden)


# -- exit codes ------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("exc", "code", "line"),
    [
        (ValueError("bad value nan"), 2, "tvflow simulate: error: bad value nan"),
        (FileNotFoundError("no config file 'x.toml'"), 2, "no config file 'x.toml'"),
        (
            RuntimeError("kernel\ncrashed"),
            1,
            "tvflow simulate: error: RuntimeError: kernel crashed",
        ),
    ],
)
def test_usage_errors_exit_2_runtime_faults_exit_1(monkeypatch, capsys, exc, code, line):
    import tvflow._cmd_simulate

    def fail(args):
        raise exc

    monkeypatch.setattr(tvflow._cmd_simulate, "run", fail)
    assert main(["simulate", "x"]) == code
    assert one_line_error(capsys.readouterr().err).endswith(line)


def test_a_device_fault_exits_1_a_bad_device_value_exits_2(monkeypatch, capsys):
    import tvflow._cmd_simulate
    from tvflow.hardware import HardwareTimeout, HardwareValueError

    for exc, code in ((HardwareTimeout("no frame in 2 s"), 1), (HardwareValueError("x"), 2)):

        def fail(args, exc=exc):
            raise exc

        monkeypatch.setattr(tvflow._cmd_simulate, "run", fail)
        assert main(["simulate", "x"]) == code
        assert one_line_error(capsys.readouterr().err) == f"tvflow simulate: error: {exc}"


# -- serve -----------------------------------------------------------------------------


class _Recorder(FakeController):
    """A controller that says on stdout when it is asked, and with which targets."""

    def __init__(self) -> None:
        super().__init__()
        self.targets: list[np.ndarray] = []

    def propose(self, positions, targets):
        print("DECISION", flush=True)
        self.targets.append(np.array(targets))
        return super().propose(positions, targets)


@pytest.mark.parametrize("with_targets", [False, True])
def test_serve_needs_no_particles_and_is_ready_before_it_listens(
    tmp_path, monkeypatch, capsys, with_targets
):
    import tvflow.engine
    import tvflow.hardware

    controller = _Recorder()

    def parts(scenario, **options):
        t = tvflow.engine.layout_positions(scenario.targets, np.random.default_rng(0))
        return tvflow.engine.LoopSetup(
            seed=0,
            positions=t,
            targets=t,
            controller=controller,
            model=None,
            plant_model=None,
            controller_seed=np.random.SeedSequence(0),
            plant_seed=np.random.SeedSequence(1),
            mode=None,
        )

    def stop(self):  # Ctrl-C while the Runner waits for the first frame
        raise KeyboardInterrupt

    monkeypatch.setattr(tvflow.engine, "loop_setup", parts)
    monkeypatch.setattr(tvflow.hardware.BridgePlant, "observe", stop)
    cfg = tmp_path / "serve.toml"
    targets = "[targets]\npositions = [[0.0, 0.0], [10.0, 0.0]]\n" if with_targets else ""
    cfg.write_text('[step]\nduration = 0.5\n[controller]\nmethod = "best-of-batch"\n' + targets)
    argv = ["serve", "--scenario", str(cfg), "--port", "0", "--no-rerun"]
    assert main(argv) == 0
    out = capsys.readouterr().out
    # the one warm-up decision (kernels, step maps) comes before "listening"
    assert out.count("DECISION") == 1
    assert out.index("preparing") < out.index("DECISION") < out.index("listening on 127.0.0.1:")
    if with_targets:
        np.testing.assert_array_equal(controller.targets[0], [[0.0, 0.0], [10.0, 0.0]])
    else:  # targets come over the wire: the warm-up uses a stand-in bead
        assert controller.targets[0].shape == (1, 2)


def test_serve_port_out_of_range_or_in_use_exits_2_at_once(capsys, nothing_runs):
    assert main(["serve", "--port", "99999", "--no-rerun"]) == 2
    one_line_error(capsys.readouterr().err, "--port", "65535", "99999")
    with socket.create_server(("127.0.0.1", 0)) as busy:
        port = busy.getsockname()[1]
        assert main(["serve", "--port", str(port), "--no-rerun"]) == 2
    one_line_error(capsys.readouterr().err, f"cannot listen on 127.0.0.1:{port}", "in use")


# -- output paths ----------------------------------------------------------------------


def test_output_paths_are_checked_before_the_run(tmp_path, capsys, nothing_runs):
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    scenario = tmp_path / "s.toml"
    scenario.write_text(CLI_SCENARIO)
    rig = tmp_path / "rig.toml"
    rig.write_text(RIG)
    cases = [
        (["simulate", str(scenario), "--no-rerun", "--json"], "--json"),
        (["simulate", str(scenario), "--rrd"], "--rrd"),
        (["run", str(rig), "--no-rerun", "--json"], "--json"),
        (["run", str(rig), "--no-rerun", "--record"], "--record"),
        (["run", str(rig), "--rrd"], "--rrd"),
    ]
    for argv, flag in cases:
        bad = str(blocker / "out.file")
        assert main([*argv, bad]) == 2, argv
        one_line_error(capsys.readouterr().err, flag, bad)


def test_output_path_checks():
    from tvflow.core import ValidationError, output_path

    with pytest.raises(ValidationError, match="is a folder"):
        output_path("--json", ".")
    with pytest.raises(ValidationError, match="cannot write in '/proc'"):
        output_path("--json", "/proc/tvflow.json")


def test_commands_say_when_they_overwrite_a_recording(tmp_path, monkeypatch, capsys):
    import argparse

    from tvflow._rerun_args import add_rerun_args, rerun_from_args

    parser = argparse.ArgumentParser()
    add_rerun_args(parser)
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr(sys, "platform", "linux")
    (tmp_path / "tvflow-demo.rrd").write_bytes(b"old")
    with rerun_from_args(parser.parse_args([]), "demo", quiet=True):
        pass  # quiet: nothing said
    assert "overwriting" not in capsys.readouterr().err
    with rerun_from_args(parser.parse_args([]), "demo"):
        pass
    err = capsys.readouterr().err
    assert "saving the rerun recording to tvflow-demo.rrd (overwriting" in err
    with rerun_from_args(parser.parse_args(["--rrd", "tvflow-demo.rrd"]), "demo"):
        pass
    assert "rerun: overwriting tvflow-demo.rrd" in capsys.readouterr().err


# -- run: warnings, the safe field, [hardware] errors ----------------------------------


def test_run_prints_warning_texts_not_just_a_count():
    from types import SimpleNamespace

    from tvflow._cmd_run import _Printer

    out, err = io.StringIO(), io.StringIO()
    record = SimpleNamespace(
        step=7,
        time=3.5,
        rms=4.2,
        rms_observed=4.2,
        true_positions=None,
        decision_ms=12.0,
        applied=False,
        decision=SimpleNamespace(duration=0.5),
        overrun=False,
        warnings=("scan refused: scan start (30.000, 0.000) µm ... outside the safe field",),
    )
    _Printer(out, max_steps=10, lines=True, errors=err).on_step(record)
    assert "no scan [1 warning(s)]" in out.getvalue()
    assert err.getvalue() == (
        "tvflow run: step 7: warning: scan refused: scan start (30.000, 0.000) µm ... "
        "outside the safe field\n"
    )


def test_scan_window_against_the_safe_field():
    from types import SimpleNamespace

    from tvflow._cmd_run import _field_warning, window_outside_field
    from tvflow.hardware import Affine2D, Calibration

    # 0.1 V per µm, ±5 V: the safe field is the square ±50 µm
    cal = Calibration(Affine2D.similarity(0.162), Affine2D.similarity(0.1), (-5, -5), (5, 5))
    l = 7.77
    assert len(window_outside_field(cal, (-42.0, -42.0, 42.0, 42.0), l)) == 0  # 42 + l < 50
    assert len(window_outside_field(cal, (-40.0, -20.0, 43.0, 20.0), l)) > 0  # 43 + l > 50
    # a path centred at a corner reaches l along the diagonal too: 36 + l/√2 > 50 - 8.5
    assert len(window_outside_field(cal, (-36.0, -36.0, 36.0, 36.0), 20.0)) > 0
    assert len(window_outside_field(cal, (-35.0, -35.0, 35.0, 35.0), 14.9)) == 0
    scenario = SimpleNamespace(
        controller=SimpleNamespace(window=(-88.8, -88.8, 88.8, 88.8)),
        flow=SimpleNamespace(half_length=l),
    )
    text = _field_warning(scenario, cal)
    assert text is not None and "reaches outside the rig's safe field" in text
    assert "x [-88.8, 88.8]" in text and "x [-50.0, 50.0]" in text


@pytest.mark.parametrize(
    ("edit", "words"),
    [
        (("[hardware]", "[hardware]\nperiod = -1"), ["rig.toml", "hardware.period", "> 0", "-1"]),
        (("[hardware]", "[hardware]\nperiod = 0"), ["rig.toml", "hardware.period", "got 0"]),
        (("[hardware]", "[hardware]\nperod = 1.0"), ["rig.toml", "did you mean 'period'"]),
        (
            ('calibration = "auto"', 'calibration = "{tmp}/cal.jsn"'),
            ["rig.toml", "hardware.calibration", "no such calibration file", "cal.json"],
        ),
        (
            ('calibration = "auto"', 'calibration = "{tmp}/broken.json"'),
            ["rig.toml", "hardware.calibration", "broken.json", "not valid JSON"],
        ),
    ],
)
def test_hardware_errors_name_the_file_and_the_field(tmp_path, capsys, nothing_runs, edit, words):
    (tmp_path / "cal.json").write_text("{}")
    (tmp_path / "broken.json").write_text("{not json")
    cfg = tmp_path / "rig.toml"
    cfg.write_text(RIG.replace(edit[0], edit[1].format(tmp=tmp_path)))
    assert main(["run", str(cfg), "--no-rerun"]) == 2
    one_line_error(capsys.readouterr().err, *words)


# -- scenario values -------------------------------------------------------------------


@pytest.mark.parametrize(
    ("edit", "words"),
    [
        (
            ("max_candidates = 64", "max_candidates = 1000000000000"),
            ["s.toml", "controller.max_candidates", "[1, 10000000]", "1000000000000"],
        ),
        (("duration = 0.5", "duration = nan"), ["s.toml", "step.duration must be finite, got nan"]),
        (("seed = 2", "seed = true"), ["seed must be an integer, got True (a boolean)"]),
    ],
)
def test_scenario_errors_print_plain_values(tmp_path, capsys, nothing_runs, edit, words):
    assert edit[0] in CLI_SCENARIO
    f = tmp_path / "s.toml"
    f.write_text(CLI_SCENARIO.replace(*edit))
    assert main(["simulate", str(f), "--no-rerun"]) == 2
    line = one_line_error(capsys.readouterr().err, *words)
    assert "np." not in line


def test_a_misspelt_demo_gets_a_suggestion(capsys):
    assert main(["demo", "grid3x3-aproach"]) == 2
    one_line_error(capsys.readouterr().err, "no demo 'grid3x3-aproach'", "'grid3x3-approach'")


# -- simulate: progress bar and summary table ------------------------------------------


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_simulate_draws_a_progress_bar_on_a_terminal_and_prints_the_table(tmp_path, monkeypatch):
    f = tmp_path / "s.toml"
    f.write_text(CLI_SCENARIO)
    term = _Terminal()
    monkeypatch.setattr(sys, "stdout", term)
    assert main(["simulate", str(f), "--no-rerun"]) == 0
    out = term.getvalue()
    assert "\r step    3/3  RMS" in out and "|####" in out  # redrawn in place, per step
    assert "\ntvflow simulate s\n" in out
    table = out.split("\ntvflow simulate s\n")[1]
    assert "steps" in table and "RMS distance to targets" in table and "decision time" in table


def test_summary_rows_read_either_loops_json():
    from tvflow._report import summary_rows

    sim = {
        "stop_reason": "converged",
        "steps": 3,
        "stalled_steps": 1,
        "rms_history_um": [10.0, 5.0, 1.0, 0.5],
        "final_rms_um": 0.5,
        "converged": True,
        "decision_ms_median": 2.0,
        "candidates_median": 128,
        "sim_time_s": 1.5,
        "wall_time_s": 0.25,
    }
    rows = dict(summary_rows(sim))
    assert rows["stopped by"] == "converged" and rows["steps"] == "3 (1 without a scan)"
    assert rows["RMS distance to targets"] == "10.00 µm → 0.500 µm"
    assert rows["decision time (median)"] == "2.0 ms for 128 candidates"
    rig = {
        "reason": "max_steps",
        "steps": 2,
        "stalled_steps": 0,
        "overruns": 1,
        "rms_history_um": [3.0, float("nan")],
        "rms_true_history_um": [],
        "decision_ms_median": float("nan"),
    }
    rows = dict(summary_rows(rig))
    assert rows["stopped by"] == "max_steps" and rows["overruns"] == "1"
    assert rows["RMS distance to targets"] == "3.00 µm → 3.000 µm"
    assert "decision time (median)" not in rows  # nan: left out, not printed as nan


def test_checks_verdict_counts_right():
    from tvflow.viz import Check, checks_verdict

    ok, bad = Check("a", True, ""), Check("b", False, "")
    assert checks_verdict([ok]) == "the check passed"
    assert checks_verdict([bad]) == "the check failed"
    assert checks_verdict([ok, ok, ok]) == "all 3 checks passed"
    assert checks_verdict([ok, bad]) == "1 of 2 checks failed"


# -- bench -----------------------------------------------------------------------------


@pytest.fixture
def fake_benchmark(monkeypatch):
    """The benchmark's measurement replaced by a fixed result (the real one takes minutes)."""
    from tvflow.benchmarks import kernels

    calls = []

    def fake(arch, quick, sections):
        calls.append((arch, quick, tuple(sections)))
        print("# fake benchmark table")
        return {"arch": arch, "quick": quick, "sections": list(sections)}

    monkeypatch.setattr(kernels, "run", fake)
    return calls


def test_bench_runs_the_installed_benchmark(tmp_path, capsys, fake_benchmark):
    import tvflow.benchmarks.kernels

    # the script is part of the package (a wheel ships it), not read from a source tree
    assert tvflow.benchmarks.kernels.__name__ == "tvflow.benchmarks.kernels"
    out = tmp_path / "bench.json"
    argv = ["bench", "--quick", "--sections", "builds", "--json", str(out)]
    assert main(argv) == 0
    assert fake_benchmark == [("cpu", True, ("builds",))]
    assert "# fake benchmark table" in capsys.readouterr().out
    assert json.loads(out.read_text()) == {"arch": "cpu", "quick": True, "sections": ["builds"]}


def test_bench_checks_its_output_first(tmp_path, capsys, fake_benchmark):
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    assert main(["bench", "--json", str(blocker / "x.json")]) == 2
    one_line_error(capsys.readouterr().err, "--json")
    assert fake_benchmark == []


def test_bench_writes_to_the_working_directory_outside_a_clone(tmp_path, monkeypatch):
    import tvflow._cmd_bench
    from tvflow.benchmarks import kernels

    monkeypatch.setattr(kernels, "__file__", str(tmp_path / "site" / "kernels.py"))
    assert tvflow._cmd_bench.default_json("cpu").name == "tvflow-bench-cpu.json"
    assert not tvflow._cmd_bench.default_json("cpu").is_absolute()
