"""Input checks on plain arrays, and their JSON form, that every layer shares.

The one home of the shape checks (``(N, 3)`` sensor rows, ``(N, 4)``
quaternions), of the scalar checks (:func:`check_int`, :func:`check_real`:
an option, a setting, a port) and of the numpy-aware ``json.dumps(default=...)``. It imports
nothing from wsnmocap and sits below every other module, quaternion included.
Errors name the parameter the way scipy does: "Expected `acc` to have shape
(N, 3), got (5, 4)".
"""

from __future__ import annotations

import math
from pathlib import PurePath

import numpy as np

__all__ = ["as_bool_mask", "as_rows", "check_int", "check_real", "as_row_or_rows", "json_default", "json_default_or_str", "json_safe"]


def as_rows(x, name: str, width: int = 3, n: int | None = None, like: str = "gyr") -> np.ndarray:
    """C-contiguous float64 copy (or view) of ``x`` with shape ``(N, width)``.

    ``ValueError`` naming ``name`` for another shape, and, when ``n`` is given,
    for a row count other than ``n`` (the rows of ``like``).

    Examples
    --------
    >>> as_rows([[0, 0, 9.81]], "acc").shape
    (1, 3)
    >>> as_rows([[1.0, 2.0]], "acc")
    Traceback (most recent call last):
    ...
    ValueError: Expected `acc` to have shape (N, 3), got (1, 2)
    >>> as_rows([[0, 0, 1.0]], "mag", n=2)
    Traceback (most recent call last):
    ...
    ValueError: Expected `mag` to have 2 rows like `gyr`, got 1
    """
    arr = np.ascontiguousarray(_as_float(x, name, f"(N, {width})"))
    if arr.ndim != 2 or arr.shape[1] != width:
        raise ValueError(f"Expected `{name}` to have shape (N, {width}), got {arr.shape}")
    if n is not None and arr.shape[0] != n:
        raise ValueError(f"Expected `{name}` to have {n} rows like `{like}`, got {arr.shape[0]}")
    return arr


def as_row_or_rows(x, name: str, width: int) -> np.ndarray:
    """float64 view (or copy) of ``x`` with shape ``(width,)`` or ``(N, width)``; ``ValueError`` naming ``name`` otherwise.

    Examples
    --------
    >>> as_row_or_rows([1, 0, 0, 0], "quat", 4)
    array([1., 0., 0., 0.])
    >>> as_row_or_rows(np.zeros((2, 3)), "quat", 4)
    Traceback (most recent call last):
    ...
    ValueError: Expected `quat` to have shape (4,) or (N, 4), got (2, 3)
    """
    arr = _as_float(x, name, f"({width},) or (N, {width})")
    if arr.ndim not in (1, 2) or arr.shape[-1] != width:
        raise ValueError(f"Expected `{name}` to have shape ({width},) or (N, {width}), got {arr.shape}")
    return arr


_INTEGERS = (int, np.integer)
_REALS = (int, float, np.integer, np.floating)


def check_int(value, name: str, *, lo: int | None = None, hi: int | None = None,
              type_error: type[Exception] = ValueError) -> int:
    """``int(value)`` for an integer in ``[lo, hi]`` (either bound may be None): Python or numpy, never a bool.

    A value of another type raises ``type_error``, one out of range
    ``ValueError``; both messages name ``name`` (a parameter, or a body-file
    key such as ``[outputs] port``) and say what was expected and what came.
    ``type_error`` is ``ValueError`` by default because most callers (body
    files, CLI options, settings) report both the same way.

    Examples
    --------
    >>> check_int(np.int16(7), "port", lo=0, hi=65535)
    7
    >>> check_int(70000, "port", lo=0, hi=65535)
    Traceback (most recent call last):
    ...
    ValueError: Expected `port` to be an integer in [0, 65535], got 70000
    >>> check_int(True, "jobs", lo=1, type_error=TypeError)
    Traceback (most recent call last):
    ...
    TypeError: Expected `jobs` to be an integer >= 1, got True
    """
    if isinstance(value, bool) or not isinstance(value, _INTEGERS):
        raise type_error(_expected(name, "an integer", lo, hi, False, False, value))
    if (lo is not None and value < lo) or (hi is not None and value > hi):
        raise ValueError(_expected(name, "an integer", lo, hi, False, False, value))
    return int(value)


def check_real(value, name: str, *, lo: float | None = None, hi: float | None = None, lo_open: bool = False,
               hi_open: bool = False, finite: bool = True, type_error: type[Exception] = ValueError) -> float:
    """``float(value)`` for a real number (int, float, numpy integer or floating; never a bool) within the bounds.

    ``lo``/``hi`` are inclusive unless ``lo_open``/``hi_open``; ``finite``
    rejects NaN and ±inf (NaN fails any bound too). A value of another type
    raises ``type_error`` (``ValueError`` by default, as in :func:`check_int`),
    one out of range ``ValueError``, both naming ``name``.

    Examples
    --------
    >>> check_real(np.float32(0.5), "p", lo=0, hi=1)
    0.5
    >>> check_real(0.0, "rate", lo=0, lo_open=True)
    Traceback (most recent call last):
    ...
    ValueError: Expected `rate` to be a finite number > 0, got 0.0
    >>> check_real(float("inf"), "[outputs] rate", lo=0, lo_open=True)
    Traceback (most recent call last):
    ...
    ValueError: Expected `[outputs] rate` to be a finite number > 0, got inf
    """
    kind = "a finite number" if finite else "a number"
    if isinstance(value, bool) or not isinstance(value, _REALS):
        raise type_error(_expected(name, kind, lo, hi, lo_open, hi_open, value))
    v = float(value)
    in_range = (
        (not finite or math.isfinite(v))
        and (lo is None or (v > lo if lo_open else v >= lo))
        and (hi is None or (v < hi if hi_open else v <= hi))
    )
    if not in_range:
        raise ValueError(_expected(name, kind, lo, hi, lo_open, hi_open, value))
    return v


def _expected(name: str, kind: str, lo, hi, lo_open: bool, hi_open: bool, value) -> str:
    if lo is not None and hi is not None:
        bounds = f" in {'(' if lo_open else '['}{lo}, {hi}{')' if hi_open else ']'}"
    elif lo is not None:
        bounds = f" {'>' if lo_open else '>='} {lo}"
    elif hi is not None:
        bounds = f" {'<' if hi_open else '<='} {hi}"
    else:
        bounds = ""
    return f"Expected `{name}` to be {kind}{bounds}, got {value!r}"


def _as_float(x, name: str, shape: str) -> np.ndarray:
    try:
        return np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"Expected `{name}` to be a numeric array of shape {shape}: {exc}") from None


def json_default(o):
    """``json.dumps(..., default=json_default)``: numpy scalars and arrays as Python values, paths as text.

    Anything else raises ``TypeError``, as ``json.dumps`` itself would.

    Examples
    --------
    >>> import json
    >>> json.dumps({"n": np.int64(3), "q": np.array([1.0, 0.0])}, default=json_default)
    '{"n": 3, "q": [1.0, 0.0]}'
    """
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, PurePath):
        return str(o)
    raise TypeError(f"{type(o).__name__} is not JSON serialisable")


def json_default_or_str(o):
    """:func:`json_default`, falling back to ``str(o)`` for any other object (status lines, logs)."""
    try:
        return json_default(o)
    except TypeError:
        return str(o)


def json_safe(obj):
    """``obj`` for strict JSON (``allow_nan=False``): non-finite floats as None, numpy scalars as Python values.

    Dicts, lists and tuples are converted throughout (tuples become lists, dict
    keys text); any other object is returned as it is.

    Examples
    --------
    >>> json_safe({"rmse": np.float64(1.5), "peak": float("nan"), 3: (np.int64(2), np.bool_(True))})
    {'rmse': 1.5, 'peak': None, '3': [2, True]}
    """
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k if isinstance(k, str) else str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    return obj


def as_bool_mask(values, name: str, n: int | None = None) -> np.ndarray:
    """1-D boolean copy of ``values``: booleans, or numbers that are all exactly 0 or 1.

    ``ValueError`` naming ``name`` for another dimension, for a length other
    than ``n`` (when given), and for any other value (0.5, NaN, 2 ...), so a
    mask can never turn a stray number into True.
    """
    arr = np.asarray(values)
    if arr.ndim != 1:
        raise ValueError(f"{name} must be one-dimensional, got shape {arr.shape}")
    if n is not None and arr.shape != (n,):
        raise ValueError(f"{name} must have shape ({n},), got {arr.shape}")
    if arr.dtype == np.bool_:
        return arr.copy()
    if arr.size == 0:
        return np.zeros(0, dtype=bool)
    if not (np.issubdtype(arr.dtype, np.integer) or np.issubdtype(arr.dtype, np.floating)):
        raise ValueError(f"{name} must hold booleans or 0/1 values, got dtype {arr.dtype}")
    ok = (arr == 0) | (arr == 1)
    if not np.all(ok):
        bad = int(np.flatnonzero(~ok)[0])
        raise ValueError(f"{name} must hold booleans or 0/1 values, got {arr[bad].item()!r} at index {bad}")
    return arr == 1
