"""Input checks on plain arrays, and their JSON form, that every layer shares.

The one home of the shape checks (``(N, 3)`` sensor rows, ``(N, 4)``
quaternions) and of the numpy-aware ``json.dumps(default=...)``. It imports
nothing from wsnmocap and sits below every other module, quaternion included.
Errors name the parameter the way scipy does: "Expected `acc` to have shape
(N, 3), got (5, 4)".
"""

from __future__ import annotations

import math
from pathlib import PurePath

import numpy as np

__all__ = ["as_bool_mask", "as_rows", "as_row_or_rows", "json_default", "json_default_or_str", "json_safe"]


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
