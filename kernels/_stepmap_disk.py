"""The disk cache of step maps: one ``stepmap-<key>.npz`` per map, keyed by a digest of
everything that changes Φ and of the format version.

Files are written then renamed, so a reader (another worker of a sweep) sees no file or a
whole one; a damaged file, or one of another format, is rebuilt, never read.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import uuid
from dataclasses import asdict
from pathlib import Path

import numpy as np

from ._stepmap import MapConstants, StepMap, StepMapOptions

FORMAT_VERSION = 4
"""Bumped whenever the build or the stored layout changes: older files are never read."""
_NOT_IN_KEY = ("cache_dir", "disk_cache", "progress", "memory_limit_mb")
"""`StepMapOptions` fields that do not change Φ."""


def default_cache_dir() -> Path:
    """``$TVFLOW_CACHE_DIR/stepmaps`` if set, else ``~/.cache/tvflow/stepmaps``."""
    root = os.environ.get("TVFLOW_CACHE_DIR")
    base = Path(root) if root else Path.home() / ".cache" / "tvflow"
    return base / "stepmaps"


def clear_step_map_cache(cache_dir: str | os.PathLike | None = None) -> int:
    """Delete cached step maps; returns how many files were removed."""
    folder = Path(cache_dir) if cache_dir else default_cache_dir()
    removed = 0
    if folder.is_dir():
        for f in folder.glob("stepmap-*.npz"):
            f.unlink()
            removed += 1
    return removed


def map_key(options: StepMapOptions, constants: MapConstants, scan_count: int) -> str:
    """Digest of everything that changes Φ_n (and of the format version), 24 hex digits."""
    o = asdict(options)
    for name in _NOT_IN_KEY:
        o.pop(name)
    doc = {"format": FORMAT_VERSION, "scan_count": scan_count, **o}
    doc.update(constants.field_doc())
    return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()[:24]


def map_path(options: StepMapOptions, key: str) -> Path:
    """The file of the map with digest `key` in the options' cache folder."""
    folder = Path(options.cache_dir) if options.cache_dir else default_cache_dir()
    return folder / f"stepmap-{key}.npz"


def load_map(f: Path, scan_count: int) -> StepMap | None:
    """The map stored in file f, or None where there is none of this format (or it is
    damaged)."""
    if not f.is_file():
        return None
    try:
        with np.load(f, allow_pickle=False) as z:
            info = json.loads(str(z["info"]))
            if info.get("format") != FORMAT_VERSION:
                return None
            return StepMap(scan_count, z["coefficients"], z["grids"], z["index"], z["meta"], info)
    except (OSError, ValueError, KeyError):
        return None  # a damaged cache file is rebuilt


def save_map(f: Path, m: StepMap) -> None:
    """Write map m to file f; a read-only or full cache folder only costs a rebuild."""
    # Write-then-rename: a reader (another worker of a sweep) sees no file or a whole
    # one; two builders of the same map each write their own temporary file, and the
    # last rename wins with identical contents. A failed write leaves nothing behind.
    tmp = f.with_suffix(f".{os.getpid()}-{uuid.uuid4().hex[:8]}.tmp.npz")
    try:
        f.parent.mkdir(parents=True, exist_ok=True)
        np.savez(
            tmp,
            coefficients=m.coefficients,
            grids=m.grids,
            index=m.index,
            meta=m.meta,
            info=json.dumps(m.info),
        )
        os.replace(tmp, f)
    except BaseException as exc:
        with contextlib.suppress(OSError):
            tmp.unlink(missing_ok=True)
        if not isinstance(exc, OSError):
            raise
        # a read-only cache folder only costs a rebuild next time
