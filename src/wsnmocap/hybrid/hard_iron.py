"""A magnet carried with the sensor (hard iron), learned from the gyro while samples arrive.

A magnet fixed to the sensor adds a constant vector ``b`` (µT, sensor frame)
to every magnetometer sample: ``m_k = R_kᵀ·f + b`` with ``f`` the earth's
field and ``R_k`` the sensor's orientation. Rotated into the frame of a
gyro-only orientation ``G_k`` integrated since the run of received samples
began (``G_k = C·R_k`` for an unknown constant ``C``, the gyro being exact over
seconds), every sample reads ``e_k = G_k·m_k = C·f + G_k·b``: linear in the
unknown constant ``c = C·f`` and in ``b``. Eliminating ``c`` (its least-squares
value is the weighted mean) leaves, per run of samples with weights ``w``,

    ``(Σw·I − S_Rᵀ·S_R / Σw)·b = S_Re − S_Rᵀ·S_e / Σw``

with ``S_R = Σ w·G_k``, ``S_e = Σ w·e_k`` and ``S_Re = Σ w·G_kᵀ·e_k``. A gap
breaks the gyro chain, so each run keeps its own sums and adds its normal
equations to the total when it ends. All sums fade with time constant
``tau`` (the magnet may be moved or taken off) and ``b`` is solved with a
ridge ``prior·I`` toward 0 (no magnet): a run that turned the sensor about
too few axes says little, and ``b`` stays near 0.

Everything lives in a slice of the window's carry vector (``I_*`` offsets
from its start); the functions are compiled without reference counting (see
:mod:`.kernel`). Quaternions: Hamilton, scalar first, sensor→frame.
"""

import numpy as np
from numba import njit

from ..quaternion import from_rotvec_s, mul_s, rotate_s
from ..quaternion.kernels import matrix_s, matvec_s, renormalize_s

I_ON = 0  # 1.0 once the current run has a sample
I_Q = 1  # 1:5 gyro-only orientation G since the run began
I_N = 5  # Σw of the run, s
I_SR = 6  # 6:15 S_R of the run, row-major
I_SE = 15  # 15:18 S_e of the run, µT·s
I_SRE = 18  # 18:21 S_Re of the run, µT·s
I_M = 21  # 21:27 the ended runs' normal matrix: m00, m11, m22, m01, m02, m12 (s)
I_V = 27  # 27:30 the ended runs' right-hand side, µT·s
I_SIZE = 30


@njit(cache=True, inline="always")
def _run_normal(hc, o):
    """The current run's normal equations (6 entries of the symmetric matrix, then 3 of the right-hand side)."""
    n = hc[o + I_N]
    if n <= 0.0:
        return 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    r = o + I_SR
    e = o + I_SE
    # S_Rᵀ·S_R / n and S_Rᵀ·S_e / n, column by column.
    g00 = (hc[r] * hc[r] + hc[r + 3] * hc[r + 3] + hc[r + 6] * hc[r + 6]) / n
    g11 = (hc[r + 1] * hc[r + 1] + hc[r + 4] * hc[r + 4] + hc[r + 7] * hc[r + 7]) / n
    g22 = (hc[r + 2] * hc[r + 2] + hc[r + 5] * hc[r + 5] + hc[r + 8] * hc[r + 8]) / n
    g01 = (hc[r] * hc[r + 1] + hc[r + 3] * hc[r + 4] + hc[r + 6] * hc[r + 7]) / n
    g02 = (hc[r] * hc[r + 2] + hc[r + 3] * hc[r + 5] + hc[r + 6] * hc[r + 8]) / n
    g12 = (hc[r + 1] * hc[r + 2] + hc[r + 4] * hc[r + 5] + hc[r + 7] * hc[r + 8]) / n
    h0 = (hc[r] * hc[e] + hc[r + 3] * hc[e + 1] + hc[r + 6] * hc[e + 2]) / n
    h1 = (hc[r + 1] * hc[e] + hc[r + 4] * hc[e + 1] + hc[r + 7] * hc[e + 2]) / n
    h2 = (hc[r + 2] * hc[e] + hc[r + 5] * hc[e + 1] + hc[r + 8] * hc[e + 2]) / n
    s = o + I_SRE
    return (n - g00, n - g11, n - g22, -g01, -g02, -g12, hc[s] - h0, hc[s + 1] - h1, hc[s + 2] - h2)


@njit(cache=True, inline="always")
def solve_symmetric3(a00, a01, a02, a11, a12, a22, b0, b1, b2):
    """``A⁻¹·b`` for a symmetric positive definite 3×3 A (cofactors), then A⁻¹'s diagonal: a 6-tuple."""
    c00 = a11 * a22 - a12 * a12
    c01 = a12 * a02 - a01 * a22
    c02 = a01 * a12 - a11 * a02
    c11 = a00 * a22 - a02 * a02
    c12 = a01 * a02 - a00 * a12
    c22 = a00 * a11 - a01 * a01
    det = a00 * c00 + a01 * c01 + a02 * c02
    inv = 1.0 / det
    return (inv * (c00 * b0 + c01 * b1 + c02 * b2), inv * (c01 * b0 + c11 * b1 + c12 * b2),
            inv * (c02 * b0 + c12 * b1 + c22 * b2), inv * c00, inv * c11, inv * c22)


@njit(cache=True, _nrt=False)
def iron_reset(hc, o):
    """Forget everything learned (``hc[o:o + I_SIZE]``)."""
    for c in range(I_SIZE):
        hc[o + c] = 0.0


@njit(cache=True, _nrt=False)
def iron_gap(hc, o):
    """A gap broke the gyro chain: the run's normal equations join the total and a new run begins."""
    e = _run_normal(hc, o)
    for c in range(6):
        hc[o + I_M + c] += e[c]
    for c in range(3):
        hc[o + I_V + c] += e[6 + c]
    for c in range(I_ON, I_SRE + 3):
        hc[o + c] = 0.0


@njit(cache=True, _nrt=False)
def iron_add(hc, o, gx, gy, gz, mx, my, mz, dt, tau):
    """Add a received sample (gyro rad/s, mag µT, sensor frame; step ``dt`` s); the sums fade with ``tau`` s.

    The gyro-only orientation G is kept in ``hc`` (``I_Q``), advanced at every sample with a finite gyro and step,
    also when its mag is not finite (the sample is then left out of the sums by :func:`iron_add_rotated`): G must
    stay one constant rotation from the true orientation over a run, as the window's q_base does.
    """
    if not (np.isfinite(gx) and np.isfinite(gy) and np.isfinite(gz) and np.isfinite(dt) and dt > 0.0):
        return
    if hc[o + I_ON] == 0.0:
        hc[o + I_Q], hc[o + I_Q + 1], hc[o + I_Q + 2], hc[o + I_Q + 3] = 1.0, 0.0, 0.0, 0.0
        hc[o + I_ON] = 1.0
    else:
        dw, dx, dy, dz = from_rotvec_s(gx * dt, gy * dt, gz * dt)
        w, x, y, z = mul_s(hc[o + I_Q], hc[o + I_Q + 1], hc[o + I_Q + 2], hc[o + I_Q + 3], dw, dx, dy, dz)
        hc[o + I_Q], hc[o + I_Q + 1], hc[o + I_Q + 2], hc[o + I_Q + 3] = renormalize_s(w, x, y, z)
    g = matrix_s(hc[o + I_Q], hc[o + I_Q + 1], hc[o + I_Q + 2], hc[o + I_Q + 3])
    e0, e1, e2 = matvec_s(g, mx, my, mz)
    iron_add_rotated(hc, o, g, e0, e1, e2, mx, my, mz, dt, np.exp(-dt / tau))


@njit(cache=True, _nrt=False, inline="always")
def iron_add_rotated(hc, o, g, e0, e1, e2, mx, my, mz, dt, fade):
    """Add mag ``m`` (µT, sensor frame; step ``dt`` s) seen by a gyro-only orientation whose rotation matrix is
    ``g`` (row-major 9-tuple), ``e`` = g·m, the sums faded by ``fade`` = exp(-dt/tau) first.

    ``g`` may be any gyro-only orientation of the run, whatever its start: the run's normal equations are
    the same for G and C·G (C a constant rotation: S_Rᵀ·S_R, S_Rᵀ·S_e and S_Re do not see it). The window's
    loop passes its own q_base (:func:`.window_recovery.window_after_sample`), which it advances anyway.
    Ignores the sample when ``dt`` or ``m`` is not finite.
    """
    if not (np.isfinite(dt) and dt > 0.0 and np.isfinite(mx) and np.isfinite(my) and np.isfinite(mz)):
        return
    for c in range(I_N, I_V + 3):
        hc[o + c] *= fade
    hc[o + I_N] += dt
    for c in range(9):
        hc[o + I_SR + c] += dt * g[c]
    hc[o + I_SE] += dt * e0
    hc[o + I_SE + 1] += dt * e1
    hc[o + I_SE + 2] += dt * e2
    # Gᵀ·e = m: the sample itself.
    hc[o + I_SRE] += dt * mx
    hc[o + I_SRE + 1] += dt * my
    hc[o + I_SRE + 2] += dt * mz


@njit(cache=True, _nrt=False)
def iron_normal(hc, o, prior):
    """The normal equations of ``b`` from everything learned, with the ridge ``prior`` (s) toward 0.

    Returns the symmetric matrix (a00, a01, a02, a11, a12, a22) and the right-hand side (b0, b1, b2);
    ``b`` (µT, sensor frame) is their solution.
    """
    e = _run_normal(hc, o)
    return (hc[o + I_M] + e[0] + prior, hc[o + I_M + 3] + e[3], hc[o + I_M + 4] + e[4], hc[o + I_M + 1] + e[1] + prior,
            hc[o + I_M + 5] + e[5], hc[o + I_M + 2] + e[2] + prior, hc[o + I_V] + e[6], hc[o + I_V + 1] + e[7],
            hc[o + I_V + 2] + e[8])


@njit(cache=True)
def iron_track(gyr, mag, dt, usable, tau, prior, out):
    """The carried field (µT, sensor frame) learned from the usable rows up to each usable row, as a causal run learns
    it (a gap between usable rows starts a new run), written to ``out`` (N, 3); NaN at unusable rows.

    ``gyr`` rad/s, ``mag`` µT (N, 3), ``dt`` s (N,); ``tau`` (s) and ``prior`` (s) as in :func:`iron_add` and
    :func:`iron_normal`. Run on the time-reversed recording (:func:`wsnmocap.offline.reverse_inputs`) it gives the
    field learned from the rows *after* each row.
    """
    hc = np.zeros(I_SIZE)
    gap = False
    for k in range(gyr.shape[0]):
        if not usable[k]:
            gap = True
            out[k, 0], out[k, 1], out[k, 2] = np.nan, np.nan, np.nan
            continue
        if gap:
            iron_gap(hc, 0)
            gap = False
        iron_add(hc, 0, gyr[k, 0], gyr[k, 1], gyr[k, 2], mag[k, 0], mag[k, 1], mag[k, 2], dt[k], tau)
        a = iron_normal(hc, 0, prior)
        b = solve_symmetric3(a[0], a[1], a[2], a[3], a[4], a[5], a[6], a[7], a[8])
        out[k, 0], out[k, 1], out[k, 2] = b[0], b[1], b[2]
