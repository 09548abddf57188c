"""The compiled recovery loop: one filter, one strategy, any number of samples.

:func:`run_recovery` reads in the order of the strategy list in
:mod:`.strategy`: a lost sample is held or predicted; the first sample after a
gap closes it (``interp`` replays the gap, ``dt-stretch`` stretches the step,
``ekf`` inflates the covariance, ``adaptive-gain`` raises the gain); then the
filter steps, ``slerp`` blends with the single-frame estimate and re-seeds,
``gated`` corrects by the uncertainty the gap left (:mod:`.gated_kernel`) and
``window`` re-estimates from the samples since the gap
(:func:`run_window_recovery`, :mod:`.window`). Each step is a compiled
function of its own; the settings arrive as one vector,
:meth:`RecoverySettings.as_vector`, read at the ``S_*`` indices.

Everything the loop must remember between calls (last received sample, the
open gap, the gain boost) lives in a ``carry`` vector (layout in
:mod:`.carry`), so running a recording in one call or packet by packet in many
calls gives identical results. Quaternions are scalar first, sensor→earth.

Speed: numba counts references to every array a compiled function receives
(an atomic increment at entry, a decrement at each exit) unless an LLVM pass
proves the pair redundant, which fails in functions with many branches, and
in steps inlined with ``inline="always"`` that take arrays. Per sample that
cost more than the filter itself (``perf``: NRT_incref/decref 10 % of the
samples, the Madgwick step 2 %). So the steps run on every sample read row
``k`` of the sample arrays as scalars (no row views), and the ones that take
arrays are compiled with ``_nrt=False``: no reference counting at all (numba
refuses to compile an allocation there, so the flag cannot hide a leak).
Steps inlined with ``inline="always"`` take scalars only. This halved the
loop's time (``hold`` 9 → 5.6 ms per 100,000 samples) at identical results.
"""

import numpy as np
from numba import njit

from ..estimators import triad_into
from ..filters import layout
from ..filters.batch import row_usable
from ..filters.dispatch import step_scalars
from ..quaternion.kernels import from_rotvec_s, mul_s, slerp_s
from .carry import C_ACC, C_ACNT, C_BOOST, C_GAPQ, C_GAPT, C_GYR, C_HAVE, C_LAM, C_LASTQ, C_MAG, C_PH, C_PT, C_REFOK, C_RUN, CARRY_SIZE  # noqa: F401
from .gated_kernel import _gap_prediction, _learn, gap_variance, gated_due, gated_update, learn, own_correction  # noqa: F401 (_learn: tests)
from .strategy import (
    ADAPTIVE_GAIN, COV_INFLATE, DT_STRETCH, GATED, INTERP, S_GAIN_BOOST, S_GAIN_DECAY, S_GAP_RATE, S_GATE_LEARN,
    S_GATE_RATE, S_INTERP_ACCMAG, S_PREDICT, S_RHO, S_TAU, SLERP_OUTPUT, SLERP_STATE, WINDOW, mu_weight,
)
from .window import W_SIZE, window_active, window_stop
from .window_recovery import WB_SCRATCH, window_after_sample, window_block_done, window_blocks

__all__ = ["CARRY_SIZE", "run_recovery", "run_window_recovery"]


# ----------------------------------------------------------------- the loop's steps
@njit(cache=True, _nrt=False)
def _lost_sample(state, carry, dt, predict, out_q, k):
    """A lost sample: emit (row ``k``) the orientation held since the gap opened, propagated with the last rate if ``predict``."""
    have = carry[C_HAVE] != 0.0
    if carry[C_LAM] == 0.0:
        # Hold what was last emitted (a blended output, for slerp-output), not the raw state.
        for c in range(4):
            carry[C_GAPQ + c] = carry[C_LASTQ + c] if have else state[c]
    carry[C_LAM] += 1.0
    carry[C_RUN] = 0.0
    h = dt if (np.isfinite(dt) and dt > 0.0) else 0.0
    carry[C_GAPT] += h
    if predict and have and h > 0.0:
        # Propagate the held output with the last angular rate (exact exponential map).
        dw, dx, dy, dz = from_rotvec_s(carry[C_GYR] * h, carry[C_GYR + 1] * h, carry[C_GYR + 2] * h)
        (carry[C_GAPQ], carry[C_GAPQ + 1], carry[C_GAPQ + 2], carry[C_GAPQ + 3]) = mul_s(
            carry[C_GAPQ], carry[C_GAPQ + 1], carry[C_GAPQ + 2], carry[C_GAPQ + 3], dw, dx, dy, dz
        )
    for c in range(4):
        out_q[k, c] = carry[C_GAPQ + c]


@njit(cache=True, _nrt=False)
def _replay_gap(kind, state, params, carry, gyr, acc, mag, k, lam, gap_t, shrink, with_accmag):
    """``interp``: run the filter through the ``lam`` lost samples rebuilt by linear interpolation up to row ``k``.

    The rebuilt rates are scaled by ``shrink`` (``gated``'s learned factor, else 1);
    without ``with_accmag`` the rebuilt samples are gyro-only steps (NaN acc/mag).
    """
    h = gap_t / lam
    nl = int(lam)
    ax = ay = az = mx = my = mz = np.nan
    for i in range(1, nl + 1):
        f = i / (nl + 1.0)
        gx = (1.0 - f) * carry[C_GYR] + f * gyr[k, 0]
        gy = (1.0 - f) * carry[C_GYR + 1] + f * gyr[k, 1]
        gz = (1.0 - f) * carry[C_GYR + 2] + f * gyr[k, 2]
        if shrink != 1.0:
            gx *= shrink
            gy *= shrink
            gz *= shrink
        if with_accmag:
            ax = (1.0 - f) * carry[C_ACC] + f * acc[k, 0]
            ay = (1.0 - f) * carry[C_ACC + 1] + f * acc[k, 1]
            az = (1.0 - f) * carry[C_ACC + 2] + f * acc[k, 2]
            mx = (1.0 - f) * carry[C_MAG] + f * mag[k, 0]
            my = (1.0 - f) * carry[C_MAG + 1] + f * mag[k, 1]
            mz = (1.0 - f) * carry[C_MAG + 2] + f * mag[k, 2]
        step_scalars(kind, state, gx, gy, gz, ax, ay, az, mx, my, mz, h, params)


@njit(cache=True, _nrt=False)
def _stretch_over_gap(state, gx, gy, gz, gap_t):
    """``dt-stretch``: rotate ``state`` by the rate ``g`` (rad/s) held over the gap's ``gap_t`` seconds.

    Constant-rate assumption, applied as an exact rotation (a single Euler step over
    (1 + λ)Δt would turn by 2·atan(θ/2) instead of θ); the normal step follows.
    """
    dw, dx, dy, dz = from_rotvec_s(gx * gap_t, gy * gap_t, gz * gap_t)
    nw, nx, ny, nz = mul_s(state[0], state[1], state[2], state[3], dw, dx, dy, dz)
    nn = np.sqrt(nw * nw + nx * nx + ny * ny + nz * nz)
    if nn > 0.0 and np.isfinite(nn):
        state[0] = nw / nn
        state[1] = nx / nn
        state[2] = ny / nn
        state[3] = nz / nn


@njit(cache=True, _nrt=False)
def _close_gap(kind, flags, state, params, s, carry, gyr, acc, mag, k, lam, gap_t, mu):
    """Row ``k``, the first received sample after ``lam`` lost ones: what each strategy does before the filter's step.

    Returns the residual sd (rad) ``gated`` learned for such a gap, or -1 (nothing learned / not gated).
    """
    shrink = 1.0
    learned_sd = -1.0
    have = carry[C_HAVE] != 0.0
    if flags & GATED:
        shrink, learned_sd = _gap_prediction(carry, lam, (flags & INTERP) != 0)
        carry[C_ACNT] = 0.0
    if flags & INTERP and have:
        _replay_gap(kind, state, params, carry, gyr, acc, mag, k, lam, gap_t, shrink, s[S_INTERP_ACCMAG] != 0.0)
    elif flags & DT_STRETCH and have:
        _stretch_over_gap(state, gyr[k, 0], gyr[k, 1], gyr[k, 2], gap_t)
    if flags & COV_INFLATE and kind == layout.EKF:
        # ekf: grow the EKF's orientation covariance by sd² (rad²) per axis.
        v = (s[S_GAP_RATE] * gap_t) ** 2
        state[7] += v
        state[11] += v
        state[15] += v
    if flags & ADAPTIVE_GAIN:
        carry[C_BOOST] = max(carry[C_BOOST], s[S_GAIN_BOOST] * (1.0 - mu))
    return learned_sd


@njit(cache=True)
def _blend(flags, state, q_single, acc, mag, k, mu, q_row, out_q):
    """``slerp`` / ``slerp-output`` at row ``k``: ``out_q[k] = SLERP(q_single, q_filter, μ)`` (μ = 1 keeps the filter's estimate).

    ``slerp`` also re-seeds the filter with it. ``q_single`` without rows means TRIAD,
    computed here into ``q_row`` (1, 4). Returns False (nothing blended) where the
    single-frame estimate is invalid.
    """
    if q_single.shape[0] == 0:
        triad_into(acc[k:k + 1], mag[k:k + 1], q_row)
        qs = q_row[0]
    else:
        qs = q_single[k]
    if not np.isfinite(qs[0]):
        return False
    slerp_s(qs, state[0:4], mu, out_q[k])
    if flags & SLERP_STATE:
        for c in range(4):
            state[c] = out_q[k, c]
    return True


@njit(cache=True, _nrt=False)
def _set_gain(flags, params, boosted, carry, dt):
    """``adaptive-gain``: ``boosted`` (the step's parameters) gets the gain raised by the boost; True while boosted.

    Capped so one step never moves more than half way (gain·dt <= 0.5): beyond that
    Mahony's proportional correction overshoots and oscillates. Unboosted it holds
    ``params``' own gain, so the step with ``boosted`` is the step with ``params``.
    """
    boost = flags & ADAPTIVE_GAIN and carry[C_BOOST] > 0.0
    if boost:
        boosted[layout.GAIN] = min(params[layout.GAIN] * (1.0 + carry[C_BOOST]), 0.5 / dt)
    elif flags & ADAPTIVE_GAIN:
        boosted[layout.GAIN] = params[layout.GAIN]
    return boost


@njit(cache=True, _nrt=False)
def _remember_received(carry, gyr, acc, mag, k, out_q):
    """Keep received row ``k`` and the orientation emitted for it; the gap (if any) is closed."""
    for c in range(3):
        carry[C_GYR + c] = gyr[k, c]
        carry[C_ACC + c] = acc[k, c]
        carry[C_MAG + c] = mag[k, c]
    for c in range(4):
        carry[C_LASTQ + c] = out_q[k, c]
    carry[C_HAVE] = 1.0
    carry[C_LAM] = 0.0
    carry[C_GAPT] = 0.0


# ----------------------------------------------------------------- the loop
@njit(cache=True, _nrt=False)
def _recovery_rows(kind, flags, state, params, s, carry, wcarry, wparams, gyr, acc, mag, dt, received, q_single,
                   out_q, out_in_gap, out_lam, out_mu, boosted, q_row, rows=None):
    """:func:`_recovery_loop` given its work arrays: ``boosted`` (a copy of ``params``), ``q_row`` (1, 4) and ``rows``
    (a window's blocks, :func:`.window_recovery.window_block_done`; omitted: none). Compiled without reference counting,
    so the window's per-sample step is inlined into it (:func:`.window_recovery.window_after_sample`), not called."""
    predict = s[S_PREDICT] != 0.0
    blends = (flags & (SLERP_STATE | SLERP_OUTPUT)) != 0
    skip_step = (flags & WINDOW) != 0 and kind == layout.MADGWICK
    own = own_correction(kind, params, (flags & WINDOW) != 0)
    for k in range(gyr.shape[0]):
        if rows is not None and window_block_done(kind, flags, state, s, carry, wcarry, wparams, gyr, acc, mag, dt,
                                                  received, out_q, out_in_gap, out_lam, out_mu, own, rows, k):
            continue  # numba prunes this where rows is omitted (the bank's calls)
        if not row_usable(gyr, dt, received, k):
            _lost_sample(state, carry, dt[k], predict, out_q, k)
            if flags & WINDOW:
                window_stop(wcarry)
            out_in_gap[k] = True
            out_lam[k] = 0
            out_mu[k] = np.nan
            continue
        lam = carry[C_LAM]
        gap_t = carry[C_GAPT]
        mu = 1.0
        learned_sd = -1.0
        if lam > 0.0:
            mu = mu_weight(lam, s[S_RHO], s[S_TAU])
            learned_sd = _close_gap(kind, flags, state, params, s, carry, gyr, acc, mag, k, lam, gap_t, mu)
        # The filter's own step, called from here: an inlined step that takes arrays and calls a
        # compiled function keeps numba's reference counting of those arrays, every sample.
        boost = _set_gain(flags, params, boosted, carry, dt[k])
        # Inside an open window (not at a gap's end) the window's estimate replaces Madgwick's whole state
        # after this sample, so its step would be thrown away (Mahony's bias and the EKF's P are not).
        if not (skip_step and lam == 0.0 and window_active(wcarry)):
            step_scalars(kind, state, gyr[k, 0], gyr[k, 1], gyr[k, 2], acc[k, 0], acc[k, 1], acc[k, 2],
                         mag[k, 0], mag[k, 1], mag[k, 2], dt[k], boosted)
        if boost:
            carry[C_BOOST] *= np.exp(-dt[k] / s[S_GAIN_DECAY])
        for c in range(4):
            out_q[k, c] = state[c]
        blended = lam > 0.0 and blends and _blend(flags, state, q_single, acc, mag, k, mu, q_row, out_q)
        if flags & GATED:
            if lam > 0.0:
                var = gap_variance(flags, carry[C_GYR], carry[C_GYR + 1], carry[C_GYR + 2], carry[C_HAVE] != 0.0,
                                   gyr[k, 0], gyr[k, 1], gyr[k, 2], gap_t, learned_sd, s[S_GATE_RATE])
                carry[C_PT] += var
                carry[C_PH] += var
            if gated_due(carry[C_PT], carry[C_PH], carry[C_RUN], carry[C_REFOK]) and gated_update(
                    state, carry, s, gyr[k, 0], gyr[k, 1], gyr[k, 2], acc[k, 0], acc[k, 1], acc[k, 2],
                    mag[k, 0], mag[k, 1], mag[k, 2], dt[k], own):
                for c in range(4):
                    out_q[k, c] = state[c]
            learn(carry, gyr[k, 0], gyr[k, 1], gyr[k, 2], dt[k], s[S_GATE_LEARN])
        _remember_received(carry, gyr, acc, mag, k, out_q)
        if flags & WINDOW:
            window_after_sample(state, carry, wcarry, wparams, gyr, acc, mag, k, dt[k], lam > 0.0, out_q)
        out_in_gap[k] = False
        out_lam[k] = int(lam)
        # The weight actually applied: 1 (the filter's own estimate) when nothing was blended.
        out_mu[k] = mu if blended else 1.0


@njit(cache=True)
def _recovery_loop(kind, flags, state, params, s, carry, wcarry, wparams, gyr, acc, mag, dt, received, q_single,
                   out_q, out_in_gap, out_lam, out_mu):
    """The loop of :func:`run_recovery` and :func:`run_window_recovery` (``window`` runs when ``flags`` has it)."""
    if window_blocks(kind, flags):
        _recovery_rows(kind, flags, state, params, s, carry, wcarry, wparams, gyr, acc, mag, dt, received, q_single,
                       out_q, out_in_gap, out_lam, out_mu, params.copy(), np.empty((1, 4)), np.empty(WB_SCRATCH))
    else:  # the loop compiled without the blocks (rows omitted), as the bank calls it
        _recovery_rows(kind, flags, state, params, s, carry, wcarry, wparams, gyr, acc, mag, dt, received, q_single,
                       out_q, out_in_gap, out_lam, out_mu, params.copy(), np.empty((1, 4)))


@njit(cache=True)
def run_recovery(kind, flags, state, params, s, carry, gyr, acc, mag, dt, received, q_single,
                 out_q, out_in_gap, out_lam, out_mu):
    """Run filter ``kind`` with recovery ``flags`` over the samples; see :mod:`.strategy`.

    ``s`` is :meth:`RecoverySettings.as_vector`. A sample counts as lost when
    ``received`` is False or its gyro row / dt is unusable. ``q_single`` holds
    the single-frame estimates (NaN rows where invalid; the blend is skipped
    there), or has no rows: then the blend computes TRIAD at the samples that
    need it. Writes the ``out_*`` arrays (see ``RecoveryResult``). The
    ``window`` flag is ignored here (:func:`run_window_recovery` runs it).
    """
    _recovery_loop(kind, flags & ~WINDOW, state, params, s, carry, np.zeros(W_SIZE), np.zeros(0), gyr, acc, mag, dt,
                   received, q_single, out_q, out_in_gap, out_lam, out_mu)


@njit(cache=True)
def run_window_recovery(kind, flags, state, params, s, carry, wcarry, wparams, gyr, acc, mag, dt, received, q_single,
                        out_q, out_in_gap, out_lam, out_mu):
    """:func:`run_recovery` (same arguments, ``flags`` must include GATED and WINDOW) plus the window step.

    ``wcarry`` is the window's carry, ``wparams`` ``RecoverySettings.window_params()``.
    """
    _recovery_loop(kind, flags, state, params, s, carry, wcarry, wparams, gyr, acc, mag, dt, received, q_single,
                   out_q, out_in_gap, out_lam, out_mu)
