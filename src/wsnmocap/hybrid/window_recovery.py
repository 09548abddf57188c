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

Inside an open Madgwick window the loop runs the received rows in blocks of up to
``WB_ROWS`` (:func:`window_block_done`, :func:`_window_block`): the same helpers in the
same order as row by row, with each row's work that does not depend on the solved
correction done first for the whole block, in loops LLVM vectorises (issue 15,
session 14: bit for bit, tests/test_window_block.py).
"""

import numpy as np
from numba import njit

from . import window as W
from ..filters import layout
from ..filters.batch import row_usable
from ..quaternion.kernels import matrix_s, matvec_s
from .hard_iron import I_ON, iron_add_rotated, iron_gap, iron_normal, solve_symmetric3
from .carry import C_DREF, C_GREF, C_LAM, C_LASTQ, C_MREF, C_PH, C_PT, C_REFOK, C_RUN
from .gated_kernel import gated_due, gated_update, learn
from .strategy import ADAPTIVE_GAIN, GATED, S_GATE_LEARN, WINDOW
from .window_terms import _sample_terms, _triad_prior_bound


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


# ----------------------------------------------------------------- a block of window rows
# Inside an open window nothing but the estimate depends on δ: a block of rows (:func:`_window_block`) computes each
# row's δ-independent part first, the independent chains in loops LLVM vectorises, then the δ recursion row by row;
# every value by the same helpers as :func:`.window.window_step` (bit for bit). The scratch is flat, column ``c`` of
# row ``j`` at ``c * WB_ROWS + j``: with constant distances LLVM proves the columns apart (a 2-D scratch's runtime
# stride left the loops scalar, session 13).
WB_ROWS = 32  # samples in a block
WB_QB = 0  # 0:4 q_base at the sample
WB_A = 4  # the low-pass step (:func:`.window._smooth_step`)
WB_STOP = 5  # 1.0: the window closes after this sample (tmax)
WB_ACC = 6  # 6:9 acc (sensor frame)
WB_MAG = 9  # 9:12 mag (sensor frame)
WB_DT = 12  # dt (s)
WB_FIRON = 13  # the tracker's fade exp(-dt/iron_tau) at the sample
WB_GREF = 14  # g_ref, m_ref, dip_ref at the sample (NaN: none)
WB_MREF = 15
WB_DIP = 16
WB_T = 17  # W_T at the sample
WB_G = 18  # 18:27 q_base's rotation matrix (row-major); then window_rows_block's _sample_terms:
WB_EM = 27  # 27:30 g·mag
WB_AOK = 30  # acc usable (1.0)
WB_EA = 31  # 31:34 g·acc
WB_AN2 = 34  # |acc|²
WB_DEVA = 35  # | |acc|/g_ref − 1 |
WB_MOK = 36  # mag usable too (1.0)
WB_UM1 = 37  # 37:40 the sample's unit mag direction
WB_DEVM = 40  # | |mag|/m_ref − 1 |
WB_SOLVE = 41  # 1.0: the sample solves (window_every); then what _noises reads, as it left the sums:
WB_NORTH = 42  # 42:44 cos and sin of dip_ref
WB_N = 44  # W_N, W_NM, W_PT + W_PH
WB_NM = 45
WB_PSUM = 46
WB_SA = 47  # 47:50 W_SA
WB_SM = 50  # 50:53 W_SM
WB_SAA = 53  # W_SAA, W_DEVA, W_DEV
WB_SDEVA = 54
WB_SDEV = 55
WB_WA = 56  # then window_noises_block's: 1/R_a, 1/R_m (rad⁻²)
WB_WM = 57
WB_USE_A = 58  # 1.0: solve (the mean up direction is usable)
WB_USE_M = 59  # 1.0: the mean north direction is usable
WB_UA = 60  # 60:63 the mean up direction (q_base frame)
WB_UM = 63  # 63:66 the mean north direction
WB_BOUND = 66  # :func:`.window_terms._triad_prior_bound` of the mean up direction
WB_LIBM = 67  # 1.0: the dip needs libm's arcsine (window_noises_block computes that row again, exactly)
WB_COLS = 68
WB_AFTER = WB_COLS * WB_ROWS  # the row after the last block of the loop's call (window_block_done)
WB_SCRATCH = WB_AFTER + 1  # the scratch's length


@njit(cache=True, _nrt=False, inline="always")
def _at(rows, c, j):
    """Column ``c`` of block row ``j``."""
    return rows[c * WB_ROWS + j]


@njit(cache=True, _nrt=False, inline="always")
def _put(rows, c, j, v):
    """Column ``c`` of block row ``j`` ← ``v``."""
    rows[c * WB_ROWS + j] = v


@njit(cache=True, _nrt=False, inline="always")
def _put3(rows, c, j, x, y, z):
    """Columns ``c``, ``c + 1``, ``c + 2`` of block row ``j`` ← ``x``, ``y``, ``z`` (written out: a loop over a tuple's
    items would keep LLVM from vectorising the loop over the rows)."""
    _put(rows, c, j, x)
    _put(rows, c + 1, j, y)
    _put(rows, c + 2, j, z)


@njit(cache=True, _nrt=False, inline="always")
def window_stage(wc, rows, j, ax, ay, az, mx, my, mz, dt, wp, g_ref, m_ref, dip_ref):
    """Block row ``j``, after :func:`.window.window_fades` and q_base and ``W_T`` were advanced to the sample: what
    :func:`.window.window_step` reads of it and of the window; True when the window closes after it (tmax)."""
    _put3(rows, WB_QB, j, wc[W.W_QB], wc[W.W_QB + 1], wc[W.W_QB + 2])
    _put(rows, WB_QB + 3, j, wc[W.W_QB + 3])
    _put(rows, WB_A, j, W._smooth_step(wc, wp, dt))
    stop = wc[W.W_T] >= wp[W.WP_TMAX]
    _put(rows, WB_STOP, j, 1.0 if stop else 0.0)
    _put3(rows, WB_ACC, j, ax, ay, az)
    _put3(rows, WB_MAG, j, mx, my, mz)
    _put(rows, WB_DT, j, dt)
    _put(rows, WB_FIRON, j, wc[W.W_FIRON])
    _put(rows, WB_GREF, j, g_ref)
    _put(rows, WB_MREF, j, m_ref)
    _put(rows, WB_DIP, j, dip_ref)
    _put(rows, WB_T, j, wc[W.W_T])
    return stop


@njit(cache=True, _nrt=False, error_model="numpy")
def window_rows_block(rows, nb, bx, by, bz):
    """q_base's matrix, g·mag and :func:`.window_terms._sample_terms` of block rows ``0 .. nb - 1`` (``b`` the
    window's carried magnet, µT, sensor frame): no row's depends on another's, and the loop has no branch, so LLVM
    computes four rows per AVX2 instruction. numpy's error model: no division checks (:func:`.window_terms._over`
    divides by 1 where a branch would not divide)."""
    for j in range(nb):
        g = matrix_s(_at(rows, WB_QB, j), _at(rows, WB_QB + 1, j), _at(rows, WB_QB + 2, j), _at(rows, WB_QB + 3, j))
        mx, my, mz = _at(rows, WB_MAG, j), _at(rows, WB_MAG + 1, j), _at(rows, WB_MAG + 2, j)
        em = matvec_s(g, mx, my, mz)
        a_ok, ex, ey, ez, an2, dev_a, m_ok, ux, uy, uz, dev_m = _sample_terms(
            g, _at(rows, WB_ACC, j), _at(rows, WB_ACC + 1, j), _at(rows, WB_ACC + 2, j), em, mx, my, mz, bx, by, bz,
            _at(rows, WB_GREF, j), _at(rows, WB_MREF, j))
        _put3(rows, WB_G, j, g[0], g[1], g[2])
        _put3(rows, WB_G + 3, j, g[3], g[4], g[5])
        _put3(rows, WB_G + 6, j, g[6], g[7], g[8])
        _put3(rows, WB_EM, j, em[0], em[1], em[2])
        _put(rows, WB_AOK, j, 1.0 if a_ok else 0.0)
        _put3(rows, WB_EA, j, ex, ey, ez)
        _put(rows, WB_AN2, j, an2)
        _put(rows, WB_DEVA, j, dev_a)
        _put(rows, WB_MOK, j, 1.0 if m_ok else 0.0)
        _put3(rows, WB_UM1, j, ux, uy, uz)
        _put(rows, WB_DEVM, j, dev_m)


@njit(cache=True, _nrt=False, inline="always")
def window_sums_row(wc, rows, j, wp):
    """Block row ``j`` in order, as :func:`.window.window_step` and the magnet's tracker take it: the tracker's sums
    (:func:`.hard_iron.iron_add_rotated`), the window's (:func:`.window._add_terms` of :func:`window_rows_block`'s
    columns) and, when the row solves, the snapshot of them :func:`window_noises_block` reads."""
    g = (_at(rows, WB_G, j), _at(rows, WB_G + 1, j), _at(rows, WB_G + 2, j), _at(rows, WB_G + 3, j),
         _at(rows, WB_G + 4, j), _at(rows, WB_G + 5, j), _at(rows, WB_G + 6, j), _at(rows, WB_G + 7, j),
         _at(rows, WB_G + 8, j))
    dt = _at(rows, WB_DT, j)
    iron_add_rotated(wc, W.W_IRON, g, _at(rows, WB_EM, j), _at(rows, WB_EM + 1, j), _at(rows, WB_EM + 2, j),
                     _at(rows, WB_MAG, j), _at(rows, WB_MAG + 1, j), _at(rows, WB_MAG + 2, j), dt,
                     _at(rows, WB_FIRON, j))
    W._add_terms(wc, _at(rows, WB_AOK, j) != 0.0, _at(rows, WB_EA, j), _at(rows, WB_EA + 1, j), _at(rows, WB_EA + 2, j),
               _at(rows, WB_AN2, j), _at(rows, WB_DEVA, j), _at(rows, WB_MOK, j) != 0.0, _at(rows, WB_UM1, j),
               _at(rows, WB_UM1 + 1, j), _at(rows, WB_UM1 + 2, j), _at(rows, WB_DEVM, j))
    t = _at(rows, WB_T, j)
    solve = t >= wc[W.W_TSOLVE]
    _put(rows, WB_SOLVE, j, 1.0 if solve else 0.0)
    if not solve:
        return
    cos_ref, sin_ref = W._north(wc, _at(rows, WB_DIP, j))
    W._next_solve(wc, t, wp, dt)
    _put(rows, WB_NORTH, j, cos_ref)
    _put(rows, WB_NORTH + 1, j, sin_ref)
    _put(rows, WB_N, j, wc[W.W_N])
    _put(rows, WB_NM, j, wc[W.W_NM])
    _put(rows, WB_PSUM, j, wc[W.W_PT] + wc[W.W_PH])
    _put3(rows, WB_SA, j, wc[W.W_SA], wc[W.W_SA + 1], wc[W.W_SA + 2])
    _put3(rows, WB_SM, j, wc[W.W_SM], wc[W.W_SM + 1], wc[W.W_SM + 2])
    _put(rows, WB_SAA, j, wc[W.W_SAA])
    _put(rows, WB_SDEVA, j, wc[W.W_DEVA])
    _put(rows, WB_SDEV, j, wc[W.W_DEV])


@njit(cache=True, _nrt=False, inline="always")
def _noise_row(rows, j, wq, i_t, i_h, exact):
    """:func:`.window._noise_terms` and the TRIAD bound of block row ``j`` from its snapshot, written to its columns
    (nothing to solve where the row does not: ``WB_USE_A`` 0); returns 1 where the dip needs libm's arcsine and not
    ``exact``."""
    solve = _at(rows, WB_SOLVE, j) != 0.0
    wa, wm, use_a, use_m, ua, um, libm = W._noise_terms(
        wq, _at(rows, WB_DIP, j), _at(rows, WB_NORTH, j), _at(rows, WB_NORTH + 1, j), _at(rows, WB_N, j),
        _at(rows, WB_NM, j), _at(rows, WB_T, j), _at(rows, WB_PSUM, j),
        (_at(rows, WB_SA, j), _at(rows, WB_SA + 1, j), _at(rows, WB_SA + 2, j)),
        (_at(rows, WB_SM, j), _at(rows, WB_SM + 1, j), _at(rows, WB_SM + 2, j)),
        _at(rows, WB_SAA, j), _at(rows, WB_SDEVA, j), _at(rows, WB_SDEV, j), exact)
    _put(rows, WB_WA, j, wa)
    _put(rows, WB_WM, j, wm)
    _put(rows, WB_USE_A, j, 1.0 if use_a & solve else 0.0)
    _put(rows, WB_USE_M, j, 1.0 if use_m else 0.0)
    _put3(rows, WB_UA, j, ua[0], ua[1], ua[2])
    _put3(rows, WB_UM, j, um[0], um[1], um[2])
    _put(rows, WB_BOUND, j, _triad_prior_bound(ua, i_t, i_h))
    fix = libm & solve & (not exact)
    _put(rows, WB_LIBM, j, 1.0 if fix else 0.0)
    return 1 if fix else 0


@njit(cache=True, _nrt=False, error_model="numpy")
def window_noises_block(rows, nb, wp, i_t, i_h):
    """:func:`_noise_row` of block rows ``0 .. nb - 1`` (``i_t``, ``i_h``: :func:`.window._precisions`), in a loop
    without branches LLVM vectorises (the dip by its series); the rows whose dip needs libm's arcsine again, exactly."""
    wq = W._noise_params(wp)
    nfix = 0
    for j in range(nb):
        nfix += _noise_row(rows, j, wq, i_t, i_h, False)
    if nfix > 0:
        for j in range(nb):
            if _at(rows, WB_LIBM, j) != 0.0:
                _noise_row(rows, j, wq, i_t, i_h, True)


@njit(cache=True, _nrt=False, inline="always")
def window_finish(wc, rows, j, i_t, i_h):
    """The rest of :func:`.window.window_step` for block row ``j``: δ's solve, the low-pass and the estimate (a
    4-tuple); the window closes after it when its time reached ``tmax``."""
    if _at(rows, WB_USE_A, j) != 0.0:
        W._solve_delta(wc, i_t, i_h, _at(rows, WB_WA, j), _at(rows, WB_WM, j), _at(rows, WB_USE_M, j) != 0.0,
                     (_at(rows, WB_UA, j), _at(rows, WB_UA + 1, j), _at(rows, WB_UA + 2, j)),
                     (_at(rows, WB_UM, j), _at(rows, WB_UM + 1, j), _at(rows, WB_UM + 2, j)),
                     (0.0, _at(rows, WB_NORTH, j), -_at(rows, WB_NORTH + 1, j)), _at(rows, WB_BOUND, j))
    q = W._apply_step(wc, _at(rows, WB_A, j), _at(rows, WB_QB, j), _at(rows, WB_QB + 1, j), _at(rows, WB_QB + 2, j),
                    _at(rows, WB_QB + 3, j))
    if _at(rows, WB_STOP, j) != 0.0:
        W.window_stop(wc)
    return q


@njit(cache=True, _nrt=False, inline="always")
def window_blocks(kind, flags):
    """True when the loop may run a window's rows in blocks (:func:`_window_block`): Madgwick (its step is skipped
    inside a window) with ``window`` and ``gated`` and without ``adaptive-gain`` (whose boost decays every row)."""
    return (kind == layout.MADGWICK and (flags & WINDOW) != 0 and (flags & GATED) != 0
            and (flags & ADAPTIVE_GAIN) == 0)


@njit(cache=True, _nrt=False, inline="always")
def window_block_done(kind, flags, state, s, carry, wcarry, wparams, gyr, acc, mag, dt, received, out_q, out_in_gap,
                      out_lam, out_mu, own, rows, k):
    """The loop's hook at row ``k`` (:func:`.kernel._recovery_rows`, given the scratch ``rows``): True when a block
    (:func:`_window_block`) did row ``k``, run from here or from an earlier row (``rows[WB_AFTER]``: the row after
    the last block of this call).

    A block starts where the window is open and stays so (no gap closes at ``k``), ``gated``'s P is 0 (the window
    took it), the magnet's tracker runs and row ``k + 1`` is received too (a block leaves its last row's successor
    to the loop: :func:`_window_block`).
    """
    if k == 0:
        rows[WB_AFTER] = 0.0
    if k < rows[WB_AFTER]:
        return True
    if not (window_blocks(kind, flags) and carry[C_LAM] == 0.0 and W.window_active(wcarry) and carry[C_PT] == 0.0
            and carry[C_PH] == 0.0 and wcarry[W.W_IRON + I_ON] != 0.0 and row_usable(gyr, dt, received, k)
            and k + 1 < gyr.shape[0] and row_usable(gyr, dt, received, k + 1)):
        return False
    rows[WB_AFTER] = _window_block(state, s, carry, wcarry, wparams, gyr, acc, mag, dt, received, out_q, out_in_gap,
                                   out_lam, out_mu, own, rows, k)
    return True


@njit(cache=True, _nrt=False)
def _window_block(state, s, carry, wcarry, wparams, gyr, acc, mag, dt, received, out_q, out_in_gap, out_lam, out_mu,
                  own, rows, k0):
    """What the loop does at received rows ``k0``, ``k0 + 1``, ... (:func:`window_block_done`), up to ``WB_ROWS`` of
    them, the window's end (tmax), or the last before a lost row or the end of the call; returns the row after.

    Inside the window nothing but its estimate depends on δ, the solved correction: Madgwick's step is skipped,
    ``gated`` (P = 0) only learns and moves its references (it neither reads nor turns ``state``, stale here), and
    q_base, the sums, the noise terms and the magnet's tracker follow the gyro and the samples. So each row's part
    that does not depend on δ is computed first, the independent work of all rows in vectorised loops
    (:func:`window_rows_block`, :func:`window_noises_block`), then the δ recursion row by row
    (:func:`window_finish`): the same helpers in the same order as :func:`window_after_sample`, bit for bit. What
    the loop keeps of each received row (its samples and output: ``_remember_received``) nothing in a block reads,
    and the loop keeps it at the row after the block, which is received: so a block leaves it out.
    """
    n = gyr.shape[0]
    k = k0
    nb = 0
    while nb < WB_ROWS and k + 1 < n and row_usable(gyr, dt, received, k + 1):
        h = dt[k]
        gx, gy, gz = gyr[k, 0], gyr[k, 1], gyr[k, 2]
        ax, ay, az = acc[k, 0], acc[k, 1], acc[k, 2]
        mx, my, mz = mag[k, 0], mag[k, 1], mag[k, 2]
        if gated_due(carry[C_PT], carry[C_PH], carry[C_RUN], carry[C_REFOK]):
            gated_update(state, carry, s, gx, gy, gz, ax, ay, az, mx, my, mz, h, own)
        learn(carry, gx, gy, gz, h, s[S_GATE_LEARN])
        W.window_fades(wcarry, h, wparams)
        _advance_base(wcarry, gx, gy, gz, h)
        wcarry[W.W_T] += h
        g_ref, m_ref, dip_ref = _references(carry)
        stop = window_stage(wcarry, rows, nb, ax, ay, az, mx, my, mz, h, wparams, g_ref, m_ref, dip_ref)
        nb += 1
        k += 1
        if stop:
            break
    window_rows_block(rows, nb, wcarry[W.W_B], wcarry[W.W_B + 1], wcarry[W.W_B + 2])
    for j in range(nb):
        window_sums_row(wcarry, rows, j, wparams)
    i_t, i_h = W._precisions(wcarry)
    window_noises_block(rows, nb, wparams, i_t, i_h)
    for j in range(nb):
        q = window_finish(wcarry, rows, j, i_t, i_h)
        r = k0 + j
        out_q[r, 0], out_q[r, 1], out_q[r, 2], out_q[r, 3] = q
        out_in_gap[r] = False
        out_lam[r] = 0
        out_mu[r] = 1.0
        state[0], state[1], state[2], state[3] = q
    return k
