"""Building a closed loop from a config file: the engine seam, the rig, the calibration.

The engine (`tvflow.engine`) supplies scenarios and controllers. The hardware layer needs
only what `Proposer` says (`propose(positions, targets)` → `.path`, `.duration`), so it
reaches the engine through the few public names below and nothing else.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ._config import CameraKind, HardwareConfig, HardwareKind, hardware_config
from ._errors import HardwareError, HardwareValueError

ENGINE_NAMES = ("scenario_from_dict", "make_controller", "layout_positions", "make_models")

DEFAULT_SCENARIO = """
[step]
duration = 1.67
[particles]
positions = [[0.0, 0.0]]
[targets]
positions = [[0.0, 0.0]]
"""
"""`tvflow serve` without --scenario: paper flow defaults, 1.67 s, targets from the client."""


def engine():
    """`tvflow.engine`, checked to export what the hardware layer uses."""
    try:
        import tvflow.engine as e
    except ImportError as exc:  # pragma: no cover - the engine ships with tvflow
        raise HardwareError(f"tvflow.engine cannot be imported: {exc}") from exc
    missing = [n for n in ENGINE_NAMES if not hasattr(e, n)]
    if missing:
        raise HardwareError(
            f"tvflow.engine does not export {', '.join(missing)} yet: the closed loop needs "
            "a scenario loader and a controller from it"
        )
    return e


def _toml():
    if sys.version_info >= (3, 11):
        import tomllib
    else:  # pragma: no cover
        import tomli as tomllib
    return tomllib


def read_config(source: str | Path) -> tuple[Any, HardwareConfig]:
    """(scenario, hardware config) from a TOML file: a scenario plus a `[hardware]` table.

    A built-in scenario name works too (all hardware defaults).
    """
    e = engine()
    path = Path(source)
    if not (path.suffix == ".toml" or path.exists()):
        return e.load_scenario(str(source)), hardware_config(None)
    if not path.is_file():
        raise FileNotFoundError(f"no config file {str(path)!r}")
    tomllib = _toml()
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise HardwareValueError(f"{path}: TOML syntax error: {exc}") from None
    hw = hardware_config(data.pop("hardware", None), source=str(path))
    return e.scenario_from_dict(data, source=str(path), name=path.stem), hw


def default_scenario():
    return engine().scenario_from_dict(
        _toml().loads(DEFAULT_SCENARIO), source="<default>", name="default"
    )


@dataclass(frozen=True, eq=False)
class LoopParts:
    """What a scenario gives a closed loop.

    Attributes:
        controller: the engine's controller (a `Proposer`).
        positions: the scenario's initial positions [µm] (N, 2) (the simulated rig's).
        targets: [µm] (N, 2).
        plant_seed: seed material for a simulated rig's randomness.
    """

    controller: Any
    positions: np.ndarray
    targets: np.ndarray
    plant_seed: np.random.SeedSequence


def loop_parts(scenario, *, seed: int | None = None, arch: str = "cpu") -> LoopParts:
    """Controller, initial layout and targets, seeded the way `tvflow simulate` seeds them."""
    e = engine()
    seed = scenario.seed if seed is None else int(seed)
    layout_ss, controller_ss, plant_ss = np.random.SeedSequence(seed).spawn(3)
    rng = np.random.default_rng(layout_ss)
    positions = e.layout_positions(scenario.particles, rng)
    targets = e.layout_positions(scenario.targets, rng)
    model, _ = e.make_models(scenario.flow, scenario.true_flow, mode=scenario.mode, arch=arch)
    controller = e.make_controller(
        scenario.controller,
        model=model,
        objective=scenario.objective,
        period=scenario.period,
        rng=np.random.default_rng(controller_ss),
    )
    return LoopParts(controller, np.asarray(positions, float), np.asarray(targets, float), plant_ss)


def sim_rig(scenario, hw: HardwareConfig, parts: LoopParts, *, arch: str = "cpu"):
    """A `SimMicroscope` for the scenario: its particles, its TRUE flow, its diffusion."""
    from ._render import SimCameraSettings
    from ._sim import SimMicroscope

    seed = hw.sim.seed if hw.sim.seed is not None else int(parts.plant_seed.generate_state(1)[0])
    diffusion = hw.sim.diffusion if hw.sim.diffusion is not None else scenario.plant.diffusion
    return SimMicroscope(
        parts.positions,
        params=scenario.true_flow,
        diffusion=diffusion,
        seed=seed,
        clock=hw.clock,
        camera=SimCameraSettings(shape=hw.sim.shape, pixel_size=hw.sim.pixel_size),
        substep=hw.sim.substep,
        arch=arch,
        exposure=hw.exposure,
    )


def rig_calibration(hw: HardwareConfig, *, sim=None):
    """The calibration `hw.calibration` names: a file, or for a sim "auto" / "true"."""
    from ._calibrate import calibrate_sim
    from ._calibration import Calibration

    if hw.calibration == "auto":
        if sim is None:
            raise HardwareValueError(
                "hardware.calibration = 'auto' works only with --hardware sim; "
                "give a calibration file"
            )
        return calibrate_sim(sim)
    if hw.calibration == "true":
        if sim is None:
            raise HardwareValueError("hardware.calibration = 'true' works only with --hardware sim")
        return sim.true_calibration
    return Calibration.load(hw.calibration)


def real_camera(hw: HardwareConfig):
    """The camera `hw.camera` names, for a real rig."""
    kind = CameraKind(hw.camera or CameraKind.PYLON.value)
    if kind is CameraKind.PYLON:
        from ._pylon import PylonCamera

        return PylonCamera(serial=hw.pylon.serial, exposure=hw.exposure)
    if kind is CameraKind.MICROMANAGER:
        from ._mmcore import MicroManagerCamera

        return MicroManagerCamera(config=hw.micromanager.config, exposure=hw.exposure)
    if kind is CameraKind.MICROMANAGER_DEMO:
        from ._mmcore import MicroManagerCamera

        return MicroManagerCamera.demo(exposure=hw.exposure)
    raise HardwareValueError(f"hardware.camera = {kind.value!r} is not a camera of a real rig")


__all__ = ["HardwareKind", "LoopParts", "engine", "loop_parts", "read_config"]
