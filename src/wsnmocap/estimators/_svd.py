"""The SVD solution of Wahba's problem (Markley 1988)."""

from __future__ import annotations

import numpy as np
from numba import njit

from .. import quaternion as qt
from ._common import (
    PARALLEL_SIN_TOL,
    check_weights,
    finish,
    mag_reference_s,
    prepare,
    profile_matrix_s,
    shared_doc,
    store_nan_s,
    unit_pair_s,
)


@njit(cache=True, inline="always", error_model="numpy")
def _det3_s(M):
    return (
        M[0, 0] * (M[1, 1] * M[2, 2] - M[1, 2] * M[2, 1])
        - M[0, 1] * (M[1, 0] * M[2, 2] - M[1, 2] * M[2, 0])
        + M[0, 2] * (M[1, 0] * M[2, 1] - M[1, 1] * M[2, 0])
    )


@njit(cache=True, error_model="numpy")
def _svd_kernel(acc, mag, up, north, fixed_dip, sin_dip, cos_dip, wa, wm, tol, out):
    B = np.empty((3, 3))
    for i in range(acc.shape[0]):
        ok, ax, ay, az, mx, my, mz, ss, cs = unit_pair_s(
            acc[i, 0], acc[i, 1], acc[i, 2], mag[i, 0], mag[i, 1], mag[i, 2], tol
        )
        if not ok:
            for r in range(3):
                store_nan_s(out[i], r)
            continue
        rx, ry, rz = mag_reference_s(up, north, fixed_dip, sin_dip, cos_dip, ss, cs)
        profile_matrix_s(B, wa, wm, ax, ay, az, mx, my, mz, up[0], up[1], up[2], rx, ry, rz)
        u, _, vh = np.linalg.svd(B)
        # B = U Σ Vᵀ; the earth-to-sensor optimum is U diag(1, 1, det U det V) Vᵀ (Markley 1988),
        # its transpose the sensor-to-earth matrix. The sign keeps it a proper rotation.
        d = _det3_s(u) * _det3_s(vh)
        for r in range(3):
            for c in range(3):
                out[i, r, c] = vh[0, r] * u[c, 0] + vh[1, r] * u[c, 1] + d * vh[2, r] * u[c, 2]


@shared_doc
def svd(acc, mag, frame: str = "ENU", dip=None, weights=(1.0, 1.0)) -> np.ndarray:
    """Orientation from accelerometer and magnetometer rows by the SVD method.

    Markley's SVD method (F. L. Markley 1988, "Attitude determination using
    vector observations and the singular value decomposition", J. Astronaut.
    Sci. 36(3):245-258) solves Wahba's problem ``min Σ wᵢ |rᵢ − R bᵢ|²``
    exactly: with ``B = Σ wᵢ bᵢ rᵢᵀ = U Σ Vᵀ`` the optimal sensor-to-earth
    matrix is ``R = V diag(1, 1, det U · det V) Uᵀ`` (the determinant factor
    makes it a proper rotation), converted with
    :func:`wsnmocap.quaternion.from_matrix`.

    %(wahba_parameters_returns)s
    """
    a, m, single, _, up, north, fixed, sd, cd = prepare(acc, mag, frame, dip)
    wa, wm = check_weights(weights)
    mats = np.empty((a.shape[0], 3, 3))
    _svd_kernel(a, m, up, north, fixed, sd, cd, wa, wm, PARALLEL_SIN_TOL, mats)
    q = qt.from_matrix(mats) if a.shape[0] else np.empty((0, 4))
    return finish(q, single)
