"""arrays.check_int / check_real: the one home of scalar input checks."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from wsnmocap.arrays import check_int, check_real


def test_check_int_known_answers():
    assert check_int(7, "k") == 7
    assert type(check_int(np.int16(7), "k")) is int
    assert check_int(0, "port", lo=0, hi=65535) == 0
    assert check_int(65535, "port", lo=0, hi=65535) == 65535
    with pytest.raises(ValueError, match=r"^Expected `port` to be an integer in \[0, 65535\], got 70000$"):
        check_int(70000, "port", lo=0, hi=65535)
    with pytest.raises(ValueError, match=r"^Expected `jobs` to be an integer >= 1, got 0$"):
        check_int(0, "jobs", lo=1)
    with pytest.raises(ValueError, match=r"^Expected `n` to be an integer <= 3, got 4$"):
        check_int(4, "n", hi=3)
    with pytest.raises(ValueError, match=r"^Expected `\[outputs\] port` to be an integer, got '80'$"):
        check_int("80", "[outputs] port")


@pytest.mark.parametrize("bad", [True, False, np.bool_(True), 1.0, np.float64(2.0), "1", None, [1]])
def test_check_int_rejects_other_types_with_the_chosen_exception(bad):
    with pytest.raises(ValueError, match="Expected `k` to be an integer"):
        check_int(bad, "k")
    with pytest.raises(TypeError, match="Expected `k` to be an integer"):
        check_int(bad, "k", type_error=TypeError)


def test_check_int_range_error_is_value_error_whatever_the_type_error():
    with pytest.raises(ValueError):
        check_int(11, "k", lo=1, hi=10, type_error=TypeError)


def test_check_real_known_answers():
    assert check_real(np.float32(0.5), "p", lo=0, hi=1) == 0.5
    assert type(check_real(3, "x")) is float
    assert check_real(0.0, "w", lo=0.0) == 0.0
    assert check_real(1, "w", lo=0.0, hi=1.0) == 1.0
    assert check_real(math.inf, "mj", lo=0, lo_open=True, finite=False) == math.inf
    with pytest.raises(ValueError, match=r"^Expected `rate` to be a finite number > 0, got 0\.0$"):
        check_real(0.0, "rate", lo=0, lo_open=True)
    with pytest.raises(ValueError, match=r"^Expected `p` to be a finite number in \[0, 1\), got 1\.0$"):
        check_real(1.0, "p", lo=0, hi=1, hi_open=True)
    with pytest.raises(ValueError, match=r"^Expected `p` to be a finite number in \(0, 1\], got 0$"):
        check_real(0, "p", lo=0, hi=1, lo_open=True)
    with pytest.raises(ValueError, match=r"^Expected `x` to be a finite number < 2, got 2$"):
        check_real(2, "x", hi=2, hi_open=True)
    with pytest.raises(ValueError, match=r"^Expected `x` to be a finite number, got inf$"):
        check_real(math.inf, "x")
    with pytest.raises(ValueError, match=r"^Expected `x` to be a number > 0, got nan$"):
        check_real(math.nan, "x", lo=0, lo_open=True, finite=False)


@pytest.mark.parametrize("bad", [True, np.bool_(False), "1.5", None, 1j, [1.0]])
def test_check_real_rejects_other_types(bad):
    with pytest.raises(ValueError, match="Expected `x` to be a finite number"):
        check_real(bad, "x")
    with pytest.raises(TypeError, match="Expected `x` to be a finite number"):
        check_real(bad, "x", type_error=TypeError)


bounds = st.one_of(st.none(), st.integers(-50, 50))


@settings(max_examples=300, deadline=None)
@given(v=st.one_of(st.integers(-100, 100), st.integers(-100, 100).map(np.int32)), lo=bounds, hi=bounds)
def test_check_int_accepts_exactly_the_values_in_range(v, lo, hi):
    inside = (lo is None or v >= lo) and (hi is None or v <= hi)
    if inside:
        assert check_int(v, "v", lo=lo, hi=hi) == int(v)
    else:
        with pytest.raises(ValueError, match=re.escape(f"got {v!r}") + "$"):
            check_int(v, "v", lo=lo, hi=hi)


@settings(max_examples=300, deadline=None)
@given(v=st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-100, 100)),
       lo=st.one_of(st.none(), st.floats(-50, 50)), hi=st.one_of(st.none(), st.floats(-50, 50)),
       lo_open=st.booleans(), hi_open=st.booleans(), finite=st.booleans())
def test_check_real_accepts_exactly_the_values_in_range(v, lo, hi, lo_open, hi_open, finite):
    x = float(v)
    # Independent statement of the rule: NaN is outside every bound, inf is refused when finite.
    ok_lo = lo is None or (x > lo if lo_open else x >= lo)
    ok_hi = hi is None or (x < hi if hi_open else x <= hi)
    inside = ok_lo and ok_hi and not (finite and not math.isfinite(x))
    kw = dict(lo=lo, hi=hi, lo_open=lo_open, hi_open=hi_open, finite=finite)
    if inside:
        out = check_real(v, "v", **kw)
        assert out == x or (math.isnan(out) and math.isnan(x))
    else:
        with pytest.raises(ValueError, match="^Expected `v` to be a"):
            check_real(v, "v", **kw)
