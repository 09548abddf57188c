"""QUEST, the quaternion estimator (Shuster & Oh 1981)."""

from __future__ import annotations

import numpy as np
from numba import njit

from ..quaternion import mul_s
from ._common import mag_reference_s, profile_matrix_s, run_wahba_kernel, shared_doc, store_canonical_s, store_nan_s, unit_pair_s

@njit(cache=True, inline="always", error_model="numpy")
def _optimal_vector_s(B, s0, s1, s2, lam):
    """Shuster's unnormalised optimal quaternion ``[γ, X]`` for ``B`` with its columns scaled by ±1.

    Scaling the columns by the diagonal of a half turn ``P`` about an earth axis
    is the profile matrix of the references rotated by ``P``; ``λ_max`` is the
    same for all of them. ``γ = adj(λI − K)₀₀ = ψ'(λ)·q₀²``, so it measures how
    well conditioned the formula is in that frame.
    """
    b00 = B[0, 0] * s0
    b01 = B[0, 1] * s1
    b02 = B[0, 2] * s2
    b10 = B[1, 0] * s0
    b11 = B[1, 1] * s1
    b12 = B[1, 2] * s2
    b20 = B[2, 0] * s0
    b21 = B[2, 1] * s1
    b22 = B[2, 2] * s2
    sigma = b00 + b11 + b22
    S00 = 2.0 * b00
    S11 = 2.0 * b11
    S22 = 2.0 * b22
    S01 = b01 + b10
    S02 = b02 + b20
    S12 = b12 + b21
    z0 = b12 - b21
    z1 = b20 - b02
    z2 = b01 - b10
    kappa = (S11 * S22 - S12 * S12) + (S00 * S22 - S02 * S02) + (S00 * S11 - S01 * S01)
    delta = S00 * (S11 * S22 - S12 * S12) - S01 * (S01 * S22 - S12 * S02) + S02 * (S01 * S12 - S11 * S02)
    alpha = lam * lam - sigma * sigma + kappa
    beta = lam - sigma
    gamma = (lam + sigma) * alpha - delta
    # X = (αI + βS + S²) z, evaluated as α z + S (β z + S z).
    sz0 = S00 * z0 + S01 * z1 + S02 * z2
    sz1 = S01 * z0 + S11 * z1 + S12 * z2
    sz2 = S02 * z0 + S12 * z1 + S22 * z2
    t0 = beta * z0 + sz0
    t1 = beta * z1 + sz1
    t2 = beta * z2 + sz2
    x0 = alpha * z0 + S00 * t0 + S01 * t1 + S02 * t2
    x1 = alpha * z1 + S01 * t0 + S11 * t1 + S12 * t2
    x2 = alpha * z2 + S02 * t0 + S12 * t1 + S22 * t2
    return gamma, x0, x1, x2


@njit(cache=True, inline="always", error_model="numpy")
def _lambda_max_s(wa, wm, cb, sb, cr, sr):
    """Largest eigenvalue of Davenport's K for two observations, and ``ψ'(λ_max)``.

    For two observations the characteristic quartic factors as
    ``ψ(λ) = (λ² − λ₊²)(λ² − λ₋²)`` with
    ``λ±² = wa² + wm² + 2·wa·wm·cos(Θ_b ∓ Θ_r)``, where ``Θ_b`` (``Θ_r``) is
    the angle between the two measured (reference) directions, given here by
    cosine and sine (Shuster & Oh 1981, two-observation case). Hence
    ``λ_max = λ₊`` and ``ψ'(λ_max) = 2λ₊(λ₊² − λ₋²) = 8·λ₊·wa·wm·sin Θ_b·sin Θ_r``,
    both free of the cancellation that Newton's method on the expanded quartic
    suffers when ``λ₊ ≈ λ₋`` (nearly parallel vectors). Weights sum to 1.
    """
    lam2 = 1.0 - 2.0 * wa * wm * (1.0 - (cb * cr + sb * sr))
    lam = np.sqrt(max(lam2, 0.0))
    return lam, 8.0 * lam * wa * wm * sb * sr


@njit(cache=True, error_model="numpy")
def _quest_kernel(acc, mag, up, north, fixed_dip, sin_dip, cos_dip, wa, wm, tol, out):
    B = np.empty((3, 3))
    # Half turns about earth x, y, z as column signs of B, and their quaternions.
    signs = ((1.0, -1.0, -1.0), (-1.0, 1.0, -1.0), (-1.0, -1.0, 1.0))
    for i in range(acc.shape[0]):
        ok, ax, ay, az, mx, my, mz, ss, cs = unit_pair_s(
            acc[i, 0], acc[i, 1], acc[i, 2], mag[i, 0], mag[i, 1], mag[i, 2], tol
        )
        if not ok:
            store_nan_s(out, i)
            continue
        rx, ry, rz = mag_reference_s(up, north, fixed_dip, sin_dip, cos_dip, ss, cs)
        profile_matrix_s(B, wa, wm, ax, ay, az, mx, my, mz, up[0], up[1], up[2], rx, ry, rz)
        # Cosine and sine of the angle between the two measured and the two reference directions.
        if fixed_dip:
            cr, sr = -sin_dip, cos_dip
        else:
            cr, sr = -ss, cs
        lam, dpsi = _lambda_max_s(wa, wm, -ss, cs, cr, sr)
        g, x0, x1, x2 = _optimal_vector_s(B, 1.0, 1.0, 1.0, lam)
        if not (g >= 0.25 * dpsi):
            # Near a 180° rotation γ and X both vanish (Shuster & Oh's singularity). Some
            # component of a unit quaternion has q_k² >= 1/4; the half turn about earth axis
            # k makes it the scalar part, so the frame with the largest γ is well conditioned.
            best = -1
            bg = abs(g)
            for k in range(3):
                s0, s1, s2 = signs[k]
                gk, y0, y1, y2 = _optimal_vector_s(B, s0, s1, s2, lam)
                if abs(gk) > bg:
                    best = k
                    bg = abs(gk)
                    g, x0, x1, x2 = gk, y0, y1, y2
            if best >= 0:
                # Solved for p_k ⊗ q, with p_k = [0, e_k]; undo it: q = p_k* ⊗ (p_k ⊗ q).
                ex = -1.0 if best == 0 else 0.0
                ey = -1.0 if best == 1 else 0.0
                ez = -1.0 if best == 2 else 0.0
                g, x0, x1, x2 = mul_s(0.0, ex, ey, ez, g, x0, x1, x2)
        n2 = g * g + x0 * x0 + x1 * x1 + x2 * x2
        if not (np.isfinite(n2) and n2 > 0.0):
            store_nan_s(out, i)
            continue
        store_canonical_s(out, i, g, x0, x1, x2)


@shared_doc
def quest(acc, mag, frame: str = "ENU", dip=None, weights=(1.0, 1.0)) -> np.ndarray:
    """Orientation from accelerometer and magnetometer rows by QUEST.

    QUEST (Shuster & Oh 1981, "Three-axis attitude determination from vector
    observations", J. Guidance Control 4(1):70-77) solves Wahba's problem
    ``min Σ wᵢ |rᵢ − R(q) bᵢ|²`` with ``b`` the unit measurements (sensor
    frame) and ``r`` the unit references (earth frame): with ``λ_max`` the
    largest eigenvalue of Davenport's K, the optimal quaternion is Shuster's
    closed form ``[γ, (αI + βS + S²) z]``, normalised.

    Robust variant, deviating from the textbook algorithm in two documented
    ways:

    * ``λ_max`` is not found by Newton's iteration on the characteristic
      quartic but from its exact two-observation factorisation (Shuster & Oh's
      two-observation case, see ``_lambda_max_s``). Newton on the expanded
      quartic gets ``λ_max`` only to ~ε/sin²(angle between acc and mag),
      which left the quaternion wrong by 7e-8 rad at a 0.6° angle, 7e-4 rad
      at 0.06° and arbitrary at 0.006°; the exact form is cheaper too, and
      its error grows only like that of SVD and Davenport (~3e-15/sin²).
    * The ~180° singularity of the closed form (``γ`` and ``X`` vanish) is
      handled by Shuster & Oh's sequential rotations: ``γ = ψ'(λ)·q_w²``, so
      when ``γ < ψ'(λ)/4`` (rotation beyond 120°) the references are also
      turned by a half turn about each earth axis, the best conditioned of the
      four frames (largest ``γ``; one always has ``q_k² >= 1/4``) is used, and
      the half turn is undone.

    %(wahba_parameters_returns)s
    """
    return run_wahba_kernel(_quest_kernel, acc, mag, frame, dip, weights)
