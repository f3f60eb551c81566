"""Taichi initialisation: once per process, by an explicit call, on a named arch."""

from __future__ import annotations

import enum
import os
from dataclasses import dataclass

import numpy as np
from tvflow.core import member


class Arch(str, enum.Enum):
    """Where the kernels run."""

    CPU = "cpu"
    """Taichi's CPU backend (multithreaded)."""
    CUDA = "cuda"
    """An NVIDIA GPU through CUDA (no silent fallback to the CPU)."""


@dataclass(frozen=True)
class RuntimeInfo:
    """What `init` actually started."""

    arch: str
    cpu_threads: int


_state: RuntimeInfo | None = None


def init(arch: str = "cpu", *, cpu_threads: int | None = None) -> RuntimeInfo:
    """Initialise Taichi on `arch` ("cpu" or "cuda"), or confirm it already is.

    Taichi holds one runtime per process, so the first call fixes the arch. A later call
    for another arch raises instead of silently reusing the first. CUDA never falls back
    to the CPU: where there is no CUDA device this raises RuntimeError.
    """
    global _state
    want = member("arch", arch, Arch)
    if _state is not None:
        if _state.arch != want.value:
            raise RuntimeError(
                f"Taichi is already running on {_state.arch!r} in this process; "
                f"cannot also start {want.value!r}. Choose the arch once per process."
            )
        return _state
    import taichi as ti

    threads = cpu_threads or os.cpu_count() or 1
    kwargs = {
        "arch": ti.cpu if want is Arch.CPU else ti.cuda,
        "enable_fallback": False,
        "offline_cache": True,
        "log_level": ti.WARN,
        "cpu_max_num_threads": threads,
        # Kernels take explicit dtypes; this only affects untyped Python literals.
        "default_fp": ti.f64,
        "default_ip": ti.i32,
    }
    from ._progress import Waiting

    try:
        with Waiting(f"starting Taichi on {want.value!r}"):
            ti.init(**kwargs)
    except RuntimeError as exc:
        raise RuntimeError(f"cannot start Taichi on {want.value!r}: {exc}") from exc
    _state = RuntimeInfo(arch=want.value, cpu_threads=threads if want is Arch.CPU else 0)
    return _state


def running() -> RuntimeInfo | None:
    """The running Taichi runtime, or None before `init`."""
    return _state


def shutdown() -> None:
    """Finalise Taichi, which writes its offline cache of compiled kernels; forget the arch.

    Taichi saves the kernels it compiled only when its program is finalised, normally at
    interpreter exit. A process that is killed rather than exited (a Ray worker) must call
    this first, or the next process compiles them again. Flow models built before are
    unusable afterwards; a later `init` starts a fresh runtime.
    """
    global _state
    if _state is None:
        return
    import taichi as ti

    ti.reset()
    _state = None


def current() -> RuntimeInfo | None:
    """The running Taichi runtime, or None before `init`."""
    return _state


def cuda_available() -> bool:
    """Whether a CUDA device can be used, without initialising Taichi on it."""
    if _state is not None:
        return _state.arch == Arch.CUDA.value
    import ctypes.util

    return ctypes.util.find_library("cuda") is not None


def to_device(array, dtype=None):
    """A Taichi ndarray holding a copy of `array`, on the running arch.

    Args:
        array: the values, any shape.
        dtype: NumPy float64, float32 or int32 to convert to first; None keeps the array's
            own (int32 and float32 stay so, anything else becomes f64).
    """
    import taichi as ti

    a = np.ascontiguousarray(array, dtype=dtype)
    kind = {np.dtype(np.int32): ti.i32, np.dtype(np.float32): ti.f32}.get(a.dtype, ti.f64)
    nd = ti.ndarray(dtype=kind, shape=a.shape)
    nd.from_numpy(a)
    return nd


def to_host(array) -> np.ndarray:
    """A NumPy copy of a Taichi ndarray (`to_device`'s inverse)."""
    return np.asarray(array.to_numpy())
