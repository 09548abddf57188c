"""Joint angles from the orientations of two adjacent body segments.

Quaternions are Hamilton, scalar first ``[w, x, y, z]``; each rotates its
segment's (sensor) frame into the earth frame (ENU): ``v_e = q ⊗ v_s ⊗ q*``.
All angles are radians.

Two elbow-angle definitions are offered:

* :func:`pitch_difference_angle`, the paper's definition (De Vito et al.,
  Section II): pitch of the child (forearm) minus pitch of the parent
  (humerus);
* :func:`relative_rotation_angle`, the angle of the relative orientation
  ``q_parent⁻¹ ⊗ q_child``, which does not depend on the earth frame or on
  any Euler convention.

Pitch convention
----------------
``pitch(q) = to_euler(q, 'ZYX')[:, 1]``: the middle angle of the intrinsic
yaw–pitch–roll sequence in ENU, in ``[-π/2, π/2]``. It equals
``-asin(x_e · up)`` where ``x_e`` is the sensor x axis in the earth frame, so
pitch is positive when the sensor x axis points *below* the horizon.

The simulator (:mod:`wsnmocap.simulation`) points each segment's x axis
*proximally* (from the distal end towards the proximal joint), so a segment's
pitch is the elevation of its distal end above the horizontal: −90° hanging
straight down, 0° horizontal, +90° straight up. Pitch therefore rises while
the arm is raised, and with the humerus fixed the pitch difference grows as
the elbow flexes (forearm raised forward). Both angles agree (up to sign) for
rotations about the common pitch axis as long as neither segment passes the
vertical, where pitch folds back.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import quaternion as qt

__all__ = [
    "Joint",
    "ELBOW",
    "relative_orientation",
    "pitch",
    "pitch_difference_angle",
    "relative_rotation_angle",
    "euler_decomposition",
]


def _pair(q_parent, q_child) -> tuple[np.ndarray, np.ndarray]:
    qp = qt.as_quat_array(q_parent, "q_parent")
    qc = qt.as_quat_array(q_child, "q_child")
    try:
        np.broadcast_shapes(qp.shape, qc.shape)
    except ValueError:
        raise ValueError(
            f"q_parent and q_child must have matching shapes, got {qp.shape} and {qc.shape}"
        ) from None
    return qp, qc


def relative_orientation(q_parent, q_child) -> np.ndarray:
    """Orientation of the child frame relative to the parent frame, ``q_parent⁻¹ ⊗ q_child``.

    Inputs are unit scalar-first quaternions (``(4,)`` or ``(N, 4)``, rows
    broadcast) rotating each segment's frame into the same earth frame. The
    result rotates child-frame vectors into the parent frame
    (``v_parent = r ⊗ v_child ⊗ r*``).
    """
    qp, qc = _pair(q_parent, q_child)
    return qt.multiply(qt.conjugate(qp), qc)


def pitch(q) -> np.ndarray:
    """Pitch (rad, ``[-π/2, π/2]``) of unit scalar-first sensor-to-ENU quaternions.

    ``to_euler(q, 'ZYX')[..., 1]``: positive when the sensor x axis points
    below the horizon. With the simulator's segment frames (x pointing
    proximally) it is the elevation of the segment's distal end.
    """
    return qt.to_euler(qt.as_quat_array(q), "ZYX")[..., 1]


def pitch_difference_angle(q_parent, q_child) -> np.ndarray:
    """Joint angle as ``pitch(q_child) − pitch(q_parent)`` (rad), the paper's elbow angle.

    Inputs are unit scalar-first sensor-to-ENU quaternions, ``(4,)`` or
    ``(N, 4)``. With the simulator's conventions this is 0 with the elbow
    straight and positive for elbow flexion in the pitch plane. Meaningful
    only while both segments move about a common horizontal axis and stay away
    from the vertical (pitch ±90°), where pitch is not a rotation coordinate.
    """
    qp, qc = _pair(q_parent, q_child)
    return pitch(qc) - pitch(qp)


def relative_rotation_angle(q_parent, q_child) -> np.ndarray:
    """Angle (rad, ``[0, π]``) of the relative rotation ``q_parent⁻¹ ⊗ q_child``.

    Inputs are unit scalar-first quaternions in a common earth frame. The
    angle does not depend on that frame nor on any Euler convention; it is 0
    when both segment frames coincide.
    """
    qp, qc = _pair(q_parent, q_child)
    # The angle of q_c ⊗ q_p* equals that of q_p* ⊗ q_c (they are conjugate rotations).
    return qt.angle_between(qc, qp)


def euler_decomposition(q_parent, q_child, seq: str = "ZXY") -> np.ndarray:
    """Euler/Cardan angles (rad) of the relative orientation ``q_parent⁻¹ ⊗ q_child``.

    ``seq`` uses :func:`wsnmocap.quaternion.to_euler` notation (upper case
    intrinsic, e.g. ``'ZXY'``, the ISB recommendation for the elbow once the
    segment frames follow ISB axes). Returns ``(N, 3)`` (or ``(3,)``) in the
    order ``seq`` names the axes. Quaternions are unit, scalar first.
    """
    return qt.to_euler(relative_orientation(q_parent, q_child), seq)


@dataclass(frozen=True)
class Joint:
    """A joint between two named segments; the parent is the proximal one.

    The methods take a mapping from segment name to unit scalar-first
    sensor-to-earth quaternions ``(N, 4)`` (e.g. ``ArmRecording.orientations``).
    """

    name: str
    parent: str
    child: str

    def _get(self, orientations) -> tuple[np.ndarray, np.ndarray]:
        missing = [s for s in (self.parent, self.child) if s not in orientations]
        if missing:
            raise ValueError(f"orientations has no segment {missing[0]!r} needed by joint {self.name!r}")
        return orientations[self.parent], orientations[self.child]

    def relative_orientation(self, orientations) -> np.ndarray:
        """``q_parent⁻¹ ⊗ q_child`` (scalar first, child frame to parent frame)."""
        return relative_orientation(*self._get(orientations))

    def pitch_difference_angle(self, orientations) -> np.ndarray:
        """Child pitch minus parent pitch (rad); see :func:`pitch_difference_angle`."""
        return pitch_difference_angle(*self._get(orientations))

    def relative_rotation_angle(self, orientations) -> np.ndarray:
        """Angle (rad) of ``q_parent⁻¹ ⊗ q_child``; see :func:`relative_rotation_angle`."""
        return relative_rotation_angle(*self._get(orientations))

    def euler_decomposition(self, orientations, seq: str = "ZXY") -> np.ndarray:
        """Euler angles (rad) of the relative orientation; see :func:`euler_decomposition`."""
        return euler_decomposition(*self._get(orientations), seq)


#: The elbow of the simulated arm: forearm relative to humerus.
ELBOW = Joint("elbow", "humerus", "forearm")
