"""Mutation review (session 7) of the window's kept per-sample fades (hybrid/window.py ``window_fades``, 6a16b2a).

The fades exp(−dt/iron_tau) and 1 − exp(−2 dt/smooth) are kept in the carry and recomputed only when dt or one of
the two constants changed since the last call; the values must be, bit for bit, those computed afresh. Here each
of the three changes alone between calls on one carry (the loop's runs share the carry across gaps and settings).
"""

import numpy as np
from numba import njit

from wsnmocap.hybrid import window as W


@njit
def _fresh(dt, tau, smooth):
    """The two fades computed afresh, compiled as the kernel's are (numba's exp can differ from NumPy's in the last bit)."""
    return np.exp(-dt / tau), (1.0 - np.exp(-2.0 * dt / smooth) if smooth > 0.0 else 1.0)


def test_the_kept_fades_follow_each_of_dt_iron_tau_and_smooth():
    wc = np.zeros(W.W_SIZE)
    wp = np.zeros(W.WP_SIZE)
    steps = [(0.01, 5.0, 0.2), (0.01, 5.0, 0.2), (0.02, 5.0, 0.2), (0.02, 9.0, 0.2), (0.02, 9.0, 0.5),
             (0.02, 9.0, 0.0), (0.02, 9.0, 0.3), (0.01, 9.0, 0.3), (0.01, 2.0, 0.3)]
    for dt, tau, smooth in steps:
        wp[W.WP_IRON_TAU], wp[W.WP_SMOOTH] = tau, smooth
        W.window_fades(wc, dt, wp)
        iron, low = _fresh(dt, tau, smooth)
        assert wc[W.W_FIRON] == iron and wc[W.W_FSMOOTH] == low, (dt, tau, smooth)
        assert (wc[W.W_FDT], wc[W.W_FTAU], wc[W.W_FSM]) == (dt, tau, smooth)
