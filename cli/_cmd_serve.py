"""`tvflow serve --port P [--scenario FILE] [--host H] [--token T | --token-file F]
[--record RUN.jsonl] [--json OUT]`: decisions for LabVIEW over TCP.

The LabVIEW client is a plant (`tvflow.hardware.BridgePlant`) that the one `Runner`
drives, as `simulate` and `run` drive theirs: the same calibration hook, pipeline, rerun
sink, JSONL recorder (`--record`, replayable with `tvflow replay`) and `--json` summary,
written at exit (Ctrl-C, SIGTERM and SIGHUP included; a signal exits 128 + its number).

A host other than loopback needs a shared token; an empty host is refused (exit 2). The
scenario file's `[hardware]` table may set `safe_field` and `[hardware.labview]`
(`token`, `token_file`, `max_connections`, `decision_budget`, `max_particles`)."""

from __future__ import annotations

import argparse
import json
import socket
import sys
from typing import Any

from ._cli import UsageError
from ._flags import add_arch


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--port", type=int, default=5005, help="TCP port (default 5005; 0 = any)")
    parser.add_argument(
        "--host",
        default="127.0.0.1",
        help="interface to bind (default 127.0.0.1, this machine only)",
    )
    parser.add_argument(
        "--scenario",
        default=None,
        help="scenario TOML (flow, objective, controller, targets), as for "
        "`tvflow simulate`; default: paper flow, 1.67 s, targets from the client",
    )
    parser.add_argument("--seed", type=int, default=None, help="controller seed")
    add_arch(parser, "kernels' arch")
    parser.add_argument(
        "--client-timeout",
        type=float,
        default=60.0,
        help="drop a client silent this long [s] (heartbeats keep it)",
    )
    parser.add_argument(
        "--token",
        default=None,
        help='shared secret every client\'s first message must carry as "token" '
        "(required for a non-loopback --host)",
    )
    parser.add_argument(
        "--token-file", default=None, help="read the shared token from this file (first line)"
    )
    parser.add_argument(
        "--max-connections",
        type=int,
        default=None,
        help="concurrent clients (default 8, or [hardware.labview] max_connections)",
    )
    parser.add_argument(
        "--decision-budget",
        type=float,
        default=None,
        help="longest a decision may take [s] before the reply is `error` (default 5)",
    )
    parser.add_argument(
        "--record",
        default=None,
        metavar="RUN.jsonl",
        help="write one JSON line per served frame here (replay it with `tvflow replay`)",
    )
    parser.add_argument(
        "--json", default=None, metavar="OUT", help="write the session's summary here at exit"
    )
    from tvflow._rerun_args import add_rerun_args

    add_rerun_args(parser)


def serve(
    scenario,
    *,
    host: str,
    port: int,
    seed=None,
    arch: str = "cpu",
    client_timeout: float | None = 60.0,
    with_targets: bool = True,
    rerun=None,
    token: str | None = None,
    hw=None,
    max_connections: int | None = None,
    decision_budget: float | None = None,
    record: str | None = None,
    json_out: str | None = None,
) -> int:
    """Serve until Ctrl-C or a signal. Prints "listening on HOST:PORT" once it is ready to
    answer at full speed: kernels compiled and step maps built (port 0 picks a free port).

    A port that is out of range, in use or not ours to bind, or an output that cannot be
    written, is a usage error (exit 2), found before the minutes a step-map build may take.

    Args:
        rerun: a `tvflow.viz.RerunOutput` whose sinks log every served frame; None: none.
        record: the JSONL recording to write (`tvflow replay` re-decides every frame).
        json_out: the summary (`RunSummary.to_dict()`) to write at exit.
    """
    from tvflow._safety import safe_field_for, within_safe_field

    token, port = _check_flags(
        host, port, token=token, client_timeout=client_timeout, outputs=(json_out, record)
    )
    labview = None if hw is None else hw.labview
    safe_field = safe_field_for(hw)
    scenario = within_safe_field(scenario, safe_field)
    print(
        f"tvflow serve: preparing {scenario.controller.method} (kernels, step maps) ...",
        flush=True,
    )
    parts = _warm_parts(scenario, seed=seed, arch=arch, with_targets=with_targets, rerun=rerun)
    targets = parts.targets if with_targets else None
    plant = _bridge_plant(scenario, targets, labview, safe_field, decision_budget)
    if max_connections is None:
        max_connections = 8 if labview is None else labview.max_connections
    server = _server(plant, host, port, token, client_timeout, max_connections)
    runner = _runner(plant, parts, scenario, rerun=rerun, record=record)
    server.start()
    h, p = server.address
    print(
        f"tvflow serve: listening on {h}:{p} ({scenario.controller.method}, "
        f"period {scenario.period:g} s)",
        flush=True,
    )
    from ._cli import RuntimeFault, SignalExit

    try:
        runner.run()
    except SignalExit:
        raise  # exit 128 + signum, once the files below are written
    except KeyboardInterrupt:
        print("tvflow serve: stopped", file=sys.stderr)
    except Exception as exc:  # the session had started: a fault of the run (exit 1)
        raise RuntimeFault(f"{type(exc).__name__}: {exc}") from exc
    finally:
        server.stop()
        if json_out and runner.summary is not None:
            with open(json_out, "w", encoding="utf-8") as fh:
                json.dump(runner.summary.to_dict(), fh, indent=2, allow_nan=False)
    return 0


def _check_flags(host, port, *, token, client_timeout, outputs) -> tuple[str | None, int]:
    """(token, port), refused at once (exit 2) when a flag or an output path is bad."""
    from tvflow.core import count, finite_real, output_path
    from tvflow.hardware import HardwareValueError, check_host, check_token

    token = check_token(token)
    check_host(host, token=token)  # before any model is built: refuse at once
    port = count("--port", port, lo=0, hi=65535)
    _check_port(host, port)
    if client_timeout is not None:
        finite_real(
            "--client-timeout", client_timeout, lo=0.0, lo_open=True, error=HardwareValueError
        )
    for flag, path in zip(("--json", "--record"), outputs, strict=True):
        if path:
            output_path(flag, path)
    return token, port


def _server(plant, host, port, token, client_timeout, max_connections):
    from tvflow.hardware import BridgeServer

    try:
        return BridgeServer(
            plant,
            host=host,
            port=port,
            client_timeout=client_timeout,
            token=token,
            max_connections=max_connections,
        )
    except OSError as exc:
        raise UsageError(f"cannot listen on {host}:{port}: {exc.strerror or exc}") from None


def _bridge_plant(scenario, targets, labview, safe_field, decision_budget):
    """The `BridgePlant` of a served session: the scenario's period and scan, `targets`
    [µm] (None: the client's), the safe field, and `[hardware.labview]`'s limits where
    the config has them (a `decision_budget` [s] given wins)."""
    from tvflow.hardware import BridgePlant

    if decision_budget is None and labview is not None:
        decision_budget = labview.decision_budget
    return BridgePlant(
        period=scenario.period,
        targets=targets,
        scan_length=scenario.flow.scan_length,
        default_duration=scenario.period,
        safe_field=safe_field,
        max_points=100 if labview is None else labview.max_particles,
        **({} if decision_budget is None else {"decision_budget": decision_budget}),
    )


def _warm_parts(scenario, *, seed, arch: str, with_targets: bool, rerun=None):
    """The loop's parts, after a throw-away decision on a twin built from the same seed:
    kernels compiled and step maps built (shared through the flow-model cache), while the
    served controller's random stream starts untouched, as a replay's does. With `rerun`
    (a `RerunOutput` or None), the trajectories it records are compiled for too."""
    from tvflow.engine import loop_setup

    # [model] calibrate defaults to "online": every frame teaches the model v.
    twin = loop_setup(scenario, seed=seed, arch=arch, calibrate_default="online")
    every = (scenario if rerun is None else rerun.prepare(scenario)).run.record_every
    _warm_up(twin.controller, twin.targets if with_targets else None, every)
    return loop_setup(scenario, seed=seed, arch=arch, calibrate_default="online")


def _runner(plant, parts, scenario, *, rerun, record):
    """The one `Runner`, serving: it never stops by itself (no convergence, step or stall
    limit); Ctrl-C, a signal or the server's stop end it."""
    from dataclasses import replace

    from tvflow.engine import MEASURED

    sinks: list = [] if rerun is None else rerun.rig_sinks()
    if record:
        sinks.append(_SessionRecorder(record, scenario, parts, plant))
    run_p = scenario.run if rerun is None else rerun.prepare(scenario).run
    params = replace(
        run_p,
        max_steps=SERVE_MAX_STEPS,
        stop_rms=0.0,
        max_stalled_steps=0,
        timeout=None,
        decision_time=MEASURED,
    )
    # Targets: the client's (or the scenario's), with every frame.
    return parts.runner(  # (warmed in `_warm_parts`, before "listening")
        plant, scenario, None, params=params, sinks=sinks, info={"command": "serve"}, warm_up=False
    )


SERVE_MAX_STEPS = 2**62
"""A served session's step limit: none in practice."""


class _SessionRecorder:
    """`RunRecorder` for a served session, opened at the first frame: its header's scenario
    holds the served targets (the client's), so that `tvflow replay` rebuilds the same
    controller for the same beads; a ``targets`` line before the first step and before
    each step under a new `targets` message holds the client's goal (placement, pairs,
    paths, stages, zones), which the replay hands to the controller as the bridge did."""

    def __init__(self, path: str, scenario, parts, plant) -> None:
        self.path, self.scenario, self.parts, self.plant = path, scenario, parts, plant
        self.recorder: Any = None
        self._served: Any = None  # the targets message noted last

    def on_start(self, start) -> None:
        from dataclasses import replace

        from tvflow.engine import RunRecorder, recording_header

        served = replace(self.scenario, particles=start.observed, targets=start.targets)
        header = recording_header(
            served,
            seed=self.parts.seed,
            mode=self.parts.mode,
            command="serve",
            calibrate="online" if self.parts.calibration is not None else "off",
            pipeline=self.parts.pipeline is not None,
            hardware="labview",
        )
        self.recorder = RunRecorder(self.path, header=header)
        self.recorder.on_start(start)

    def on_step(self, record) -> None:
        if self.recorder is None:
            return
        served = self.plant.served  # the message of this step's frame (observed last)
        if served is not None and served is not self._served:
            self._served = served
            self.recorder.on_targets(
                record.step, served.positions, served.keys, stop_rms=served.stop_rms
            )
        self.recorder.on_step(record)

    def on_end(self, summary) -> None:
        if self.recorder is not None:
            self.recorder.on_end(summary)


def _check_port(host: str, port: int) -> None:
    """Bind and release (host, port) now, so that a port in use fails in a second."""
    try:
        with socket.create_server((host, port)):
            pass
    except OSError as exc:
        raise UsageError(f"cannot listen on {host}:{port}: {exc.strerror or exc}") from None


def _warm_up(controller, targets, record_every: int | None = None) -> None:
    """The step maps of every scan duration (dose) built, and one throw-away decision
    that compiles the kernels (`MapBuilds.warm_up`); neither depends on the bead count or
    the targets. The served controller shares the model and its maps, so that its first
    decision is as fast as the rest, and maps for a new v are then built in the
    background."""
    from tvflow.engine import MapBuilds

    MapBuilds(controller).warm_up(targets, record_every=record_every)


def run(args: argparse.Namespace) -> int:
    from tvflow._rig_setup import default_scenario, read_serve_config
    from tvflow._safety import resolve_token

    hw = None
    if args.scenario is None:
        scenario, with_targets = default_scenario(), False
    else:
        scenario, hw, with_targets = read_serve_config(args.scenario)
    token = resolve_token(
        token=args.token, token_file=args.token_file, labview=None if hw is None else hw.labview
    )
    from tvflow.core import count, finite_real
    from tvflow.hardware import HardwareValueError, check_host, check_token

    # refuse bad flags before building anything
    check_host(args.host, token=check_token(token))
    count("--port", args.port, lo=0, hi=65535)
    positive = {"lo": 0.0, "lo_open": True, "error": HardwareValueError}
    finite_real("--client-timeout", args.client_timeout, **positive)
    if args.decision_budget is not None:
        finite_real("--decision-budget", args.decision_budget, **positive)
    if args.max_connections is not None:
        count("--max-connections", args.max_connections, lo=1, error=HardwareValueError)
    from tvflow._rerun_args import rerun_from_args

    with rerun_from_args(args, scenario.name) as rerun:
        return serve(
            scenario,
            host=args.host,
            port=args.port,
            seed=args.seed,
            arch=args.arch,
            client_timeout=args.client_timeout,
            with_targets=with_targets,
            rerun=rerun,
            token=token,
            hw=hw,
            max_connections=args.max_connections,
            decision_budget=args.decision_budget,
            record=args.record,
            json_out=args.json,
        )
