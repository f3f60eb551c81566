"""`tvflow serve --port P [--scenario FILE] [--host H]`: decisions for LabVIEW over TCP."""

from __future__ import annotations

import argparse
import sys
import threading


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
) -> int:
    """Serve until Ctrl-C; prints the bound address first (port 0 picks one).

    `wrap(controller, skip=k)`, if given, wraps the controller (e.g. to log every decision
    to rerun); `skip` is the number of warm-up decisions it should not log.
    """
    from tvflow.engine import loop_setup
    from tvflow.hardware import BridgeServer, DecisionService

    parts = loop_setup(scenario, seed=seed, arch=arch)
    controller = parts.controller
    if wrap is not None:
        # warm_up makes one throw-away decision when the targets are known
        controller = wrap(controller, skip=1 if with_targets else 0)
    service = DecisionService(
        controller,
        targets=parts.targets if with_targets else None,
        scan_length=scenario.flow.scan_length,
        default_duration=scenario.period,
    )
    server = BridgeServer(service, host=host, port=port, client_timeout=client_timeout)
    h, p = server.address
    print(
        f"tvflow serve: listening on {h}:{p} ({scenario.controller.method}, "
        f"period {scenario.period:g} s)",
        flush=True,
    )
    # Compile and tabulate while the first client connects (its frame waits on the lock).
    threading.Thread(target=service.warm_up, name="tvflow-warm-up", daemon=True).start()
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        print("tvflow serve: stopped", file=sys.stderr)
    finally:
        server.stop()
    return 0


def run(args: argparse.Namespace) -> int:
    from tvflow._rig_setup import default_scenario, read_config

    if args.scenario is None:
        scenario, with_targets = default_scenario(), False
    else:
        scenario, _ = read_config(args.scenario)
        with_targets = True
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
        )
