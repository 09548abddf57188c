"""TRIAD with the accelerometer as the primary vector (Shuster & Oh 1981)."""

from __future__ import annotations

import numpy as np
from numba import njit

from .. import frames
from ..quaternion import mul_s, rotate_s
from ._common import PARALLEL_SIN_TOL, finish, half_angle_s, prepare, store_canonical_s, store_nan_s, unit_pair_s


@njit(cache=True, error_model="numpy")
def _triad_kernel(acc, mag, up, north, tol, out):
    ux, uy, uz = up[0], up[1], up[2]
    nx, ny, nz = north[0], north[1], north[2]
    # east = north × up completes the right-handed (east, north, up) triad in any frame.
    ex = ny * uz - nz * uy
    ey = nz * ux - nx * uz
    ez = nx * uy - ny * ux
    for i in range(acc.shape[0]):
        ok, ax, ay, az, mx, my, mz, _, _ = unit_pair_s(
            acc[i, 0], acc[i, 1], acc[i, 2], mag[i, 0], mag[i, 1], mag[i, 2], tol
        )
        if not ok:
            store_nan_s(out, i)
            continue
        # Tilt: shortest arc taking â onto up. Past 90° the arc onto −up is used and
        # followed by a half turn about north, so the axis never comes from a tiny cross product.
        c = ax * ux + ay * uy + az * uz
        if c >= 0.0:
            tw = 1.0 + c
            tx = ay * uz - az * uy
            ty = az * ux - ax * uz
            tz = ax * uy - ay * ux
        else:
            w0 = 1.0 - c
            x0 = -(ay * uz - az * uy)
            y0 = -(az * ux - ax * uz)
            z0 = -(ax * uy - ay * ux)
            tw, tx, ty, tz = mul_s(0.0, nx, ny, nz, w0, x0, y0, z0)
        tn = 1.0 / np.sqrt(tw * tw + tx * tx + ty * ty + tz * tz)
        tw *= tn
        tx *= tn
        ty *= tn
        tz *= tn
        # Heading: turn about up until the horizontal part of the levelled field points north.
        lx, ly, lz = rotate_s(tw, tx, ty, tz, mx, my, mz)
        hc = lx * nx + ly * ny + lz * nz
        hs = lx * ex + ly * ey + lz * ez
        ch, sh = half_angle_s(hc, hs)
        w, x, y, z = mul_s(ch, sh * ux, sh * uy, sh * uz, tw, tx, ty, tz)
        store_canonical_s(out, i, w, x, y, z)


def triad(acc, mag, frame: str = "ENU", dip=None) -> np.ndarray:
    """Orientation from one accelerometer and one magnetometer sample per row by TRIAD.

    TRIAD (Shuster & Oh 1981, "Three-axis attitude determination from vector
    observations", J. Guidance Control 4(1):70-77) with the accelerometer as the
    primary vector: the estimate maps the measured specific-force direction
    *exactly* onto up, and uses the magnetometer only for heading (the component
    of the field perpendicular to gravity is turned towards magnetic north).
    It is computed here as the algebraically equivalent product of two
    quaternions — tilt (arc from â to up) then heading (turn about up) —
    instead of the two orthonormal triads, which needs no matrix-to-quaternion
    step and no branch of low precision.

    Parameters
    ----------
    acc : array_like, (N, 3) or (3,)
        Accelerometer, sensor frame, any unit (m/s² by convention); at rest it
        measures the specific force, +g *up*. Only its direction is used.
    mag : array_like, same shape as ``acc``
        Magnetometer, sensor frame, any unit (µT by convention). Only its
        direction is used.
    frame : {'ENU', 'NED', 'NWU'}
        Earth frame of the result (default ENU).
    dip : float or None
        Magnetic dip (rad, positive down), strictly within (-π/2, π/2). TRIAD's
        result does not depend on it (only the horizontal direction of the
        reference field enters); it is accepted and validated for a uniform
        interface with :func:`wsnmocap.estimators.estimate`.

    Returns
    -------
    numpy.ndarray, (N, 4) or (4,)
        Unit quaternions, Hamilton, scalar first ``[w, x, y, z]``, ``w >= 0``,
        rotating sensor-frame vectors into ``frame``
        (``v_earth = q ⊗ v_sensor ⊗ q*``). Rows with a non-finite entry, a zero
        vector, or acc (anti)parallel to mag (``|â × m̂| < 1e-4``) are all-NaN;
        see :func:`wsnmocap.estimators.valid_mask`.
    """
    a, m, single, _, up, north, _, _, _ = prepare(acc, mag, frame, dip)
    out = np.empty((a.shape[0], 4))
    _triad_kernel(a, m, up, north, PARALLEL_SIN_TOL, out)
    return finish(out, single)


_ENU_UP = frames.gravity_reference("ENU")
_ENU_NORTH = frames.magnetic_reference(0.0, "ENU")


@njit(cache=True)
def triad_into(acc, mag, out) -> None:
    """:func:`triad` in ENU without its checks, written into ``out``; callable from compiled code too.

    ``acc``, ``mag``: float64 ``(N, 3)``; ``out``: float64 ``(N, 4)``,
    scalar-first quaternions sensor→ENU, bit for bit ``triad(acc, mag)``. For
    callers that validated their rows already (the streaming fast path, the
    recovery loop's blend at a gap's end).
    """
    _triad_kernel(acc, mag, _ENU_UP, _ENU_NORTH, PARALLEL_SIN_TOL, out)
