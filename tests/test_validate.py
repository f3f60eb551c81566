"""`tvflow.core`: the one set of finite-real, count and point-array checks."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest
from tvflow.core import (
    COORDINATE_LIMIT_UM,
    ValidationError,
    count,
    finite_real,
    flag,
    plain,
    points,
)


def test_plain_prints_values_as_a_user_reads_them():
    assert plain(np.float64("nan")) == "nan"
    assert plain(np.float32(1.5)) == "1.5"
    assert plain(np.int64(7)) == "7"
    assert plain(True) == "True"
    assert plain(np.bool_(False)) == "False"
    assert plain(float("-inf")) == "-inf"
    assert plain("abc") == "'abc'"
    assert plain(np.array([1.0, np.nan])) == "[1.0, nan]"
    assert plain(np.zeros((100, 2))) == "an array of shape (100, 2)"
    assert "np." not in plain(np.float64(2.0))


@pytest.mark.parametrize(
    ("value", "kw", "message"),
    [
        (np.float64("nan"), {}, "period must be finite, got nan"),
        (math.inf, {}, "period must be finite, got inf"),
        (True, {}, "period must be a number, got True (a boolean)"),
        ("1.5", {}, "period must be a number, got the text '1.5'"),
        (None, {}, "period must be a number, got None"),
        (-1, {"lo": 0, "lo_open": True}, "period must be > 0, got -1"),
        (0.0, {"lo": 0, "lo_open": True}, "period must be > 0, got 0.0"),
        (-0.5, {"lo": 0}, "period must be >= 0, got -0.5"),
        (np.float64(-2.5), {"lo": 0}, "period must be >= 0, got -2.5"),
        (2, {"hi": 1}, "period must be <= 1, got 2"),
        (1, {"hi": 1, "hi_open": True}, "period must be < 1, got 1"),
        (3, {"lo": 0, "hi": 1, "unit": "s"}, "period must be in [0, 1] s, got 3"),
        (0, {"lo": 0, "hi": 1, "lo_open": True}, "period must be in (0, 1], got 0"),
    ],
)
def test_finite_real_names_field_bound_and_plain_value(value, kw, message):
    with pytest.raises(ValidationError) as info:
        finite_real("period", value, **kw)
    assert str(info.value) == message
    assert isinstance(info.value, ValueError)


def test_finite_real_accepts_numbers_in_range_and_returns_float():
    assert finite_real("x", np.float32(0.5), lo=0, hi=1) == 0.5
    assert type(finite_real("x", 3, lo=0)) is float
    assert finite_real("x", 0, lo=0) == 0.0  # closed bound
    assert finite_real("x", -1e300) == -1e300


def test_error_class_is_the_callers_choice():
    class MyError(ValueError):
        pass

    with pytest.raises(MyError, match="x must be finite"):
        finite_real("x", float("nan"), error=MyError)
    with pytest.raises(MyError, match="n must be an integer"):
        count("n", 1.0, error=MyError)
    with pytest.raises(MyError, match="p must have shape"):
        points("p", [1.0, 2.0], error=MyError)


def test_count():
    assert count("n", np.int64(3), lo=1) == 3
    assert type(count("n", np.int32(3))) is int
    with pytest.raises(ValidationError, match=r"^n must be an integer, got True \(a boolean\)$"):
        count("n", True)
    with pytest.raises(ValidationError, match=r"^n must be an integer, got 2\.0$"):
        count("n", 2.0)
    with pytest.raises(ValidationError, match=r"^n must be an integer >= 1, got 0$"):
        count("n", 0, lo=1)
    with pytest.raises(
        ValidationError,
        match=r"^max_candidates must be an integer in \[1, 10000000\], got 1000000000000$",
    ):
        count("max_candidates", 10**12, lo=1, hi=10**7)


def test_flag_takes_true_or_false_only():
    assert flag("keep_out", True) is True
    assert flag("keep_out", np.bool_(False)) is False
    with pytest.raises(ValidationError, match=r"^keep_out must be true or false, got 1$"):
        flag("keep_out", 1)
    with pytest.raises(
        ValidationError, match=r"^keep_out must be true or false, got the text 'yes'$"
    ):
        flag("keep_out", "yes")


def test_an_integer_beyond_any_float_is_not_finite():
    with pytest.raises(ValidationError, match=r"^x must be finite, got 1000"):
        finite_real("x", 10**400)


def test_points_shapes_and_empty_input():
    out = points("targets", [[0, 0], [10, -5]])
    assert out.dtype == np.float64 and out.flags.c_contiguous
    np.testing.assert_array_equal(out, [[0.0, 0.0], [10.0, -5.0]])
    assert points("targets", []).shape == (0, 2)
    assert points("paths", [], shape=(None, 3)).shape == (0, 3)
    shape_error = r"targets must have shape \(M, 2\), got shape \(3,\)"
    with pytest.raises(ValidationError, match=shape_error):
        points("targets", [1, 2, 3])
    with pytest.raises(ValidationError, match=r"paths must have shape \(M, 3\)"):
        points("paths", [[0, 0]], shape=(None, 3))
    with pytest.raises(ValidationError, match="at least 1 row"):
        points("targets", [], min_rows=1)
    assert points("targets", [[0, 0]] * 3, max_rows=3).shape == (3, 2)
    with pytest.raises(ValidationError, match=r"^targets must have at most 3 row\(s\), got 4$"):
        points("targets", [[0, 0]] * 4, max_rows=3)
    with pytest.raises(ValidationError, match="numeric array"):
        points("targets", [["a", 0]])


def test_points_finite_and_bounded_with_the_index():
    with pytest.raises(ValidationError, match=r"^p must be finite, got nan at \[1, 0\]$"):
        points("p", [[0, 0], [np.nan, 1]])
    limit = COORDINATE_LIMIT_UM
    assert limit == 5000.0
    np.testing.assert_array_equal(points("p", [[limit, -limit]]), [[limit, -limit]])
    with pytest.raises(ValidationError, match=r"within ±5000 µm.*got 5001\.0 at \[0, 1\]"):
        points("p", [[0, 5001]])
    big = points("p", [[1e6, 0]], max_abs=None)
    assert big[0, 0] == 1e6
    with pytest.raises(ValidationError, match=r"within ±3, got -4\.0"):
        points("p", [[-4, 0]], max_abs=3)


def test_module_is_a_leaf():
    code = (
        "import sys; import tvflow.core._validate; "
        "bad = [m for m in sys.modules if m.startswith('tvflow.') and "
        "not m.startswith('tvflow.core')]; "
        "assert bad == [], bad"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)


def test_did_you_mean_names_the_closest_choice_or_nothing():
    from tvflow.core import did_you_mean

    assert did_you_mean("perod", ["period", "power", "timeout"]) == " (did you mean 'period'?)"
    assert did_you_mean("xyz", ["period", "power"]) == ""
    assert did_you_mean("", []) == ""
    shown = did_you_mean("cal.jsn", ["cal.json"], show=lambda n: f"lab/{n}")
    assert shown == " (did you mean 'lab/cal.json'?)"
    # the cutoff is difflib's similarity: a looser one admits a farther word
    assert did_you_mean("grid", ["grid3x3-approach"]) == ""
    assert did_you_mean("grid", ["grid3x3-approach"], cutoff=0.3) != ""


def test_member_returns_the_enum_member_or_names_the_choices():
    import enum

    from tvflow.core import ValidationError, member

    class Mode(str, enum.Enum):
        EXACT = "exact"
        MAP = "map"

    assert member("mode", "map", Mode) is Mode.MAP
    assert member("mode", Mode.EXACT, Mode) is Mode.EXACT
    with pytest.raises(ValidationError) as err:
        member("model.mode", "mapp", Mode)
    assert str(err.value) == (
        "model.mode must be one of 'exact', 'map', got 'mapp' (did you mean 'map'?)"
    )

    class HardwareValueError(ValueError):
        pass

    with pytest.raises(HardwareValueError, match=r"mode must be one of 'exact', 'map', got 3$"):
        member("mode", 3, Mode, error=HardwareValueError)
