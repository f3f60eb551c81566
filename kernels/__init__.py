"""Flow model and trajectory kernels (Taichi, on CPU or CUDA).

Nothing here imports Taichi at import time: `FlowModel(...)` initialises it on the arch
the caller names.
"""

from ._model import FlowModel, Mode, Precision
from ._params import Amplitude, FlowParams
from ._runtime import Arch, RuntimeInfo, cuda_available, init

__all__ = [
    "Amplitude",
    "Arch",
    "FlowModel",
    "FlowParams",
    "Mode",
    "Precision",
    "RuntimeInfo",
    "cuda_available",
    "init",
]
