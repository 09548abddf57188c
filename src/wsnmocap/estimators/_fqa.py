"""Factored quaternion algorithm (Yun, Bachmann & McGhee 2008)."""

from __future__ import annotations

import numpy as np
from numba import njit

from .. import frames
from .. import quaternion as qt
from ..quaternion import mul_s, rotate_s
from ._common import PARALLEL_SIN_TOL, finish, half_angle_s, prepare, shared_doc, store_canonical_s, store_nan_s, unit_pair_s


@njit(cache=True, error_model="numpy")
def _fqa_ned_kernel(acc, mag, tol, out):
    # The paper's factorisation q = q_azimuth ⊗ q_elevation ⊗ q_roll, in NED, where the
    # specific force at rest is â = (sin θ, −sin φ cos θ, −cos φ cos θ).
    for i in range(acc.shape[0]):
        ok, ax, ay, az, mx, my, mz, _, _ = unit_pair_s(
            acc[i, 0], acc[i, 1], acc[i, 2], mag[i, 0], mag[i, 1], mag[i, 2], tol
        )
        if not ok:
            store_nan_s(out, i)
            continue
        # Elevation θ ∈ [−90°, 90°] about y. cos θ is taken as |(a_y, a_z)| rather than
        # sqrt(1 − a_x²), which keeps full precision near ±90°.
        c_theta = np.sqrt(ay * ay + az * az)
        ce, se = half_angle_s(c_theta, ax)
        # Roll φ about x. At exactly ±90° elevation roll and azimuth are the same turn
        # (gimbal lock): roll is set to 0 and azimuth takes it all. Near it the roll angle
        # is ill-conditioned, but its error is a turn about (almost) the vertical, which the
        # azimuth step cancels, so the product stays accurate.
        if c_theta > 0.0:
            cr, sr = half_angle_s(-az, -ay)
        else:
            cr, sr = 1.0, 0.0
        ew, ex, ey, ez = mul_s(ce, 0.0, se, 0.0, cr, sr, 0.0, 0.0)
        # Azimuth ψ about z (down): turn the levelled field's horizontal part onto north (x).
        lx, ly, _ = rotate_s(ew, ex, ey, ez, mx, my, mz)
        ca, sa = half_angle_s(lx, -ly)
        w, x, y, z = mul_s(ca, 0.0, 0.0, sa, ew, ex, ey, ez)
        store_canonical_s(out, i, w, x, y, z)


@shared_doc
def fqa(acc, mag, frame: str = "ENU", dip=None) -> np.ndarray:
    """Orientation from one accelerometer and one magnetometer sample per row by FQA.

    Factored quaternion algorithm (Yun, Bachmann & McGhee 2008, "A simplified
    quaternion-based algorithm for orientation estimation from earth gravity
    and magnetic field measurements", IEEE Trans. Instrum. Meas. 57(3):638-650):
    the orientation is the product of an elevation, a roll and an azimuth
    quaternion, each from half-angle formulas. Elevation and roll come from the
    accelerometer alone, azimuth from the levelled magnetometer's horizontal
    direction, so — like :func:`triad` — the measured gravity direction is
    matched exactly and the result equals TRIAD's up to rounding.

    Deviations from the paper, for accuracy: half angles are computed without
    ``sqrt((1 ± cos)/2)`` (which loses precision near 0° and 180°), ``cos θ`` as
    ``|(a_y, a_z)|``; at exactly ±90° elevation roll is 0 and azimuth absorbs it
    (the paper's singularity), nearby the result stays accurate to rounding.
    Computed in NED (the paper's frame) and re-expressed in ``frame`` with
    :func:`wsnmocap.frames.convert`.

    Parameters
    ----------
    %(acc_mag_frame)s
    dip : float or None
        Magnetic dip (rad, positive down) within (-π/2, π/2); validated but
        without effect: only the horizontal (north) direction of the reference
        field enters FQA.

    %(returns)s
    """
    a, m, single, f, _, _, _, _, _ = prepare(acc, mag, frame, dip)
    out = np.empty((a.shape[0], 4))
    _fqa_ned_kernel(a, m, PARALLEL_SIN_TOL, out)
    if f != "NED":
        out = qt.canonical(frames.convert(out, "NED", f))
    return finish(out, single)
