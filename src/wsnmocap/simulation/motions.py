"""Scripted motions of the two-segment arm (humerus, forearm).

A :class:`Motion` maps times ``t`` (s, ``(N,)``) to each segment's
orientation: unit Hamilton quaternions, scalar first ``[w, x, y, z]``,
rotating segment-frame vectors into ENU (``v_e = q ⊗ v_s ⊗ q*``). It also
gives each segment's angular velocity and angular acceleration in its own
(body) frame, analytic where the motion allows and otherwise by high-order
central differences of the orientation function.

Segment frame (both segments)
-----------------------------
* ``x`` along the segment's long axis, pointing **proximally** (from the
  distal end towards the proximal joint: elbow → shoulder for the humerus,
  wrist → elbow for the forearm);
* ``y`` lateral: the flexion axis of shoulder and elbow (to the subject's
  right for a right arm);
* ``z = x × y``: anterior while the arm hangs in the neutral pose.

In the neutral pose (arm hanging, elbow straight, subject facing north) the
segment axes are ``x`` up, ``y`` east, ``z`` north. With this frame the ENU
pitch ``to_euler(q, 'ZYX')[:, 1]`` (see :mod:`wsnmocap.joints`) is the
elevation of the segment's distal end: −90° hanging, 0° horizontal. Shoulder
flexion ``φ`` and elbow flexion ``ε`` are positive rotations about ``y``
that raise the distal end forwards, so::

    q_humerus = H(heading) ⊗ Q_NEUTRAL ⊗ R_y(φ),    pitch_humerus = φ − 90°
    q_forearm = q_humerus ⊗ R_y(ε),                  pitch_forearm = φ + ε − 90°

and the paper's elbow angle (forearm pitch − humerus pitch) equals ``ε``.
``H(heading)`` turns the whole subject about the vertical, counter-clockwise
seen from above (``heading = π/2`` faces west).

Angles are radians, times seconds, rates rad/s.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np

from .. import quaternion as qt

__all__ = [
    "SEGMENTS",
    "Q_NEUTRAL",
    "Motion",
    "PlanarArmMotion",
    "Static",
    "ArmExtension",
    "ElbowFlexion",
    "LinearPitch",
    "RandomMotion",
    "minimum_jerk",
    "planar_arm_orientations",
    "body_rate_numerical",
]

#: Segment names, proximal first.
SEGMENTS = ("humerus", "forearm")

#: Neutral pose (arm hanging, subject facing north): segment x up, y east, z north.
Q_NEUTRAL = qt.from_euler("ZYX", np.array([-np.pi / 2, -np.pi / 2, 0.0]))

# Step (s) of the central differences. With 5-point stencils the truncation error is
# O(h⁴)·|f⁽⁵⁾| ≈ 1e-12·|f⁽⁵⁾| for human motion (|f⁽⁵⁾| ≲ 1e3), far below the round-off
# floor eps/h ≈ 1e-13; a smaller h would only trade truncation for round-off.
DIFF_STEP = 1e-3


def _check_times(t) -> np.ndarray:
    arr = np.asarray(t, dtype=np.float64)
    if arr.ndim != 1:
        raise ValueError(f"t must be a 1-D array of times, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError("t must contain only finite times")
    return arr


def _check_finite(name: str, value, positive: bool = False, nonnegative: bool = False) -> float:
    v = float(value)
    if not np.isfinite(v):
        raise ValueError(f"{name} must be finite, got {value}")
    if positive and v <= 0.0:
        raise ValueError(f"{name} must be > 0, got {value}")
    if nonnegative and v < 0.0:
        raise ValueError(f"{name} must be >= 0, got {value}")
    return v


def _rot_y(angle: np.ndarray) -> np.ndarray:
    half = 0.5 * np.asarray(angle, dtype=np.float64)
    out = np.zeros(half.shape + (4,))
    out[..., 0] = np.cos(half)
    out[..., 2] = np.sin(half)
    return out


def _heading_quat(heading: float) -> np.ndarray:
    return np.array([np.cos(0.5 * heading), 0.0, 0.0, np.sin(0.5 * heading)])


def planar_arm_orientations(shoulder_flexion, elbow_flexion, heading: float = 0.0) -> dict[str, np.ndarray]:
    """Segment orientations of an arm moving in its sagittal plane.

    ``shoulder_flexion`` ``φ`` and ``elbow_flexion`` ``ε`` (rad, arrays of the
    same shape) are rotations about the lateral segment axis ``y``; see the
    module docstring for the frames. Returns ``{"humerus": q_h, "forearm":
    q_f}``, unit scalar-first segment-to-ENU quaternions.
    """
    phi = np.asarray(shoulder_flexion, dtype=np.float64)
    eps = np.asarray(elbow_flexion, dtype=np.float64)
    base = qt.multiply(_heading_quat(heading), Q_NEUTRAL)
    # R_y(φ) R_y(ε) = R_y(φ + ε): both joints share the pitch axis.
    return {
        "humerus": qt.multiply(base, _rot_y(phi)),
        "forearm": qt.multiply(base, _rot_y(phi + eps)),
    }


def body_rate_numerical(orientation_fn, t, h: float = DIFF_STEP) -> np.ndarray:
    """Body-frame angular velocity (rad/s) of ``orientation_fn(t)`` by 5-point differences.

    ``orientation_fn`` maps times ``(N,)`` to unit scalar-first quaternions
    ``(N, 4)``. Uses ``ω_b = 2·vec(q* ⊗ q̇)`` with ``q̇`` from the fourth-order
    central stencil; the neighbours are sign-aligned with ``q(t)`` so the
    function need not be sign-continuous.
    """
    t = _check_times(t)
    q0 = orientation_fn(t)

    def aligned(dt):
        q = orientation_fn(t + dt)
        return q * np.where(np.sum(q * q0, axis=-1, keepdims=True) < 0.0, -1.0, 1.0)

    dq = (-aligned(2 * h) + 8.0 * aligned(h) - 8.0 * aligned(-h) + aligned(-2 * h)) / (12.0 * h)
    return 2.0 * qt.multiply(qt.conjugate(q0), dq)[:, 1:]


def _derivative(fn, t: np.ndarray, h: float = DIFF_STEP) -> np.ndarray:
    return (-fn(t + 2 * h) + 8.0 * fn(t + h) - 8.0 * fn(t - h) + fn(t - 2 * h)) / (12.0 * h)


class Motion(ABC):
    """Orientation trajectory of the arm's segments; subclass to add motions.

    Subclasses implement :meth:`orientations` and :attr:`duration`; they
    should override :meth:`angular_velocity` and
    :meth:`angular_acceleration` with analytic expressions when they can (the
    defaults differentiate numerically). Motions must be defined for all
    real ``t`` (the simulator evaluates them slightly outside
    ``[0, duration]``) and be smooth.
    """

    segments: tuple[str, ...] = SEGMENTS

    @property
    @abstractmethod
    def duration(self) -> float:
        """Natural length of the motion, s (the default simulation length)."""

    @abstractmethod
    def orientations(self, t) -> dict[str, np.ndarray]:
        """Unit scalar-first segment-to-ENU quaternions ``(N, 4)`` per segment at times ``t``."""

    def __call__(self, t) -> dict[str, np.ndarray]:
        return self.orientations(t)

    def angular_velocity(self, t) -> dict[str, np.ndarray]:
        """Angular velocity of each segment in its own frame, rad/s ``(N, 3)``."""
        t = _check_times(t)
        return {s: body_rate_numerical(lambda tt, s=s: self.orientations(tt)[s], t) for s in self.segments}

    def angular_acceleration(self, t) -> dict[str, np.ndarray]:
        """Time derivative of :meth:`angular_velocity` (body frame), rad/s² ``(N, 3)``.

        For a body-frame rate ``ω_b`` this is also the inertial angular
        acceleration expressed in the body frame (``ω × ω = 0``).
        """
        t = _check_times(t)
        return {s: _derivative(lambda tt, s=s: self.angular_velocity(tt)[s], t) for s in self.segments}


class PlanarArmMotion(Motion):
    """Motion in the sagittal plane given by shoulder and elbow flexion angles.

    Subclasses implement :meth:`joint_angles`; orientations, angular
    velocities and accelerations then follow analytically (both joints rotate
    about the shared lateral axis ``y``).
    """

    heading: float = 0.0

    @abstractmethod
    def joint_angles(self, t: np.ndarray) -> tuple[np.ndarray, ...]:
        """``(φ, φ̇, φ̈, ε, ε̇, ε̈)``: shoulder and elbow flexion (rad) and derivatives."""

    def orientations(self, t) -> dict[str, np.ndarray]:
        t = _check_times(t)
        phi, _, _, eps, _, _ = self.joint_angles(t)
        return planar_arm_orientations(phi, eps, self.heading)

    def angular_velocity(self, t) -> dict[str, np.ndarray]:
        t = _check_times(t)
        _, dphi, _, _, deps, _ = self.joint_angles(t)
        return {"humerus": _about_y(dphi), "forearm": _about_y(dphi + deps)}

    def angular_acceleration(self, t) -> dict[str, np.ndarray]:
        t = _check_times(t)
        _, _, ddphi, _, _, ddeps = self.joint_angles(t)
        return {"humerus": _about_y(ddphi), "forearm": _about_y(ddphi + ddeps)}


def _about_y(rate: np.ndarray) -> np.ndarray:
    out = np.zeros(np.shape(rate) + (3,))
    out[..., 1] = rate
    return out


def _const(t: np.ndarray, value: float) -> np.ndarray:
    return np.full(t.shape, float(value))


def minimum_jerk(tau) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Minimum-jerk profile ``s = 10τ³ − 15τ⁴ + 6τ⁵`` and its derivatives in ``τ``.

    ``τ`` is clipped to ``[0, 1]`` (rest outside); returns ``(s, ds/dτ,
    d²s/dτ²)``. Position, velocity and acceleration are continuous at both
    ends (Flash & Hogan, 1985).
    """
    x = np.clip(np.asarray(tau, dtype=np.float64), 0.0, 1.0)
    s = x**3 * (10.0 + x * (-15.0 + 6.0 * x))
    ds = 30.0 * x**2 * (1.0 - x) ** 2
    dds = 60.0 * x * (1.0 - x) * (1.0 - 2.0 * x)
    return s, ds, dds


@dataclass(frozen=True)
class Static(PlanarArmMotion):
    """Arm held still at fixed shoulder and elbow flexion (rad)."""

    shoulder_flexion: float = 0.0
    elbow_flexion: float = 0.0
    heading: float = 0.0
    length: float = 10.0

    def __post_init__(self):
        _check_finite("length", self.length, positive=True)

    @property
    def duration(self) -> float:
        return float(self.length)

    def joint_angles(self, t):
        z = np.zeros(t.shape)
        return _const(t, self.shoulder_flexion), z, z, _const(t, self.elbow_flexion), z, z


@dataclass(frozen=True)
class ArmExtension(PlanarArmMotion):
    """The paper's 90° arm extension: humerus and forearm raised together, elbow straight.

    The shoulder flexes from ``start_flexion`` by ``amplitude`` (default
    π/2: from hanging, humerus pitch −90°, to horizontal, pitch 0°) along a
    minimum-jerk profile lasting ``movement_time``, after ``rest_before`` and
    followed by ``rest_after`` seconds of rest. The elbow stays at
    ``elbow_flexion`` (0: straight), so the ideal elbow angle is constant.
    With the defaults the paper's loss "right after 80 samples" (1.6 s at
    50 Hz) falls in the middle of the movement (1.0–3.0 s).
    """

    amplitude: float = np.pi / 2
    movement_time: float = 2.0
    rest_before: float = 1.0
    rest_after: float = 2.0
    start_flexion: float = 0.0
    elbow_flexion: float = 0.0
    heading: float = 0.0

    def __post_init__(self):
        _check_finite("amplitude", self.amplitude)
        _check_finite("movement_time", self.movement_time, positive=True)
        _check_finite("rest_before", self.rest_before, nonnegative=True)
        _check_finite("rest_after", self.rest_after, nonnegative=True)
        _check_finite("start_flexion", self.start_flexion)
        _check_finite("elbow_flexion", self.elbow_flexion)

    @property
    def duration(self) -> float:
        return self.rest_before + self.movement_time + self.rest_after

    def joint_angles(self, t):
        T = self.movement_time
        s, ds, dds = minimum_jerk((t - self.rest_before) / T)
        z = np.zeros(t.shape)
        phi = self.start_flexion + self.amplitude * s
        return phi, self.amplitude * ds / T, self.amplitude * dds / T**2, _const(t, self.elbow_flexion), z, z


@dataclass(frozen=True)
class ElbowFlexion(PlanarArmMotion):
    """Elbow flexion–extension cycles with the humerus held still.

    After ``rest_before`` s the elbow angle follows
    ``ε = min_angle + amplitude·(1 − cos 2πf(t − rest_before))/2`` for
    ``cycles`` full cycles, so it swings between ``min_angle`` (default 0,
    straight) and ``min_angle + amplitude``, then rests for ``rest_after`` s.
    Velocity is continuous; the angular acceleration steps at the onset and
    end of the cycles, as in a real start.
    """

    amplitude: float = np.pi / 2
    frequency: float = 0.5
    cycles: int = 5
    min_angle: float = 0.0
    shoulder_flexion: float = 0.0
    rest_before: float = 1.0
    rest_after: float = 1.0
    heading: float = 0.0

    def __post_init__(self):
        _check_finite("amplitude", self.amplitude)
        _check_finite("frequency", self.frequency, positive=True)
        if int(self.cycles) != self.cycles or self.cycles < 1:
            raise ValueError(f"cycles must be a positive integer, got {self.cycles}")
        _check_finite("min_angle", self.min_angle)
        _check_finite("shoulder_flexion", self.shoulder_flexion)
        _check_finite("rest_before", self.rest_before, nonnegative=True)
        _check_finite("rest_after", self.rest_after, nonnegative=True)

    @property
    def duration(self) -> float:
        return self.rest_before + self.cycles / self.frequency + self.rest_after

    def joint_angles(self, t):
        w = 2.0 * np.pi * self.frequency
        u = t - self.rest_before
        moving = (u >= 0.0) & (u <= self.cycles / self.frequency)
        half = 0.5 * self.amplitude
        eps = self.min_angle + np.where(moving, half * (1.0 - np.cos(w * u)), 0.0)
        deps = np.where(moving, half * w * np.sin(w * u), 0.0)
        ddeps = np.where(moving, half * w * w * np.cos(w * u), 0.0)
        z = np.zeros(t.shape)
        return _const(t, self.shoulder_flexion), z, z, eps, deps, ddeps


@dataclass(frozen=True)
class LinearPitch(PlanarArmMotion):
    """Slow raise at constant rate: humerus pitch grows linearly in time (paper, Section II).

    Shoulder flexion ``φ = start_flexion + rate·t`` with the elbow fixed at
    ``elbow_flexion``. The defaults (start 30° flexion = pitch −60°, 2°/s,
    60 s) sweep the humerus pitch from −60° to +60° without touching the
    ±90° pitch singularity; the paper injects its loss after 40 s.
    """

    rate: float = np.deg2rad(2.0)
    length: float = 60.0
    start_flexion: float = np.deg2rad(30.0)
    elbow_flexion: float = 0.0
    heading: float = 0.0

    def __post_init__(self):
        _check_finite("rate", self.rate)
        _check_finite("length", self.length, positive=True)
        _check_finite("start_flexion", self.start_flexion)
        _check_finite("elbow_flexion", self.elbow_flexion)

    @property
    def duration(self) -> float:
        return float(self.length)

    def joint_angles(self, t):
        z = np.zeros(t.shape)
        return self.start_flexion + self.rate * t, _const(t, self.rate), z, _const(t, self.elbow_flexion), z, z


def _right_jacobian(r: np.ndarray) -> np.ndarray:
    """SO(3) right Jacobian ``J_r(r)``: ``d/dt exp(r) = exp(r)·(J_r(r) ṙ)^``, ``(N, 3, 3)``."""
    theta = np.linalg.norm(r, axis=-1)
    small = theta < 1e-4
    th = np.where(small, 1.0, theta)
    th2 = theta * theta
    # Series where θ is tiny so that (1 − cos θ)/θ² and (θ − sin θ)/θ³ keep their digits.
    a = np.where(small, 0.5 - th2 / 24.0, (1.0 - np.cos(th)) / th**2)
    b = np.where(small, 1.0 / 6.0 - th2 / 120.0, (th - np.sin(th)) / th**3)
    k = np.zeros(r.shape[:-1] + (3, 3))
    k[..., 0, 1], k[..., 0, 2] = -r[..., 2], r[..., 1]
    k[..., 1, 0], k[..., 1, 2] = r[..., 2], -r[..., 0]
    k[..., 2, 0], k[..., 2, 1] = -r[..., 1], r[..., 0]
    eye = np.broadcast_to(np.eye(3), k.shape)
    return eye - a[..., None, None] * k + b[..., None, None] * (k @ k)


@dataclass(frozen=True)
class RandomMotion(Motion):
    """Smooth random motion: sums of random low-frequency sinusoids in rotation-vector space.

    The humerus is ``H ⊗ Q_NEUTRAL ⊗ exp(r_h(t))`` and the forearm
    ``q_humerus ⊗ exp(r_e(t))`` with ``r_e`` offset by ``elbow_offset`` about
    the flexion axis. Each rotation vector is a sum of ``n_components``
    sinusoids per axis with frequencies uniform in ``[min_frequency,
    max_frequency]`` Hz, random phases and Gaussian amplitudes scaled so each
    axis has RMS ``amplitude`` rad. Fully determined by ``seed``. Angular
    velocity is analytic (SO(3) right Jacobian); angular acceleration is its
    numerical derivative. The defaults (0.3 rad RMS, ≤ 0.5 Hz) keep rates
    below ≈ 200 dps and accelerations below ≈ 1.5 g, inside the paper
    platform's ranges.
    """

    seed: int = 0
    amplitude: float = 0.3
    min_frequency: float = 0.05
    max_frequency: float = 0.5
    n_components: int = 4
    elbow_offset: float = np.pi / 4
    length: float = 20.0
    heading: float = 0.0

    def __post_init__(self):
        _check_finite("amplitude", self.amplitude, nonnegative=True)
        _check_finite("min_frequency", self.min_frequency, positive=True)
        _check_finite("max_frequency", self.max_frequency, positive=True)
        if self.max_frequency < self.min_frequency:
            raise ValueError("max_frequency must be >= min_frequency")
        if int(self.n_components) != self.n_components or self.n_components < 1:
            raise ValueError(f"n_components must be a positive integer, got {self.n_components}")
        _check_finite("elbow_offset", self.elbow_offset)
        _check_finite("length", self.length, positive=True)
        rng = np.random.default_rng(int(self.seed))
        n = int(self.n_components)
        params = {}
        for seg in self.segments:
            freq = rng.uniform(self.min_frequency, self.max_frequency, (n, 3))
            phase = rng.uniform(0.0, 2.0 * np.pi, (n, 3))
            # A sinusoid of amplitude a has RMS a/√2; n of them with a ~ N(0, σ²) have RMS σ·√(n/2).
            amp = rng.standard_normal((n, 3)) * self.amplitude * np.sqrt(2.0 / n)
            params[seg] = (2.0 * np.pi * freq, phase, amp)
        object.__setattr__(self, "_params", params)

    @property
    def duration(self) -> float:
        return float(self.length)

    def _rotvec(self, seg: str, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        w, phase, amp = self._params[seg]
        arg = t[:, None, None] * w + phase
        r = np.sum(amp * np.sin(arg), axis=1)
        dr = np.sum(amp * w * np.cos(arg), axis=1)
        if seg == "forearm":
            r = r + np.array([0.0, self.elbow_offset, 0.0])
        return r, dr

    def orientations(self, t) -> dict[str, np.ndarray]:
        t = _check_times(t)
        r_h, _ = self._rotvec("humerus", t)
        r_e, _ = self._rotvec("forearm", t)
        q_h = qt.multiply(qt.multiply(_heading_quat(self.heading), Q_NEUTRAL), qt.from_rotvec(r_h))
        return {"humerus": q_h, "forearm": qt.multiply(q_h, qt.from_rotvec(r_e))}

    def angular_velocity(self, t) -> dict[str, np.ndarray]:
        t = _check_times(t)
        r_h, dr_h = self._rotvec("humerus", t)
        r_e, dr_e = self._rotvec("forearm", t)
        w_h = np.einsum("nij,nj->ni", _right_jacobian(r_h), dr_h)
        w_e = np.einsum("nij,nj->ni", _right_jacobian(r_e), dr_e)
        # q_f = q_h ⊗ q_e  ⇒  ω_f = R_eᵀ ω_h + ω_e (body frames).
        w_f = qt.rotate(qt.conjugate(qt.from_rotvec(r_e)), w_h) + w_e
        return {"humerus": w_h, "forearm": w_f}
