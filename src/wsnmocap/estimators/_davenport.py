"""Davenport's q-method."""

from __future__ import annotations

import numpy as np
from numba import njit

from ._common import mag_reference_s, profile_matrix_s, run_wahba_kernel, shared_doc, store_canonical_s, store_nan_s, unit_pair_s


@njit(cache=True, error_model="numpy")
def _davenport_kernel(acc, mag, up, north, fixed_dip, sin_dip, cos_dip, wa, wm, tol, out):
    B = np.empty((3, 3))
    K = np.empty((4, 4))
    for i in range(acc.shape[0]):
        ok, ax, ay, az, mx, my, mz, ss, cs = unit_pair_s(
            acc[i, 0], acc[i, 1], acc[i, 2], mag[i, 0], mag[i, 1], mag[i, 2], tol
        )
        if not ok:
            store_nan_s(out, i)
            continue
        rx, ry, rz = mag_reference_s(up, north, fixed_dip, sin_dip, cos_dip, ss, cs)
        profile_matrix_s(B, wa, wm, ax, ay, az, mx, my, mz, up[0], up[1], up[2], rx, ry, rz)
        sigma = B[0, 0] + B[1, 1] + B[2, 2]
        K[0, 0] = sigma
        K[0, 1] = K[1, 0] = B[1, 2] - B[2, 1]
        K[0, 2] = K[2, 0] = B[2, 0] - B[0, 2]
        K[0, 3] = K[3, 0] = B[0, 1] - B[1, 0]
        for r in range(3):
            for c in range(3):
                K[r + 1, c + 1] = B[r, c] + B[c, r]
            K[r + 1, r + 1] -= sigma
        # eigh returns eigenvalues in ascending order: the last eigenvector is the optimum.
        _, v = np.linalg.eigh(K)
        store_canonical_s(out, i, v[0, 3], v[1, 3], v[2, 3], v[3, 3])


@shared_doc
def davenport(acc, mag, frame: str = "ENU", dip=None, weights=(1.0, 1.0)) -> np.ndarray:
    """Orientation from accelerometer and magnetometer rows by Davenport's q-method.

    Davenport's q-method (P. B. Davenport 1968, "A vector approach to the
    algebra of rotations with applications", NASA TN D-4696; see Markley &
    Crassidis 2014, *Fundamentals of Spacecraft Attitude Determination and
    Control*, §5.5) solves Wahba's problem ``min Σ wᵢ |rᵢ − R(q) bᵢ|²``
    exactly: the optimal quaternion is the eigenvector of the 4×4 symmetric
    matrix ``K = [[σ, zᵀ], [z, S − σI]]`` (scalar first; ``B = Σ wᵢ bᵢ rᵢᵀ``,
    ``σ = tr B``, ``S = B + Bᵀ``, ``z = [B₁₂−B₂₁, B₂₀−B₀₂, B₀₁−B₁₀]``) with the
    largest eigenvalue, found with a symmetric eigen-solver (LAPACK via
    ``np.linalg.eigh``). No singularity at 180°.

    %(wahba_parameters_returns)s
    """
    return run_wahba_kernel(_davenport_kernel, acc, mag, frame, dip, weights)
