"""VQF's second-order accelerometer low-pass in closed form (what the gap corrections of the VQF backend step).

VQF (``vqf/cpp/vqf.cpp``, ``filterStep``) filters each axis with a
2nd-order Butterworth in direct form II transposed: ``y = b0·x + s0``,
``s0 ← b1·x − a1·y + s1``, ``s1 ← b2·x − a2·y`` (``a`` = [a1, a2], a0 = 1).
Per axis that is the linear system ``s ← F·s + g·x`` with
``F = [[−a1, 1], [−a2, 0]]`` and ``g = [b1 − a1·b0, b2 − a2·b0]``, so any
number of steps with a constant input has a closed form.
"""

from __future__ import annotations

import numpy as np


def _system(b, a) -> tuple[float, np.ndarray, np.ndarray]:
    b0, b1, b2 = (float(v) for v in b)
    a1, a2 = (float(v) for v in a)
    return b0, np.array([[-a1, 1.0], [-a2, 0.0]]), np.array([b1 - a1 * b0, b2 - a2 * b0])


def _constant_input_state(f: np.ndarray, g: np.ndarray, steps: int) -> np.ndarray:
    """The state ``(2,)`` after ``steps`` steps of input 1 from a zero state: (I − F)⁻¹ (I − F^steps) g."""
    return np.linalg.solve(np.eye(2) - f, (np.eye(2) - np.linalg.matrix_power(f, steps)) @ g)


def lowpass_pulse_response(b, a, lost: int, after: int) -> tuple[np.ndarray, float]:
    """The low-pass from a zero state, fed 1 for ``lost`` steps and then 0 for ``after`` steps: its state ``(2,)``
    and last output."""
    b0, f, g = _system(b, a)
    s_lost = _constant_input_state(f, g, lost)
    if after == 0:
        return s_lost, b0 + float(_constant_input_state(f, g, lost - 1)[0])
    before_last = np.linalg.matrix_power(f, after - 1) @ s_lost
    return f @ before_last, float(before_last[0])


def lowpass_steps(b, a, state, x, steps: int) -> tuple[np.ndarray, np.ndarray]:
    """The low-pass of K axes stepped ``steps`` (≥ 1) times with the constant input ``x`` (K,) from ``state``.

    ``state`` is VQF's layout, ``(2·K,)`` (axis by axis, as ``accLpState``).
    Returns the new state ``(2·K,)`` and the output ``(K,)`` of the last step
    (``lastAccLp``), what ``steps`` calls of ``filterStep`` give.
    """
    b0, f, g = _system(b, a)
    s = np.asarray(state, dtype=np.float64).reshape(-1, 2)
    x = np.asarray(x, dtype=np.float64)
    before_last = s @ np.linalg.matrix_power(f, steps - 1).T + np.outer(x, _constant_input_state(f, g, steps - 1))
    y = b0 * x + before_last[:, 0]
    return (before_last @ f.T + np.outer(x, g)).reshape(-1), y
