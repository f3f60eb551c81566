"""Config files of `tvflow run` and `tvflow serve`: a scenario plus a `[hardware]` table,
and the simulated rig a scenario describes.

This is command-line wiring: it joins the engine (scenarios, `loop_setup`) and the
hardware (config, `SimMicroscope`), which know nothing of each other.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

DEFAULT_SCENARIO = """
[step]
duration = 1.67
[particles]
positions = [[0.0, 0.0]]
[targets]
positions = [[0.0, 0.0]]
"""
"""`tvflow serve` without --scenario: paper flow defaults, 1.67 s, targets from the client."""


def _toml():
    if sys.version_info >= (3, 11):
        import tomllib
    else:  # pragma: no cover
        import tomli as tomllib
    return tomllib


def read_config(source: str | Path) -> tuple[Any, Any]:
    """(scenario, `HardwareConfig`) from a TOML file: a scenario plus a `[hardware]` table.

    A built-in scenario name works too (all hardware defaults).
    """
    from tvflow.engine import load_scenario, scenario_from_dict
    from tvflow.hardware import hardware_config

    path = Path(source)
    if not (path.suffix == ".toml" or path.exists()):
        return load_scenario(str(source)), hardware_config(None)
    data = _read_toml(path)
    hw = hardware_config(data.pop("hardware", None), source=str(path))
    return scenario_from_dict(data, source=str(path), name=path.stem), hw


def read_serve_config(source: str | Path) -> tuple[Any, Any, bool]:
    """As `read_config`, for a decision server: (scenario, `HardwareConfig`, has_targets).

    Positions come over the wire, so `[particles]` is not needed, and `[targets]` is
    optional (the client may send them). A missing section is filled in with the other
    one (or one bead at the origin) only so that the scenario validates; `has_targets`
    says whether the file gave targets.
    """
    from tvflow.engine import load_scenario, scenario_from_dict
    from tvflow.hardware import hardware_config

    path = Path(source)
    if not (path.suffix == ".toml" or path.exists()):
        return load_scenario(str(source)), hardware_config(None), True
    data = _read_toml(path)
    hw = hardware_config(data.pop("hardware", None), source=str(path))
    has_targets = "targets" in data
    placeholder = _toml().loads(DEFAULT_SCENARIO)["targets"]
    if "particles" not in data:
        data["particles"] = data.get("targets", placeholder)
    if "targets" not in data:
        data["targets"] = data["particles"]
    return scenario_from_dict(data, source=str(path), name=path.stem), hw, has_targets


def _read_toml(path: Path) -> dict:
    from tvflow.hardware import HardwareValueError

    if not path.is_file():
        raise FileNotFoundError(f"no config file {str(path)!r}")
    tomllib = _toml()
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise HardwareValueError(f"{path}: TOML syntax error: {exc}") from None


def default_scenario():
    """The scenario `tvflow serve` uses without --scenario."""
    from tvflow.engine import scenario_from_dict

    return scenario_from_dict(_toml().loads(DEFAULT_SCENARIO), source="<default>", name="default")


def sim_rig(scenario, hw, setup, *, arch: str = "cpu"):
    """A `SimMicroscope` for the scenario: its particles, its TRUE flow, its diffusion,
    its beads' size and excluded volume (`[particles] radius`, `radius_sd`, `[run]
    excluded_volume`).

    Args:
        scenario: the scenario.
        hw: the `HardwareConfig` (`[hardware.sim]`, clock, exposure).
        setup: the engine's `LoopSetup` (initial positions, the plant's seed).
    """
    from tvflow.hardware import SimCameraSettings, SimMicroscope

    seed = hw.sim.seed if hw.sim.seed is not None else int(setup.plant_seed.generate_state(1)[0])
    diffusion = hw.sim.diffusion if hw.sim.diffusion is not None else scenario.plant.diffusion
    return SimMicroscope(
        setup.positions,
        params=scenario.true_flow,
        diffusion=diffusion,
        seed=seed,
        clock=hw.clock,
        camera=SimCameraSettings(shape=hw.sim.shape, pixel_size=hw.sim.pixel_size),
        substep=hw.sim.substep,
        arch=arch,
        exposure=hw.exposure,
        frame_delay=hw.sim.frame_delay_s,
        stuck=setup.stuck,
        excluded_volume=scenario.plant.excluded_volume,
        radius=scenario.plant.radius,
        radius_sd=scenario.plant.radius_sd,
    )
