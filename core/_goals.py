"""The shapes of goals beyond fixed targets, validated: placement, contact and apart
pairs, transport paths, stages and protected zones (scenario keys and the bridge's
``targets`` message alike).

`goal_from_dict` reads them from a parsed mapping (the scenario TOML as a dict, or a bridge
message) and raises `GoalSpecError`, a ValueError whose one-line message names the key
(``stages[1].targets.path[0].speed``). numpy only, in `tvflow.core` so that
the engine (scenarios) and the hardware (the bridge) validate the same shapes; the
stateful side is the engine's `GoalTracker`. The shapes themselves (`Goal`, `Stage`, ...)
are core/_goal_types.py.
"""

from __future__ import annotations

import math

import numpy as np

from ._errors import GoalSpecError
from ._goal_types import BEAD_RADIUS_DEFAULT, Goal, PairSet, Placement, Stage
from ._transport import LayoutRing, TransportPath, grid_positions
from ._validate import flag, member
from ._zones import Zone

__all__ = [
    "GOAL_MESSAGE_KEYS",
    "GOAL_OBJECTIVE_KEYS",
    "GOAL_TARGET_KEYS",
    "GOAL_TOP_KEYS",
    "goal_from_dict",
    "goal_from_message",
    "message_goal_keys",
    "ring_layout",
]


GOAL_TARGET_KEYS = {"placement", "anchor", "anchor_weight", "path"}
"""Keys of ``[targets]`` beyond the layout and ``assign``."""

GOAL_OBJECTIVE_KEYS = {"contact", "apart"}
"""Array-of-tables keys of ``[objective]`` (pair objectives)."""

GOAL_TOP_KEYS = {"stages", "zones"}
"""Top-level array-of-tables keys."""

_PATH_KEYS = {"particle", "points", "speed", "loop"}
_STAGE_KEYS = {"targets", "objective", "hold_steps", "stop_rms"}
_ZONE_KEYS = {"circle", "polygon", "max_temperature_rise", "keep_out"}
_STAGE_LAYOUTS = {"positions", "grid", "ring"}


def _fail(msg: str) -> GoalSpecError:
    return GoalSpecError(msg)


def _num(value, key: str, *, lo=-math.inf, lo_open=False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise _fail(f"{key} must be a finite number, got {value!r}")
    if value < lo or (lo_open and value == lo):
        raise _fail(f"{key} must be {'>' if lo_open else '>='} {lo:g}, got {value!r}")
    return float(value)


def _int(value, key: str, *, lo: int = 0) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < lo:
        raise _fail(f"{key} must be an integer >= {lo}, got {value!r}")
    return int(value)


def _points(value, key: str, *, least: int = 1) -> np.ndarray:
    if not isinstance(value, list) or len(value) < least:
        raise _fail(f"{key} must be a list of at least {least} [x, y] points in µm")
    return np.array([_vec(v, f"{key}[{i}]") for i, v in enumerate(value)])


def _vec(value, key: str) -> tuple[float, float]:
    if not isinstance(value, list) or len(value) != 2:
        raise _fail(f"{key} must be [x, y] in µm, got {value!r}")
    return (_num(value[0], f"{key}[0]"), _num(value[1], f"{key}[1]"))


def _tables(value, key: str) -> list[dict]:
    if not isinstance(value, list) or not all(isinstance(t, dict) for t in value):
        raise _fail(f"{key} must be an array of tables ([[{key}]])")
    return value


def _keys(table: dict, allowed: set[str], key: str) -> None:
    for k in table:
        if k not in allowed:
            raise _fail(f"unknown key {k!r} in {key}; allowed: {', '.join(sorted(allowed))}")


def _pairs(table: dict, key: str, *, count: int | None, allow_all: bool) -> np.ndarray | None:
    """The [i, j] pairs (None for ``all = true``); indices checked against `count` beads
    where it is known."""
    if allow_all and table.get("all", False) is not False:
        flag(f"{key}.all", table["all"], error=GoalSpecError)
        if "pairs" in table:
            raise _fail(f"{key} takes pairs or all = true, not both")
        return None
    if "pairs" not in table:
        raise _fail(f"{key}.pairs is required" + (" (or all = true)" if allow_all else ""))
    raw = table["pairs"]
    if not isinstance(raw, list) or not raw:
        raise _fail(f"{key}.pairs must be a non-empty list of [i, j] bead pairs")
    out = []
    for k, pr in enumerate(raw):
        if not isinstance(pr, list) or len(pr) != 2:
            raise _fail(f"{key}.pairs[{k}] must be [i, j], got {pr!r}")
        a, b = (_int(v, f"{key}.pairs[{k}]") for v in pr)
        if a == b:
            raise _fail(f"{key}.pairs[{k}] pairs bead {a} with itself")
        if count is not None and max(a, b) >= count:
            raise _fail(f"{key}.pairs[{k}]: unknown bead {max(a, b)} (beads are 0..{count - 1})")
        out.append((a, b))
    return np.array(out, dtype=np.int64)


def _pair_sets(objective: dict, key: str, count: int | None) -> tuple[tuple, tuple]:
    contact, apart = [], []
    for k, t in enumerate(_tables(objective.get("contact", []), f"{key}.contact")):
        where = f"{key}.contact[{k}]"
        _keys(t, {"pairs", "gap"}, where)
        gap = _num(t.get("gap", 0.0), f"{where}.gap", lo=0.0)
        pairs = _pairs(t, where, count=count, allow_all=False)
        assert pairs is not None
        contact.append(PairSet(pairs, gap))
    for k, t in enumerate(_tables(objective.get("apart", []), f"{key}.apart")):
        where = f"{key}.apart[{k}]"
        _keys(t, {"pairs", "all", "min_distance"}, where)
        if "min_distance" not in t:
            raise _fail(f"{where}.min_distance is required (µm)")
        d = _num(t["min_distance"], f"{where}.min_distance", lo=0.0, lo_open=True)
        pairs = _pairs(t, where, count=count, allow_all=True)
        if pairs is None:
            apart.append(PairSet(np.zeros((0, 2), np.int64), d, every=True))
        else:
            apart.append(PairSet(pairs, d))
    return tuple(contact), tuple(apart)


def _paths(targets: dict, key: str, count: int | None) -> tuple[TransportPath, ...]:
    out = []
    for k, t in enumerate(_tables(targets.get("path", []), f"{key}.path")):
        where = f"{key}.path[{k}]"
        _keys(t, _PATH_KEYS, where)
        for req in ("particle", "points", "speed"):
            if req not in t:
                raise _fail(f"{where}.{req} is required")
        i = _int(t["particle"], f"{where}.particle")
        if count is not None and i >= count:
            raise _fail(f"{where}.particle: unknown bead {i} (beads are 0..{count - 1})")
        speed = _num(t["speed"], f"{where}.speed")
        if speed <= 0:
            raise _fail(f"{where}.speed must be > 0 µm/s, got {t['speed']!r}")
        loop = flag(f"{where}.loop", t.get("loop", False), error=GoalSpecError)
        pts = _points(t["points"], f"{where}.points", least=2)
        out.append(TransportPath(particle=i, points=pts, speed=speed, loop=loop))
    return tuple(out)


def _layout(targets: dict, key: str) -> np.ndarray | None:
    """A stage's layout: positions, grid or ring (or none)."""
    given = [k for k in _STAGE_LAYOUTS if k in targets]
    if len(given) > 1:
        raise _fail(f"{key} takes one of positions, grid or ring, got {', '.join(sorted(given))}")
    if not given:
        return None
    kind = given[0]
    value = targets[kind]
    where = f"{key}.{kind}"
    if kind == "positions":
        return _points(value, where)
    if not isinstance(value, dict):
        raise _fail(f"{where} must be an inline table, got {value!r}")
    if kind == "ring":
        return ring_layout(value, where).positions()
    return _grid_points(value, where)


def ring_layout(value: dict, where: str) -> LayoutRing:
    """A ``ring = { count, radius, centre }`` table as a `LayoutRing`."""
    _keys(value, {"count", "radius", "centre"}, where)
    for req in ("count", "radius"):
        if req not in value:
            raise _fail(f"{where}.{req} is required")
    return LayoutRing(
        count=_int(value["count"], f"{where}.count", lo=1),
        radius=_num(value["radius"], f"{where}.radius", lo=0.0, lo_open=True),
        centre=_vec(value.get("centre", [0.0, 0.0]), f"{where}.centre"),
    )


def _grid_points(value: dict, where: str) -> np.ndarray:
    _keys(value, {"rows", "cols", "spacing", "centre"}, where)
    for req in ("rows", "cols", "spacing"):
        if req not in value:
            raise _fail(f"{where}.{req} is required")
    return grid_positions(
        _int(value["rows"], f"{where}.rows", lo=1),
        _int(value["cols"], f"{where}.cols", lo=1),
        _num(value["spacing"], f"{where}.spacing", lo=0.0, lo_open=True),
        _vec(value.get("centre", [0.0, 0.0]), f"{where}.centre"),
    )


def _placement(targets: dict, key: str) -> dict:
    out: dict = {}
    if "placement" in targets:
        value = member(f"{key}.placement", targets["placement"], Placement, error=GoalSpecError)
        out["placement"] = value.value
    if "anchor" in targets:
        out["anchor"] = _vec(targets["anchor"], f"{key}.anchor")
    if "anchor_weight" in targets:
        out["anchor_weight"] = _num(targets["anchor_weight"], f"{key}.anchor_weight", lo=0.0)
    return out


def _zones(data: dict) -> tuple[Zone, ...]:
    out = []
    for k, t in enumerate(_tables(data.get("zones", []), "zones")):
        where = f"zones[{k}]"
        _keys(t, _ZONE_KEYS, where)
        keep_out = flag(f"{where}.keep_out", t.get("keep_out", False), error=GoalSpecError)
        kw: dict = {"keep_out": keep_out}
        if "max_temperature_rise" in t:
            kw["max_temperature_rise"] = _num(
                t["max_temperature_rise"], f"{where}.max_temperature_rise", lo=0.0, lo_open=True
            )
        if ("circle" in t) == ("polygon" in t):
            raise _fail(f"{where} needs exactly one of circle or polygon")
        if "circle" in t:
            c = t["circle"]
            if not isinstance(c, dict):
                raise _fail(f"{where}.circle must be {{ centre = [x, y], radius = r }}")
            _keys(c, {"centre", "radius"}, f"{where}.circle")
            if "centre" not in c or "radius" not in c:
                raise _fail(f"{where}.circle needs centre and radius")
            kw["centre"] = _vec(c["centre"], f"{where}.circle.centre")
            kw["radius"] = _num(c["radius"], f"{where}.circle.radius", lo=0.0, lo_open=True)
        else:
            kw["polygon"] = _points(t["polygon"], f"{where}.polygon", least=3)
        if "max_temperature_rise" not in kw and not kw["keep_out"]:
            raise _fail(f"{where} needs max_temperature_rise or keep_out = true (or both)")
        out.append(Zone(**kw))
    return tuple(out)


def goal_from_dict(
    data: dict,
    *,
    particle_count: int | None,
    pattern: np.ndarray | None,
    stop_rms: float,
    fixed_assignment: bool = False,
    radii=BEAD_RADIUS_DEFAULT,
) -> Goal | None:
    """The `Goal` of a parsed scenario or bridge message, or None when it has nothing
    beyond fixed targets (then the plain loop runs, as before).

    Args:
        data: the mapping: ``targets`` (placement, anchor, anchor_weight, path),
            ``objective`` (contact, apart), ``stages`` and ``zones``.
        particle_count: N, the beads; None where it is not known yet (a bridge's
            `targets` before its first frame): `Goal.check` then runs when it is.
        pattern: the top-level ``[targets]`` layout's points [µm] (M, 2), or None.
        stop_rms: [µm] the stop RMS of a stage that does not give its own.
        fixed_assignment: ``assign = "fixed"``.
        radii: the beads' radii [µm].

    Raises:
        GoalSpecError: naming the key.
    """
    targets = data.get("targets", {}) or {}
    objective = data.get("objective", {}) or {}
    stages_raw = data.get("stages")
    zones = _zones(data)
    n = particle_count
    if stages_raw is not None:
        if pattern is not None or any(k in targets for k in GOAL_TARGET_KEYS):
            raise _fail("give each stage's layout in [stages.targets], not in [targets]")
        if any(k in objective for k in GOAL_OBJECTIVE_KEYS):
            raise _fail("give each stage's pairs in [[stages.objective.contact]] / .apart")
        stages = []
        raw = _tables(stages_raw, "stages")
        if not raw:
            raise _fail("stages must hold at least one [[stages]] table")
        for k, st in enumerate(raw):
            stages.append(_stage(st, f"stages[{k}]", n, stop_rms))
    else:
        new = any(k in targets for k in GOAL_TARGET_KEYS)
        new = new or any(k in objective for k in GOAL_OBJECTIVE_KEYS)
        if not new and not zones:
            return None
        contact, apart = _pair_sets(objective, "objective", n)
        stages = [
            _build_stage(
                "targets",
                pattern=pattern,
                contact=contact,
                apart=apart,
                paths=_paths(targets, "targets", n),
                stop_rms=stop_rms,
                **_placement(targets, "targets"),
            )
        ]
    goal = Goal(stages=tuple(stages), zones=zones, radii=radii, fixed_assignment=fixed_assignment)
    try:
        goal.check_zones() if n is None else goal.check(n)
    except GoalSpecError:
        raise
    except ValueError as exc:
        raise _fail(str(exc)) from None
    return goal


def _stage(st: dict, key: str, n: int | None, stop_rms: float) -> Stage:
    _keys(st, _STAGE_KEYS, key)
    tgt = st.get("targets", {})
    if not isinstance(tgt, dict):
        raise _fail(f"{key}.targets must be a table")
    _keys(tgt, _STAGE_LAYOUTS | GOAL_TARGET_KEYS, f"{key}.targets")
    obj = st.get("objective", {})
    if not isinstance(obj, dict):
        raise _fail(f"{key}.objective must be a table")
    _keys(obj, GOAL_OBJECTIVE_KEYS, f"{key}.objective")
    contact, apart = _pair_sets(obj, f"{key}.objective", n)
    return _build_stage(
        f"{key}.targets",
        pattern=_layout(tgt, f"{key}.targets"),
        contact=contact,
        apart=apart,
        paths=_paths(tgt, f"{key}.targets", n),
        hold_steps=_int(st.get("hold_steps", 0), f"{key}.hold_steps"),
        stop_rms=_num(st.get("stop_rms", stop_rms), f"{key}.stop_rms", lo=0.0),
        **_placement(tgt, f"{key}.targets"),
    )


def _build_stage(key: str, **kw) -> Stage:
    try:
        return Stage(**kw)
    except ValueError as exc:
        raise _fail(f"{key}: {exc}") from None


GOAL_MESSAGE_KEYS = GOAL_TARGET_KEYS | GOAL_OBJECTIVE_KEYS | GOAL_TOP_KEYS | {"assign"}
"""Keys a bridge ``targets`` message may carry beside ``positions``."""


def message_goal_keys(message: dict) -> dict:
    """A bridge ``targets`` message's goal keys in the scenario's layout: placement,
    anchor, anchor_weight and path under ``targets``; contact and apart under
    ``objective``; stages and zones at the top (see `goal_from_dict`)."""
    out: dict = {k: message[k] for k in GOAL_TOP_KEYS if k in message}
    tgt = {k: message[k] for k in GOAL_TARGET_KEYS if k in message}
    obj = {k: message[k] for k in GOAL_OBJECTIVE_KEYS if k in message}
    if tgt:
        out["targets"] = tgt
    if obj:
        out["objective"] = obj
    return out


def goal_from_message(keys: dict, *, pattern, stop_rms: float) -> Goal | None:
    """The `Goal` of a bridge ``targets`` message's goal keys (`GOAL_MESSAGE_KEYS`, as
    sent: flat, ``assign`` included), as `goal_from_dict` reads a scenario's: the bridge
    parses a message with it, and a replay rebuilds a served session's goal the same way.

    Args:
        keys: the message's goal keys.
        pattern: the message's ``positions`` [µm] (M, 2), or None.
        stop_rms: [µm] the stop RMS of a stage that does not give its own.

    Raises:
        GoalSpecError: naming the key.
    """
    rest = dict(keys)
    assign = rest.pop("assign", "hungarian")
    if assign not in ("hungarian", "fixed"):
        raise _fail(f"assign must be 'hungarian' or 'fixed', got {assign!r}")
    return goal_from_dict(
        message_goal_keys(rest),
        particle_count=None,
        pattern=pattern,
        stop_rms=stop_rms,
        fixed_assignment=assign == "fixed",
    )
