"""Shared input handling and compiled helpers of the single-frame estimators.

Nothing here is public API; see :mod:`wsnmocap.estimators`.

numba's on-disk cache of a kernel is invalidated only by edits to the kernel's
own file; after changing a helper here, delete ``estimators/__pycache__``.

The TRIAD, QUEST, SVD and Davenport kernels receive, besides the raw
``(N, 3)`` accelerometer and magnetometer rows, the unit *up* and
*magnetic-north* directions of the requested earth frame and (Wahba solvers)
either a fixed dip (as ``sin``/``cos``) or the instruction to take the dip from
each sample, so they work in any frame directly. The earth references are then

* ``r_acc = up``                         (specific force at rest points up),
* ``r_mag = cos(dip)·north − sin(dip)·up``  (:func:`wsnmocap.frames.magnetic_reference`).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .. import frames
from ..arrays import as_row_or_rows

#: Rows whose unit accelerometer and magnetometer vectors satisfy
#: ``|â × m̂| < PARALLEL_SIN_TOL`` (within ~1e-4 rad = 0.006° of parallel or
#: antiparallel) count as parallel and are returned as NaN. Heading rests on
#: the field's component across gravity; below this it is under 1e-4 of the
#: field, so any real sensor noise makes it arbitrary, and even float64
#: rounding costs the Wahba solvers (QUEST, SVD, Davenport, whose error grows
#: like 3e-15 / sin²(angle)) more than 1e-7 rad. Kernels get it as an
#: argument: numba would freeze a global into the on-disk cache of other modules.
PARALLEL_SIN_TOL = 1e-4

# Docstring sections the acc+mag estimators share, put in by :func:`shared_doc`.
_DOC_SECTIONS = {
    "acc_mag_frame": """acc : array_like, (N, 3) or (3,)
        Accelerometer, sensor frame, any unit (m/s²); at rest +g up. Direction only.
    mag : array_like, same shape as ``acc``
        Magnetometer, sensor frame, any unit (µT). Direction only.
    frame : {'ENU', 'NED', 'NWU'}
        Earth frame of the result (default ENU); references are
        :func:`wsnmocap.frames.gravity_reference` and
        :func:`wsnmocap.frames.magnetic_reference` of that frame.""",
    "wahba_dip_weights": """dip : float or None
        Magnetic dip of the reference field (rad, positive down, strictly
        within (-π/2, π/2)). ``None`` takes each sample's own dip (angle between
        acc and mag), which makes the problem consistent so the solution maps
        both measured directions exactly (it then equals :func:`triad`).
    weights : (float, float)
        Positive weights ``(acc_w, mag_w)`` of the two observations (only their
        ratio matters; they matter only with a fixed ``dip``). Ratios beyond
        ~1e6 shrink the eigenvalue gap and cost accuracy (~1e-16 × ratio rad).""",
    "returns": """Returns
    -------
    numpy.ndarray, (N, 4) or (4,)
        Unit quaternions, Hamilton, scalar first, ``w >= 0``, sensor to
        ``frame`` (``v_earth = q ⊗ v_sensor ⊗ q*``). Degenerate rows (non-finite,
        zero vector, acc ∥ mag) are all-NaN; see
        :func:`wsnmocap.estimators.valid_mask`.""",
}
_DOC_SECTIONS["wahba_parameters_returns"] = (
    "Parameters\n    ----------\n    " + _DOC_SECTIONS["acc_mag_frame"] + "\n    " + _DOC_SECTIONS["wahba_dip_weights"]
    + "\n\n    " + _DOC_SECTIONS["returns"]
)


def shared_doc(fn):
    """Fill the ``%(name)s`` placeholders of ``fn``'s docstring with the shared sections above.

    One wording of the parameters and results every estimator has (acc, mag,
    frame, the Wahba solvers' dip and weights, the returned quaternions).
    """
    doc = fn.__doc__
    for name, text in _DOC_SECTIONS.items():
        doc = doc.replace(f"%({name})s", text)
    if "%(" in doc:
        raise ValueError(f"{fn.__name__}: unknown docstring placeholder in {doc[doc.index('%('):][:40]!r}")
    fn.__doc__ = doc
    return fn


def prepare(acc, mag, frame, dip):
    """Validate the common arguments.

    Returns ``(acc2d, mag2d, single, frame, up, north, fixed_dip, sin_dip, cos_dip)``
    with ``acc2d``/``mag2d`` C-contiguous ``(N, 3)`` float64 arrays.
    """
    a = as_row_or_rows(acc, "acc", 3)
    m = as_row_or_rows(mag, "mag", 3)
    if a.shape != m.shape:
        raise ValueError(f"acc and mag must have the same shape (same number of rows), got {a.shape} and {m.shape}")
    single = a.ndim == 1
    a2 = np.ascontiguousarray(a.reshape(-1, 3))
    m2 = np.ascontiguousarray(m.reshape(-1, 3))
    f = frames.check_frame(frame)
    up = frames.gravity_reference(f)
    north = frames.magnetic_reference(0.0, f)
    if dip is None:
        fixed, sd, cd = False, 0.0, 1.0
    else:
        try:
            d = float(dip)
        except (TypeError, ValueError):
            raise ValueError(f"dip must be None or a finite angle in rad, got {dip!r}") from None
        # |dip| = π/2 puts the field along gravity: the reference pair then fixes no heading.
        if not np.isfinite(d) or abs(d) >= np.pi / 2:
            raise ValueError(f"dip must be None or a finite angle strictly within (-pi/2, pi/2) rad, got {dip!r}")
        fixed, sd, cd = True, float(np.sin(d)), float(np.cos(d))
    return a2, m2, single, f, up, north, fixed, sd, cd


def run_wahba_kernel(kernel, acc, mag, frame, dip, weights) -> np.ndarray:
    """Check the inputs and run a Wahba solver's kernel that writes ``(N, 4)`` quaternions (scalar first, sensor→``frame``)."""
    a, m, single, _, up, north, fixed, sd, cd = prepare(acc, mag, frame, dip)
    wa, wm = check_weights(weights)
    out = np.empty((a.shape[0], 4))
    kernel(a, m, up, north, fixed, sd, cd, wa, wm, PARALLEL_SIN_TOL, out)
    return finish(out, single)


def check_weights(weights) -> tuple[float, float]:
    """Two finite, positive weights ``(acc_w, mag_w)``, returned scaled to sum to 1."""
    try:
        w = np.asarray(weights, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"weights must be two positive numbers (acc_w, mag_w), got {weights!r}") from None
    if w.shape != (2,) or not np.all(np.isfinite(w)) or np.any(w <= 0.0):
        raise ValueError(f"weights must be two finite positive numbers (acc_w, mag_w), got {weights!r}")
    s = w[0] + w[1]
    return float(w[0] / s), float(w[1] / s)


def finish(q: np.ndarray, single: bool) -> np.ndarray:
    """Drop the row axis again for single-sample input."""
    return q[0] if single else q


# ----------------------------------------------------------------- numba kernels
@njit(cache=True, inline="always", error_model="numpy")
def _unit_s(x, y, z):
    """Unit vector of a finite 3-vector, scaled first so tiny or huge inputs neither under- nor overflow.

    Returns ``(ok, ux, uy, uz)``; ``ok`` is False for a zero vector.
    """
    s = max(abs(x), abs(y), abs(z))
    if s == 0.0:
        return False, 0.0, 0.0, 0.0
    # Reciprocals and products: divisions dominate these short kernels.
    inv = 1.0 / s
    x *= inv
    y *= inv
    z *= inv
    inv = 1.0 / np.sqrt(x * x + y * y + z * z)
    return True, x * inv, y * inv, z * inv


@njit(cache=True, inline="always", error_model="numpy")
def unit_pair_s(ax, ay, az, mx, my, mz, tol):
    """Unit accelerometer and magnetometer vectors of one row plus the sample's own dip.

    Returns ``(ok, âx, ây, âz, m̂x, m̂y, m̂z, sin_dip, cos_dip)`` where the dip is
    the one that makes the measurement consistent: ``sin = −â·m̂``,
    ``cos = |â × m̂|``. ``ok`` is False for non-finite entries, zero vectors and
    (anti)parallel vectors (``|â × m̂| < tol``, :data:`PARALLEL_SIN_TOL`).
    """
    bad = (False, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    if not (np.isfinite(ax) and np.isfinite(ay) and np.isfinite(az)):
        return bad
    if not (np.isfinite(mx) and np.isfinite(my) and np.isfinite(mz)):
        return bad
    oka, ax, ay, az = _unit_s(ax, ay, az)
    okm, mx, my, mz = _unit_s(mx, my, mz)
    if not (oka and okm):
        return bad
    cx = ay * mz - az * my
    cy = az * mx - ax * mz
    cz = ax * my - ay * mx
    c = np.sqrt(cx * cx + cy * cy + cz * cz)
    if c < tol:
        return bad
    s = -(ax * mx + ay * my + az * mz)
    return True, ax, ay, az, mx, my, mz, s, c


@njit(cache=True, inline="always", error_model="numpy")
def half_angle_s(c, s):
    """``(cos θ/2, sin θ/2)`` up to a common sign from ``(cos θ, sin θ)`` scaled by any r > 0.

    Uses ``[r + c, s]`` for ``c >= 0`` and ``[s, r − c]`` otherwise, so neither
    branch subtracts nearly equal numbers (the textbook ``sqrt((1 ± cos)/2)``
    loses half the digits near 0° and 180°).
    """
    r = np.sqrt(c * c + s * s)
    if c >= 0.0:
        h0 = r + c
        h1 = s
    else:
        h0 = s
        h1 = r - c
    inv = 1.0 / np.sqrt(h0 * h0 + h1 * h1)
    return h0 * inv, h1 * inv


@njit(cache=True, inline="always", error_model="numpy")
def store_canonical_s(out, i, w, x, y, z):
    """Write a quaternion into row ``i`` of ``out``, unit-normalised, with ``w >= 0``."""
    inv = 1.0 / np.sqrt(w * w + x * x + y * y + z * z)
    if w < 0.0:
        inv = -inv
    out[i, 0] = w * inv
    out[i, 1] = x * inv
    out[i, 2] = y * inv
    out[i, 3] = z * inv


@njit(cache=True, inline="always", error_model="numpy")
def store_nan_s(out, i):
    for k in range(out.shape[1]):
        out[i, k] = np.nan


@njit(cache=True, error_model="numpy")
def profile_matrix_s(B, wa, wm, ax, ay, az, mx, my, mz, ux, uy, uz, rx, ry, rz):
    """Fill ``B = wa·â·upᵀ + wm·m̂·r_magᵀ`` (sensor × earth), Shuster's attitude profile matrix.

    With this ``B`` the orientation ``q`` (sensor to earth) maximises
    ``qᵀ K q`` for Davenport's ``K = [[σ, zᵀ], [z, S − σI]]``, ``σ = tr B``,
    ``S = B + Bᵀ``, ``z = [B₁₂ − B₂₁, B₂₀ − B₀₂, B₀₁ − B₁₀]`` (scalar first).
    """
    a = (ax, ay, az)
    m = (mx, my, mz)
    u = (ux, uy, uz)
    r = (rx, ry, rz)
    for i in range(3):
        for j in range(3):
            B[i, j] = wa * a[i] * u[j] + wm * m[i] * r[j]


@njit(cache=True, inline="always", error_model="numpy")
def mag_reference_s(up, north, fixed_dip, sin_fixed, cos_fixed, sin_sample, cos_sample):
    """Unit earth-field reference ``cos(dip)·north − sin(dip)·up``, dip fixed or the sample's own."""
    if fixed_dip:
        s = sin_fixed
        c = cos_fixed
    else:
        s = sin_sample
        c = cos_sample
    return (
        c * north[0] - s * up[0],
        c * north[1] - s * up[1],
        c * north[2] - s * up[2],
    )
