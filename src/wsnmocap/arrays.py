"""Input checks on plain arrays that every layer shares."""

from __future__ import annotations

import numpy as np

__all__ = ["as_bool_mask"]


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
