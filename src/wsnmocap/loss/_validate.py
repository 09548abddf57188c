"""Argument checks shared by the loss package; every failure names the parameter."""

from __future__ import annotations

import math
import numbers

import numpy as np

from ..arrays import as_bool_mask


def check_int(value, name: str, minimum: int | None = None) -> int:
    """Return ``value`` as ``int`` or raise ``ValueError`` naming ``name``.

    Booleans are refused although Python treats them as integers: ``True``
    packets is almost certainly a mistake.
    """
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (numbers.Integral, np.integer)):
        raise ValueError(f"{name} must be an integer, got {value!r}")
    v = int(value)
    if minimum is not None and v < minimum:
        raise ValueError(f"{name} must be >= {minimum}, got {v}")
    return v


def check_real(value, name: str) -> float:
    """Return ``value`` as a finite ``float`` or raise ``ValueError`` naming ``name``."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (numbers.Real, np.floating, np.integer)):
        raise ValueError(f"{name} must be a real number, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite, got {v!r}")
    return v


def check_probability(value, name: str, *, allow_zero: bool = True) -> float:
    """Return ``value`` as a probability in ``[0, 1]`` (``(0, 1]`` without ``allow_zero``)."""
    v = check_real(value, name)
    if v < 0.0 or v > 1.0 or (v == 0.0 and not allow_zero):
        interval = "[0, 1]" if allow_zero else "(0, 1]"
        raise ValueError(f"{name} must be in {interval}, got {v!r}")
    return v


def make_rng(seed) -> np.random.Generator:
    """Generator from a non-negative int, a ``SeedSequence`` or a ``Generator`` (used as is).

    ``None`` is refused on purpose: loss realisations must be reproducible, and
    a forgotten seed would otherwise silently draw OS entropy.
    """
    if isinstance(seed, np.random.Generator):
        return seed
    if isinstance(seed, np.random.SeedSequence):
        return np.random.default_rng(seed)
    if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, (numbers.Integral, np.integer)):
        raise ValueError(
            f"seed must be a non-negative int or a numpy Generator, got {seed!r}"
        )
    if seed < 0:
        raise ValueError(f"seed must be a non-negative int, got {seed}")
    return np.random.default_rng(int(seed))


def as_mask(values, name: str) -> np.ndarray:
    """1-D boolean copy of ``values`` (bool, or numbers that are all 0 or 1)."""
    return as_bool_mask(values, name)


def false_runs(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Start indices and lengths of the maximal runs of ``False`` in a 1-D bool array."""
    padded = np.concatenate(([1], mask.astype(np.int8), [1]))
    step = np.diff(padded)
    starts = np.flatnonzero(step == -1)
    ends = np.flatnonzero(step == 1)
    return starts.astype(np.int64), (ends - starts).astype(np.int64)
