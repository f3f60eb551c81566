"""Hypothesis strategies for scenario + `[hardware]` config files (tests and benchmarks).

`config_texts()` draws TOML documents over the real schema (every section and key the
loaders know, plus misspelt and unknown ones) with values of every TOML type: huge,
negative, zero, non-finite and fractional numbers, strings, booleans, arrays (ragged,
nested, empty) and tables where a value belongs. `check_config` runs the command line's
loader on one and states the invariant: a valid config, or a `ValueError` /
`FileNotFoundError` with a message (exit 2), never any other exception (a traceback).
"""

from __future__ import annotations

import math
from dataclasses import fields
from typing import Any

from hypothesis import strategies as st


def _schema() -> dict[str, list[str]]:
    from tvflow.engine._scenario_reader import SCENARIO_FIELDS as _SECTIONS
    from tvflow.engine._scenario_reader import TOP_FIELDS as _TOP
    from tvflow.hardware._config import (
        HardwareConfig,
        LabviewConfig,
        NidaqConfig,
        SimConfig,
    )
    from tvflow.hardware._faults import SimFaults

    schema = {name: sorted(keys) for name, keys in _SECTIONS.items()}
    schema[""] = sorted(k for k in _TOP if k not in _SECTIONS)
    schema["hardware"] = sorted(f.name for f in fields(HardwareConfig))
    schema["hardware.sim"] = sorted(f.name for f in fields(SimConfig))
    schema["hardware.sim.faults"] = sorted(f.name for f in fields(SimFaults))
    schema["hardware.labview"] = sorted(f.name for f in fields(LabviewConfig))
    schema["hardware.nidaq"] = sorted(f.name for f in fields(NidaqConfig))
    for layout in ("particles", "targets"):
        schema[f"{layout}.random"] = ["count", "window", "min_distance"]
        schema[f"{layout}.grid"] = ["rows", "cols", "spacing", "centre"]
    return schema


def _toml_string(s: str) -> str:
    out = []
    for ch in s:
        if ch in '"\\':
            out.append("\\" + ch)
        elif ord(ch) < 0x20 or ord(ch) == 0x7F:
            out.append(f"\\u{ord(ch):04x}")
        elif 0xD800 <= ord(ch) <= 0xDFFF:
            out.append("?")
        else:
            out.append(ch)
    return '"' + "".join(out) + '"'


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return _toml_string(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_toml_string(k)} = {_toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(type(v))


_scalars = st.one_of(
    st.integers(-3, 12),
    st.integers(-(2**63), 2**63 - 1),
    st.sampled_from([0, 1, 2, 10**7, 10**12]),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, -1.0, 0.5, 1.67, 1e9, 1e20, 1e-300]),
    st.booleans(),
    st.text(max_size=6),
    st.sampled_from(["sim", "auto", "map", "table", "best-of-batch", "random-search", ""]),
)
_pairs = st.lists(st.floats(-100, 100), min_size=2, max_size=2)
_values = st.one_of(
    _scalars,
    _pairs,
    st.lists(_pairs, max_size=5),
    st.lists(st.floats(allow_nan=True, allow_infinity=True), max_size=5),
    st.lists(_scalars, max_size=4),
    st.lists(st.lists(_scalars, max_size=3), max_size=3),  # ragged, nested
    st.dictionaries(st.text(max_size=4), _scalars, max_size=2),
    st.sampled_from([[1e13, 0.0], [[1e9, 1e20]], [-1e9, -1e9, 1e9, 1e9], [[0, 0]] * 200]),
)


BASE: dict[str, dict[str, Any]] = {
    "": {"seed": 4},
    "flow": {"velocity_factor": 3.0},
    "step": {"duration": 0.5},
    "model": {"mode": "table"},
    "controller": {
        "method": "best-of-batch",
        "window": [-20.0, -20.0, 20.0, 20.0],
        "max_candidates": 16,
        "batch": 16,
    },
    "particles": {"positions": [[-6.0, 3.0], [7.0, -4.0]]},
    "targets": {"positions": [[0.0, 0.0], [10.0, 0.0]]},
    "run": {"max_steps": 2, "stop_rms": 0.0},
    "hardware": {"calibration": "auto", "safe_field": [-30.0, -30.0, 30.0, 30.0]},
    "hardware.sim": {"shape": [320, 320]},
}
"""A valid config; `config_texts` mutates it about half of the time."""


def _emit(doc: dict[str, dict]) -> str:
    lines = [f"{k} = {_toml_value(v)}" for k, v in doc.get("", {}).items()]
    for name, table in doc.items():
        if name:
            lines.append(f"[{name}]")
            lines += [f"{k} = {_toml_value(v)}" for k, v in table.items()]
    return "\n".join(lines) + "\n"


@st.composite
def config_texts(draw) -> str:
    """One config document: a mutated valid config, or sections of the schema with
    drawn keys and values."""
    schema = _schema()
    if draw(st.booleans()):
        doc = {name: dict(table) for name, table in BASE.items()}
        for _ in range(draw(st.integers(0, 3))):
            name = draw(st.sampled_from(sorted(schema)))
            key = draw(st.sampled_from(schema[name]))
            table = doc.setdefault(name, {})
            if draw(st.integers(0, 4)) == 0:
                table.pop(key, None)
            else:
                table[key] = draw(_values)
        return _emit(doc)
    names = sorted(schema)
    chosen = draw(st.lists(st.sampled_from(names), max_size=7, unique=True))
    lines = []
    if "" in chosen:
        for key in draw(st.lists(st.sampled_from(schema[""]), max_size=3, unique=True)):
            lines.append(f"{key} = {_toml_value(draw(_values))}")
    for name in chosen:
        if not name:
            continue
        lines.append(f"[{name}]")
        keys = draw(st.lists(st.sampled_from(schema[name]), max_size=4, unique=True))
        if draw(st.integers(0, 5)) == 0:
            keys.append(draw(st.sampled_from(["unknown", "windwo", "perod", "seed "])).strip())
        for key in dict.fromkeys(keys):
            lines.append(f"{key} = {_toml_value(draw(_values))}")
    if draw(st.integers(0, 9)) == 0:  # now and then broken TOML
        lines.append(draw(st.sampled_from(["[flow", "x = ", "= 3", "[[run]]", "a.b = 1"])))
    return "\n".join(lines) + "\n"


def check_config(path: str) -> str:
    """Load one config as `tvflow run` does; "valid" or "refused" (a ValueError with a
    message, which the command line turns into exit 2). Any other exception propagates."""
    from tvflow._rig_setup import read_config

    try:
        read_config(path)
    except (ValueError, FileNotFoundError) as exc:
        assert str(exc).strip(), "an error without a message"
        return "refused"
    return "valid"
