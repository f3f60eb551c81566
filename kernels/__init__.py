"""Flow model and trajectory kernels (Taichi, on CPU or CUDA).

Nothing here imports Taichi at import time: `FlowModel(...)` initialises it on the arch
the caller names.
"""

from ._contacts import ContactRule, advance_with_contacts, bead_radii, resolve_contacts
from ._decide import SCORE_PARTICLES_MAX, CandidateScores
from ._model import FlowModel, Mode, Precision
from ._params import Amplitude, FlowParams
from ._pinned import PinnedFlow, choose_stuck
from ._progress import ProgressCallback, ProgressEvent, set_progress_callback
from ._runtime import Arch, RuntimeInfo, cuda_available, init, shutdown
from ._stepmap import StepMap, StepMapOptions
from ._stepmap_disk import clear_step_map_cache, default_cache_dir

__all__ = [
    "SCORE_PARTICLES_MAX",
    "Amplitude",
    "Arch",
    "CandidateScores",
    "ContactRule",
    "FlowModel",
    "FlowParams",
    "Mode",
    "PinnedFlow",
    "Precision",
    "ProgressCallback",
    "ProgressEvent",
    "RuntimeInfo",
    "StepMap",
    "StepMapOptions",
    "advance_with_contacts",
    "bead_radii",
    "choose_stuck",
    "clear_step_map_cache",
    "cuda_available",
    "default_cache_dir",
    "init",
    "resolve_contacts",
    "set_progress_callback",
    "shutdown",
]
