"""`tvflow serve --port P [--scenario FILE] [--host H] [--token T | --token-file F]`:
decisions for LabVIEW over TCP.

A host other than loopback needs a shared token; an empty host is refused (exit 2). The
scenario file's `[hardware]` table may set `safe_field` and `[hardware.labview]`
(`token`, `token_file`, `max_connections`, `decision_budget`, `max_particles`)."""

from __future__ import annotations

import argparse
import socket
import sys

from ._cli import UsageError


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
    parser.add_argument("--arch", default="cpu", choices=("cpu", "cuda"), help="kernels' arch")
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
    from tvflow.viz import add_rerun_args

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
    wrap=None,
    token: str | None = None,
    hw=None,
    max_connections: int | None = None,
    decision_budget: float | None = None,
) -> int:
    """Serve until Ctrl-C. Prints "listening on HOST:PORT" once it is ready to answer at
    full speed: kernels compiled and step maps built (port 0 picks a free port).

    A port that is out of range, in use or not ours to bind is a usage error (exit 2),
    found before the minutes a step-map build may take.

    `wrap(controller, skip=k)`, if given, wraps the controller (e.g. to log every decision
    to rerun); `skip` is the number of warm-up decisions it should not log.
    """
    from tvflow._safety import safe_field_for, within_safe_field
    from tvflow.core import count
    from tvflow.engine import loop_setup
    from tvflow.hardware import BridgeServer, DecisionService
    from tvflow.hardware._bridge import check_host, check_token
    from tvflow.hardware._validate import positive

    token = check_token(token)
    check_host(host, token=token)  # before any model is built: refuse at once
    port = count("--port", port, lo=0, hi=65535)
    _check_port(host, port)
    if client_timeout is not None:
        positive(client_timeout, "--client-timeout")
    labview = None if hw is None else hw.labview
    if max_connections is None:
        max_connections = 8 if labview is None else labview.max_connections
    if decision_budget is None and labview is not None:
        decision_budget = labview.decision_budget
    safe_field = safe_field_for(hw)
    scenario = within_safe_field(scenario, safe_field)
    # [model] calibrate defaults to "online": every frame teaches the model v.
    parts = loop_setup(scenario, seed=seed, arch=arch, calibrate_default="online")
    controller = parts.controller
    targets = parts.targets if with_targets else None
    print(
        f"tvflow serve: preparing {scenario.controller.method} (kernels, step maps) ...",
        flush=True,
    )
    _warm_up(controller, targets)  # before any wrapper: nothing logs or learns from it
    if parts.calibration is not None:
        from tvflow.engine.calibration import CalibratedProposer

        controller = CalibratedProposer(
            controller, parts.calibration, period=scenario.period, skip=0
        )
    if wrap is not None:
        controller = wrap(controller, skip=0)
    service = DecisionService(
        controller,
        targets=targets,
        scan_length=scenario.flow.scan_length,
        default_duration=scenario.period,
        safe_field=safe_field,
        max_points=100 if labview is None else labview.max_particles,
        **({} if decision_budget is None else {"decision_budget": decision_budget}),
    )
    try:
        server = BridgeServer(
            service,
            host=host,
            port=port,
            client_timeout=client_timeout,
            token=token,
            max_connections=max_connections,
        )
    except OSError as exc:
        raise UsageError(f"cannot listen on {host}:{port}: {exc.strerror or exc}") from None
    h, p = server.address
    print(
        f"tvflow serve: listening on {h}:{p} ({scenario.controller.method}, "
        f"period {scenario.period:g} s)",
        flush=True,
    )
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        print("tvflow serve: stopped", file=sys.stderr)
    finally:
        server.stop()
    return 0


def _check_port(host: str, port: int) -> None:
    """Bind and release (host, port) now, so that a port in use fails in a second."""
    try:
        with socket.create_server((host, port)):
            pass
    except OSError as exc:
        raise UsageError(f"cannot listen on {host}:{port}: {exc.strerror or exc}") from None


def _warm_up(controller, targets) -> None:
    """One throw-away decision: compiles the kernels and builds the step maps of every
    scan duration, which depend on neither the bead count nor the targets."""
    import numpy as np

    goal = np.zeros((1, 2)) if targets is None else np.asarray(targets, dtype=float)
    controller.propose(goal + 1.0, goal)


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
    from tvflow.hardware._bridge import check_host, check_token
    from tvflow.hardware._validate import count, positive

    # refuse bad flags before building anything
    check_host(args.host, token=check_token(token))
    if not 0 <= args.port <= 65535:
        raise ValueError(f"--port must be in 0..65535, got {args.port}")
    positive(args.client_timeout, "--client-timeout")
    if args.decision_budget is not None:
        positive(args.decision_budget, "--decision-budget")
    if args.max_connections is not None:
        count(args.max_connections, "--max-connections", minimum=1)
    from tvflow.viz import rerun_from_args

    with rerun_from_args(args, scenario.name) as rerun:
        return serve(
            scenario,
            host=args.host,
            port=args.port,
            seed=args.seed,
            arch=args.arch,
            client_timeout=args.client_timeout,
            with_targets=with_targets,
            wrap=rerun.proposer,
            token=token,
            hw=hw,
            max_connections=args.max_connections,
            decision_budget=args.decision_budget,
        )
