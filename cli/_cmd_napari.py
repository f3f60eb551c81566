"""`tvflow napari [SCENARIO] [--hardware sim|CONFIG]`: napari with the tvflow dock widget
(`tvflow.napari.LoopWidget`): live frames, beads and scan path, targets drawn by hand."""

from __future__ import annotations

import argparse

from ._flags import add_frames


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "scenario",
        nargs="?",
        default=None,
        help="a scenario or run config for the simulated microscope (default grid3x3-approach)",
    )
    parser.add_argument(
        "--hardware",
        default="sim",
        metavar="sim|CONFIG",
        help="sim (default): the simulated microscope; CONFIG: a tvflow run config for a "
        "rig (its [hardware] camera decides sim or NI-DAQmx; no SCENARIO then)",
    )
    parser.add_argument("--record", default=None, help="write one JSON line per cycle here")
    add_frames(parser, "write the frames")
    parser.add_argument("--max-steps", type=int, default=None, help="override max_steps")


def run(args: argparse.Namespace) -> int:
    from ._cli import UsageError

    try:
        import napari
    except ImportError as exc:
        msg = f"tvflow napari needs napari: pip install 'tvflow[napari]' ({exc})"
        raise UsageError(msg) from None
    from tvflow.napari import LoopWidget

    if args.hardware == "sim":
        config, kind = args.scenario or "grid3x3-approach", "sim"
    else:
        if args.scenario is not None:
            raise UsageError("give either SCENARIO or --hardware CONFIG (it holds the scenario)")
        from ._latency import _kind

        config, kind = args.hardware, _kind(args.hardware)
    viewer = napari.Viewer(title="tvflow")
    widget = LoopWidget(
        viewer,
        config=config,
        hardware=kind,
        record=args.record,
        frames=args.frames,
        max_steps=args.max_steps,
    )
    viewer.window.add_dock_widget(widget, name="tvflow", area="right")
    napari.run()
    widget.stop(wait=30.0)
    return 0
