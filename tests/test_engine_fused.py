"""Controllers on the fused decision kernel pick what the numpy path (look-up, then numpy
σ) picks, on the same seed."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from conftest import PAPER
from tvflow.engine import ControllerParams, ObjectiveParams, make_controller
from tvflow.kernels import FlowModel, StepMapOptions

_MODEL: list[FlowModel] = []


def _model() -> FlowModel:
    if not _MODEL:
        _MODEL.append(
            FlowModel(
                dataclasses.replace(PAPER, velocity_factor=9.0),
                mode="map",
                map_options=StepMapOptions(progress=False),
            )
        )
    return _MODEL[0]


class _NumpyPath:
    """The model without its fused kernel: controllers fall back to look-up, then numpy."""

    def __init__(self, model: FlowModel) -> None:
        self._model = model
        self.params = model.params
        self.mode = model.mode

    def trajectories(self, *args, **kwargs):
        return self._model.trajectories(*args, **kwargs)


@pytest.mark.parametrize("method", ["random-search", "best-of-batch"])
@pytest.mark.parametrize("repulsion", [0.0, 0.3])
def test_fused_and_numpy_paths_choose_the_same(method, repulsion):
    rng = np.random.default_rng(4)
    positions = rng.uniform(-30, 30, (9, 2))
    g = np.arange(3) * 10.0 - 10.0
    targets = np.array([[x, y] for x in g for y in g])
    params = ControllerParams(
        method=method,
        required_improvement=0.02,
        durations=(0.4175, 1.67),
        max_candidates=3000,
        batch=1000,
    )
    objective = ObjectiveParams(repulsion_weight=repulsion)
    decisions = []
    for model in (_model(), _NumpyPath(_model())):
        ctl = make_controller(params, model=model, objective=objective, period=1.67, rng=7)
        decisions.append([ctl.propose(positions, targets) for _ in range(2)])
    for fused, ref in zip(*decisions, strict=True):
        assert ref.path is not None
        assert fused.scan_count == ref.scan_count
        np.testing.assert_array_equal(fused.path, ref.path)
        assert fused.accepted_index == ref.accepted_index
        # the fused kernel reads f32 tables (positions within 0.01 nm; V_LJ is steep)
        np.testing.assert_allclose(fused.predicted_objective, ref.predicted_objective, rtol=1e-5)
        np.testing.assert_allclose(fused.predicted_positions, ref.predicted_positions, atol=1e-12)
        assert fused.candidates_evaluated == ref.candidates_evaluated
