"""Input checks shared by every layer: finite reals in a range, counts and point arrays.

Part of `tvflow.core` (numpy only), so that `tvflow.kernels`, `tvflow.engine`,
`tvflow.hardware` and the command line can all use it without breaking the import
directions. Every error is a `ValueError` subclass (`ValidationError` by default; pass
`error=` to raise a package's own subclass, e.g. `HardwareValueError`) whose message names
the field and shows the bad value as plain text: ``nan``, not ``np.float64(nan)``.
`did_you_mean` is the one "did you mean" hint for a misspelt key or name.

    finite_real("period", 1.67, lo=0, lo_open=True)    -> 1.67
    count("max_candidates", 10**12, lo=1, hi=10**7)    -> ValidationError: max_candidates
        must be an integer in [1, 10000000], got 1000000000000
    flag("keep_out", 1)                                -> ValidationError: keep_out must
        be true or false, got 1
    points("targets", [[0, 0], [10, 0]])               -> float64 array, shape (2, 2)

`COORDINATE_LIMIT_UM` is the documented physical range of any coordinate in the sample
plane: a few millimetres, far beyond any camera field, so a value past it is a unit or
sign mistake, not a position.
"""

from __future__ import annotations

import difflib
import math
import numbers
import os
import reprlib
import tempfile
from collections.abc import Callable, Iterable, Sequence
from enum import Enum
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from ._errors import TvflowValueError

__all__ = [
    "COORDINATE_LIMIT_UM",
    "ValidationError",
    "count",
    "did_you_mean",
    "finite_real",
    "flag",
    "indices",
    "member",
    "output_path",
    "plain",
    "points",
]

E = TypeVar("E", bound=Enum)

COORDINATE_LIMIT_UM = 5000.0
"""|x|, |y| [µm] of any position, target or path centre: 5 mm, past every field of view."""


class ValidationError(TvflowValueError):
    """A value outside its documented domain: wrong type, not finite, out of range, bad shape."""


_repr = reprlib.Repr()
_repr.maxlist = _repr.maxtuple = 6
_repr.maxstring = 200
_repr.maxother = 60


def plain(value: Any) -> str:
    """`value` as a user reads it: ``nan``, ``1.5``, ``True``, ``'abc'``, ``[1, 2, ...]``.

    numpy scalars print as the Python number they hold (``np.float64(nan)`` → ``nan``),
    numpy arrays as a short list, long containers and strings are shortened.
    """
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, np.ndarray):
        if value.size > 12:
            return f"an array of shape {value.shape}"
        value = value.tolist()
    if isinstance(value, float):
        return repr(value)  # 'nan', 'inf', '-0.5', '1e+300'
    return _repr.repr(value)


def _bound(x: float) -> str:
    return "inf" if x == math.inf else "-inf" if x == -math.inf else f"{x:g}"


def _range_text(lo: float, hi: float, lo_open: bool, hi_open: bool) -> str:
    if lo == -math.inf and hi == math.inf:
        return "finite"
    if hi == math.inf:
        return f"{'>' if lo_open else '>='} {_bound(lo)}"
    if lo == -math.inf:
        return f"{'<' if hi_open else '<='} {_bound(hi)}"
    return f"in {'(' if lo_open else '['}{_bound(lo)}, {_bound(hi)}{')' if hi_open else ']'}"


def _not_a(kind: str, value: Any) -> str:
    if isinstance(value, (bool, np.bool_)):
        return f"must be {kind}, got {plain(value)} (a boolean)"
    if isinstance(value, (str, bytes)):
        return f"must be {kind}, got the text {plain(value)}"
    return f"must be {kind}, got {plain(value)}"


def finite_real(
    name: str,
    value: Any,
    *,
    lo: float = -math.inf,
    hi: float = math.inf,
    lo_open: bool = False,
    hi_open: bool = False,
    unit: str = "",
    error: type[ValueError] = ValidationError,
) -> float:
    """`value` as a finite float in the range [lo, hi] (bounds exclusive where `*_open`).

    Booleans are refused (``True`` is not a number of seconds); numpy scalars are accepted.
    `unit` (e.g. ``"s"``, ``"µm"``) is appended to the bounds in the message.
    """
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        raise error(f"{name} {_not_a('a number', value)}")
    try:
        v = float(value)
    except OverflowError:  # an integer beyond any float
        raise error(f"{name} must be finite, got {plain(value)}") from None
    if not math.isfinite(v):
        raise error(f"{name} must be finite, got {plain(v)}")
    if (v <= lo if lo_open else v < lo) or (v >= hi if hi_open else v > hi):
        suffix = f" {unit}" if unit else ""
        raise error(
            f"{name} must be {_range_text(lo, hi, lo_open, hi_open)}{suffix}, got {plain(value)}"
        )
    return v


def flag(name: str, value: Any, *, error: type[ValueError] = ValidationError) -> bool:
    """`value` as a bool: True or False (numpy's too); numbers and text refused."""
    if not isinstance(value, (bool, np.bool_)):
        raise error(f"{name} {_not_a('true or false', value)}")
    return bool(value)


def count(
    name: str,
    value: Any,
    *,
    lo: int = 0,
    hi: int | None = None,
    error: type[ValueError] = ValidationError,
) -> int:
    """`value` as an int in [lo, hi] (`hi=None`: no upper bound). Booleans and floats refused."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Integral):
        raise error(f"{name} {_not_a('an integer', value)}")
    v = int(value)
    if v < lo or (hi is not None and v > hi):
        want = f"an integer >= {lo}" if hi is None else f"an integer in [{lo}, {hi}]"
        raise error(f"{name} must be {want}, got {v}")
    return v


def indices(
    name: str,
    value: Any,
    *,
    size: int | None = None,
    error: type[ValueError] = ValidationError,
) -> tuple[int, ...]:
    """`value` (a list of integers) as a tuple of distinct indices in [0, size) (`size=None`:
    any >= 0), in the order given; a duplicate, a negative or an out-of-range index is named.

        indices("run.stuck", [0, 9], size=9)  -> ValidationError: run.stuck must hold
            indices in [0, 8] (9 particles), got 9 at position 1
    """
    if isinstance(value, (str, bytes)) or not isinstance(value, Iterable):
        raise error(f"{name} must be a list of particle indices, got {plain(value)}")
    out: list[int] = []
    hi = None if size is None else size - 1
    for k, v in enumerate(list(value)):
        if isinstance(v, (bool, np.bool_)) or not isinstance(v, numbers.Integral):
            raise error(f"{name} {_not_a('a list of integers', v)} at position {k}")
        i = int(v)
        if i < 0 or (hi is not None and i > hi):
            want = ">= 0" if hi is None else f"in [0, {hi}] ({size} particles)"
            raise error(f"{name} must hold indices {want}, got {i} at position {k}")
        if i in out:
            raise error(f"{name} must not repeat an index, got {i} twice")
        out.append(i)
    return tuple(out)


def _shape_text(shape: Sequence[int | None]) -> str:
    letters = iter("MNKL")
    dims = [next(letters) if d is None else str(d) for d in shape]
    return "(" + ", ".join(dims) + ("," if len(dims) == 1 else "") + ")"


def points(
    name: str,
    value: Any,
    *,
    shape: Sequence[int | None] = (None, 2),
    max_abs: float | None = COORDINATE_LIMIT_UM,
    min_rows: int = 0,
    max_rows: int | None = None,
    what: str = "",
    error: type[ValueError] = ValidationError,
) -> np.ndarray:
    """A C-contiguous float64 copy of `value`, checked for shape, finiteness and magnitude.

    Args:
        shape: the wanted shape; ``None`` for a free dimension. Default (M, 2): [x, y] rows
            in µm. An empty 1-D input (``[]``) is read as zero rows.
        max_abs: every entry must satisfy |v| <= max_abs (default `COORDINATE_LIMIT_UM`;
            ``None`` for no bound).
        min_rows: the fewest rows (first dimension) accepted.
        max_rows: the most rows accepted; None: no bound.
        what: a few words for the message, e.g. ``"[x, y] positions in µm"``.
    """
    about = f" ({what})" if what else ""
    want = _shape_text(shape)
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise error(f"{name} must be a numeric array of shape {want}{about}: {exc}") from None
    if arr.ndim == 1 and arr.size == 0 and len(shape) > 1 and shape[0] is None:
        tail = tuple(0 if d is None else d for d in shape[1:])
        arr = arr.reshape((0, *tail))
    fits = arr.ndim == len(shape) and all(
        d is None or d == n for d, n in zip(shape, arr.shape, strict=True)
    )
    if not fits:
        raise error(f"{name} must have shape {want}{about}, got shape {arr.shape}")
    if arr.ndim and arr.shape[0] < min_rows:
        raise error(f"{name} must have at least {min_rows} row(s), got {arr.shape[0]}")
    if arr.ndim and max_rows is not None and arr.shape[0] > max_rows:
        raise error(f"{name} must have at most {max_rows} row(s), got {arr.shape[0]}")
    bad = ~np.isfinite(arr)
    if bad.any():
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        raise error(f"{name} must be finite, got {plain(arr[idx])} at {list(idx)}")
    if max_abs is not None and arr.size:
        big = np.abs(arr) > max_abs
        if big.any():
            idx = tuple(int(i) for i in np.argwhere(big)[0])
            limit = " µm (the coordinate limit)" if max_abs == COORDINATE_LIMIT_UM else ""
            raise error(
                f"{name} must lie within ±{max_abs:g}{limit}, got {plain(arr[idx])} at {list(idx)}"
            )
    return np.ascontiguousarray(arr)


def output_path(
    name: str, path: str | os.PathLike, *, error: type[ValueError] = ValidationError
) -> Path:
    """`path` as a file this process can write, checked before any work starts.

    Missing parent folders are created (as the outputs always were); then a probe file
    is created and removed in the folder, which is the only test that also holds for root
    and for read-only mounts. Refused: a folder, a path through a file, a folder that
    cannot be made or written. The file itself is not created.
    """
    p = Path(path).expanduser()
    if str(path) == "" or p.is_dir():
        raise error(f"{name} {str(path)!r} is a folder, not a file")
    folder = p.parent
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        raise error(f"{name} {str(path)!r}: {str(folder)!r} is not a folder") from None
    except OSError as exc:
        raise error(f"{name} {str(path)!r}: cannot make the folder: {exc.strerror}") from None
    if p.exists() and not os.access(p, os.W_OK):
        raise error(f"{name} {str(path)!r}: the file exists and is read-only")
    try:
        with tempfile.NamedTemporaryFile(dir=folder, prefix=".tvflow-probe-"):
            pass
    except OSError as exc:
        raise error(
            f"{name} {str(path)!r}: cannot write in {str(folder)!r}: {exc.strerror}"
        ) from None
    return p


def did_you_mean(
    name: Any,
    choices: Iterable[Any],
    *,
    cutoff: float = 0.6,
    show: Callable[[str], str] | None = None,
) -> str:
    """The hint for a misspelt `name`: `` (did you mean 'x'?)`` with the closest of
    `choices` (any iterable of strings), or "" when none is close.

        f"unknown key {key!r}{did_you_mean(key, allowed)}; allowed: ..."

    Args:
        name: what was written (a key, a name, a file name).
        choices: what would have been accepted.
        cutoff: the least `difflib` similarity in [0, 1] that counts as close.
        show: how the match is shown (default: as itself), e.g. joined to a folder.
    """
    near = difflib.get_close_matches(str(name), sorted(str(c) for c in choices), n=1, cutoff=cutoff)
    if not near:
        return ""
    return f" (did you mean {(show(near[0]) if show else near[0])!r}?)"


def member(
    name: str, value: Any, enum_type: type[E], *, error: type[ValueError] = ValidationError
) -> E:
    """`value` as a member of `enum_type` (by value), else `error` naming `name`, the
    accepted values and the closest one:
    ``mode must be one of 'exact', 'table', 'map', got 'mapp' (did you mean 'map'?)``."""
    try:
        return enum_type(value)
    except (ValueError, TypeError):
        values = [str(m.value) for m in enum_type]  # type: ignore[attr-defined]
        listed = ", ".join(repr(v) for v in values)
        hint = did_you_mean(value, values) if isinstance(value, str) else ""
        raise error(f"{name} must be one of {listed}, got {plain(value)}{hint}") from None
