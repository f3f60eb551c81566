"""Building the controller's flow model and the plant's true one from parameters."""

from __future__ import annotations

from dataclasses import replace

from tvflow.kernels import FlowParams, Mode

DEFAULT_MODE = Mode.MAP.value
"""How engine models evaluate trajectories unless told otherwise ("exact", "table", "map").

"map" (the whole step tabulated once per scan count, ≤ 1 nm from scan by scan) makes a
decision over 10⁵ candidates take milliseconds; the plant always moves scan by scan.
"""


def true_flow_params(
    flow: FlowParams, *, velocity_factor: float | None = None, amplitude: str | None = None
) -> FlowParams:
    """The plant's flow parameters: the model's, with another v or amplitude if given."""
    changes: dict[str, object] = {}
    if velocity_factor is not None:
        changes["velocity_factor"] = velocity_factor
    if amplitude is not None:
        changes["amplitude"] = amplitude
    return replace(flow, **changes) if changes else flow  # type: ignore[arg-type]


def make_models(
    flow: FlowParams,
    true_flow: FlowParams | None = None,
    *,
    mode: str | None = None,
    arch: str = "cpu",
):
    """(controller model, plant model); one shared instance when mode and parameters agree.

    The plant always moves particles scan by scan: where the controller predicts with the
    tabulated step map ("map"), the plant uses the per-scan table ("table") instead.

    Args:
        flow: the controller's flow parameters.
        true_flow: the plant's; None = the same as `flow`.
        mode: "exact", "table" or "map"; None = `DEFAULT_MODE`.
        arch: "cpu" or "cuda" (Taichi is initialised once per process).
    """
    mode = DEFAULT_MODE if mode is None else mode
    model = flow_model(flow, mode=mode, arch=arch)
    plant_mode = Mode.TABLE.value if mode == Mode.MAP.value else mode
    true_flow = flow if true_flow is None else true_flow
    if true_flow == flow and plant_mode == mode:
        return model, model
    return model, flow_model(true_flow, mode=plant_mode, arch=arch)


_MODELS: dict[tuple, object] = {}


def flow_model(flow: FlowParams, *, mode: str, arch: str = "cpu"):
    """A `FlowModel`, shared per (parameters, mode, arch) within the process.

    Reusing one instance keeps its tables (and, in "map" mode, its step maps, which take
    seconds to build per scan count) across runs.
    """
    from tvflow.kernels import FlowModel

    key = (flow, mode, arch)
    if key not in _MODELS:
        _MODELS[key] = FlowModel(flow, arch=arch, mode=mode)
    return _MODELS[key]


def clear_flow_models() -> None:
    """Forget this process's shared flow models (before `tvflow.kernels.shutdown`)."""
    _MODELS.clear()
