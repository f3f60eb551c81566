"""Argument annotations of the Taichi kernels: ndarrays by dtype and dimension.

Imported after `ti.init` like every `_ti_*` module.
"""

import taichi as ti


def ndarrays(dtype) -> tuple:
    """The (1-d, 2-d, 3-d, 4-d) ndarray annotations of `dtype` (a Taichi type)."""
    return tuple(ti.types.ndarray(dtype=dtype, ndim=n) for n in (1, 2, 3, 4))


f64_1, f64_2, f64_3, f64_4 = ndarrays(ti.f64)
"""f64 ndarrays of 1 to 4 dimensions (positions, paths, step-map coefficients)."""
f32_1 = ti.types.ndarray(dtype=ti.f32, ndim=1)
"""f32 1-d ndarray (the scoring kernel's step-map coefficients)."""
i32_1 = ti.types.ndarray(dtype=ti.i32, ndim=1)
"""i32 1-d ndarray (indices, cell lists)."""
i32_3 = ti.types.ndarray(dtype=ti.i32, ndim=3)
"""i32 3-d ndarray (the step maps' grid index, (J, ny, nx))."""
