"""The ``window`` step of the recovery loop (:func:`.kernel.run_window_recovery`), after each received sample.

At the first sample after a gap it opens a window (:mod:`.window`) whose
prior uncertainty is the one ``gated`` learned for the gap (its P, read from
the carry and then cleared, so ``gated``'s own per-sample correction does not
pull a second time); while the window is open it replaces the filter's
orientation by the window's estimate, so the filter carries on from it.
At every received sample it also feeds :mod:`.hard_iron` (a magnet carried with
the sensor, learned from gyro and mag, in the frame of the window's own gyro-only
orientation); a window opens with that field to take off.
Everything carried lives in ``carry`` and ``wcarry``: batch and
packet-by-packet runs agree. Quaternions: Hamilton, scalar first, sensor→ENU.
"""

import numpy as np
from numba import njit

from . import window as W
from ..quaternion.kernels import matvec_s
from .hard_iron import I_ON, iron_add_rotated, iron_gap, iron_normal, solve_symmetric3
from .carry import C_DREF, C_GREF, C_LASTQ, C_MREF, C_PH, C_PT, C_REFOK


@njit(cache=True, _nrt=False, inline="always")
def _references(carry):
    """``gated``'s running references of |acc|, |mag| and the dip (rad) the window judges samples by; NaN before
    they are set."""
    ok = carry[C_REFOK] != 0.0
    return carry[C_GREF] if ok else np.nan, carry[C_MREF] if ok else np.nan, carry[C_DREF] if ok else np.nan


@njit(cache=True, _nrt=False, inline="always")
def _advance_base(wcarry, gx, gy, gz, dt):
    """q_base (and the magnet's tracker's orientation, the same one) by the gyro ``g`` (rad/s) over ``dt`` (s)."""
    dw, dx, dy, dz = W.exp_s(gx * dt, gy * dt, gz * dt)
    W.window_advance_base(wcarry, dw, dx, dy, dz)


# Inlined into the loop (:func:`.kernel._recovery_rows`, compiled without reference counting too): a call would
# pass its eight arrays as seven words each, every received sample (session 11: 17 % of the interp+window row).
@njit(cache=True, _nrt=False, inline="always")
def window_after_sample(state, carry, wcarry, wparams, gyr, acc, mag, k, dt, gap_closed, out_q):
    """After the loop handled received row ``k`` (``gap_closed``: it ended a gap): open, feed and apply the window."""
    # One gyro-only orientation for the window and the magnet's tracker: q_base, the prediction at the first
    # sample of each run of received rows (the window's start after a gap), advanced by the gyro at every
    # later one (a received row has a finite gyro and 0 < dt <= MAX_DT). The tracker may use any such
    # orientation (:func:`.hard_iron.iron_add_rotated`); its matrix rotates acc and mag for both.
    W.window_fades(wcarry, dt, wparams)
    if gap_closed:
        iron_gap(wcarry, W.W_IRON)
    if wcarry[W.W_IRON + I_ON] == 0.0:
        wcarry[W.W_QB], wcarry[W.W_QB + 1], wcarry[W.W_QB + 2], wcarry[W.W_QB + 3] = state[0], state[1], state[2], state[3]
        wcarry[W.W_IRON + I_ON] = 1.0
    else:
        _advance_base(wcarry, gyr[k, 0], gyr[k, 1], gyr[k, 2], dt)
    g = W.window_base_matrix(wcarry)
    mx, my, mz = mag[k, 0], mag[k, 1], mag[k, 2]
    em = matvec_s(g, mx, my, mz)
    iron_add_rotated(wcarry, W.W_IRON, g, em[0], em[1], em[2], mx, my, mz, dt, wcarry[W.W_FIRON])
    if gap_closed:
        W.window_start(wcarry, state, carry[C_PT], carry[C_PH])
        a = iron_normal(wcarry, W.W_IRON, wparams[W.WP_IRON_PRIOR])
        b = solve_symmetric3(a[0], a[1], a[2], a[3], a[4], a[5], a[6], a[7], a[8])
        W.window_set_offset(wcarry, b[0], b[1], b[2])
        carry[C_PT] = 0.0
        carry[C_PH] = 0.0
    elif W.window_active(wcarry):
        wcarry[W.W_T] += dt
    if W.window_active(wcarry):
        g_ref, m_ref, dip_ref = _references(carry)
        qw, qx, qy, qz = W.window_step(wcarry, g, acc[k, 0], acc[k, 1], acc[k, 2], em, mx, my, mz, dt, wparams,
                                       g_ref, m_ref, dip_ref)
        state[0], state[1], state[2], state[3] = qw, qx, qy, qz
        carry[C_LASTQ], carry[C_LASTQ + 1], carry[C_LASTQ + 2], carry[C_LASTQ + 3] = qw, qx, qy, qz
        out_q[k, 0], out_q[k, 1], out_q[k, 2], out_q[k, 3] = qw, qx, qy, qz
