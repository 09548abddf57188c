"""Earth frames (ENU, NED, NWU) and the reference vectors the estimators aim at.

An orientation ``q`` (Hamilton, scalar first ``[w, x, y, z]``) rotates
sensor-frame vectors into an earth frame. wsnmocap works in **ENU** (x east,
y north, z up) internally; NED (x north, y east, z down) and NWU (x north,
y west, z up) are offered at the edges through :func:`convert`.

References, in the frame named:

* gravity: an accelerometer at rest measures the specific force, which points
  *up* (``+z`` in ENU and NWU, ``-z`` in NED), of magnitude g;
* earth magnetic field: horizontal component towards magnetic north, vertical
  component down by the dip (inclination) angle, positive in the northern
  hemisphere.
"""

from __future__ import annotations

import numpy as np

from . import quaternion as qt

__all__ = [
    "FRAMES",
    "STANDARD_GRAVITY",
    "check_frame",
    "frame_rotation",
    "convert",
    "gravity_reference",
    "magnetic_reference",
    "dip_from_static",
    "magnetic_reference_from_static",
]

#: Frames wsnmocap knows, by name.
FRAMES = ("ENU", "NED", "NWU")

#: Standard gravity, m/s² (CGPM 1901).
STANDARD_GRAVITY = 9.80665

# Matrices C with v_frame = C · v_ENU.
_FROM_ENU = {
    "ENU": np.eye(3),
    "NED": np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]]),
    "NWU": np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]),
}


def check_frame(frame: str) -> str:
    """Return the canonical (upper-case) frame name or raise ``ValueError`` naming it."""
    f = str(frame).upper()
    if f not in FRAMES:
        raise ValueError(f"unknown earth frame {frame!r}; choose one of {', '.join(FRAMES)}")
    return f


def frame_rotation(src: str, dst: str) -> np.ndarray:
    """Scalar-first quaternion taking vectors in earth frame ``src`` to ``dst``."""
    c = _FROM_ENU[check_frame(dst)] @ _FROM_ENU[check_frame(src)].T
    return qt.from_matrix(c)


def convert(q, src: str, dst: str) -> np.ndarray:
    """Re-express sensor-to-earth orientations (scalar first) from frame ``src`` in ``dst``.

    ``q_dst = r ⊗ q_src`` with ``r`` = :func:`frame_rotation` ``(src, dst)``;
    the sensor frame is unchanged.
    """
    q = qt.as_quat_array(q)
    if check_frame(src) == check_frame(dst):
        return q.copy()
    return qt.multiply(frame_rotation(src, dst), q)


def gravity_reference(frame: str = "ENU", g: float = 1.0) -> np.ndarray:
    """Specific force of a sensor at rest in ``frame`` (points up), magnitude ``g``."""
    return _FROM_ENU[check_frame(frame)] @ np.array([0.0, 0.0, g])


def magnetic_reference(dip: float, frame: str = "ENU", magnitude: float = 1.0) -> np.ndarray:
    """Earth field in ``frame`` for a dip angle ``dip`` (rad, positive = pointing down).

    ``magnitude`` in any unit (µT by convention); the horizontal part points to
    magnetic north.
    """
    if not np.isfinite(dip) or abs(dip) > np.pi / 2:
        raise ValueError(f"dip must be a finite angle within [-pi/2, pi/2] rad, got {dip}")
    m_enu = magnitude * np.array([0.0, np.cos(dip), -np.sin(dip)])
    return _FROM_ENU[check_frame(frame)] @ m_enu


def _static_means(acc, mag) -> tuple[np.ndarray, np.ndarray]:
    acc = np.asarray(acc, dtype=np.float64).reshape(-1, 3)
    mag = np.asarray(mag, dtype=np.float64).reshape(-1, 3)
    if acc.shape != mag.shape:
        raise ValueError(f"acc and mag must have the same shape, got {acc.shape} and {mag.shape}")
    ok = np.all(np.isfinite(acc), axis=1) & np.all(np.isfinite(mag), axis=1)
    if not np.any(ok):
        raise ValueError("no finite accelerometer/magnetometer sample in the static stretch")
    a = acc[ok].mean(axis=0)
    m = mag[ok].mean(axis=0)
    if np.linalg.norm(a) == 0 or np.linalg.norm(m) == 0:
        raise ValueError("mean accelerometer or magnetometer vector of the static stretch is zero")
    return a, m


def dip_from_static(acc, mag) -> float:
    """Dip angle (rad) from a static stretch of sensor-frame accelerometer and magnetometer data.

    The angle between the mean specific force (up) and the mean field does not
    depend on the sensor's orientation: ``sin(dip) = -â·m̂``.
    """
    a, m = _static_means(acc, mag)
    s = -np.dot(a, m) / (np.linalg.norm(a) * np.linalg.norm(m))
    return float(np.arcsin(np.clip(s, -1.0, 1.0)))


def magnetic_reference_from_static(acc, mag, frame: str = "ENU") -> np.ndarray:
    """Earth-field reference in ``frame`` estimated from a static stretch (magnitude kept)."""
    _, m = _static_means(acc, mag)
    return magnetic_reference(dip_from_static(acc, mag), frame, float(np.linalg.norm(m)))
