"""Two-segment arm kinematics and IMU synthesis at the sensor nodes.

The shoulder is fixed at the ENU origin. Each segment's frame follows
:mod:`wsnmocap.simulation.motions` (``x`` along the segment pointing
proximally, ``y`` the lateral flexion axis); a sensor node sits on its
segment's long axis at a fraction of the segment length from the proximal
joint, its frame rotated from the segment frame by a fixed mounting
quaternion (identity by default, i.e. sensor frame = segment frame).

Quaternions are Hamilton, scalar first ``[w, x, y, z]``, rotating
sensor/segment-frame vectors into ENU. Units: s, m, rad/s, m/s², µT.

Signals, per node, in the sensor frame:

* gyroscope: the segment's angular velocity (see ``gyro_sampling`` in
  :func:`simulate_arm`);
* accelerometer: specific force ``Rᵀ (a − g)`` with ``g = [0, 0, −9.80665]``
  m/s² in ENU, so a node at rest reads ``+9.80665`` m/s² along the up
  direction;
* magnetometer: ``Rᵀ m`` with ``m`` = :func:`wsnmocap.frames.magnetic_reference`
  (intensity 48 µT, dip 60° by default).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from .. import quaternion as qt
from ..frames import STANDARD_GRAVITY, gravity_reference, magnetic_reference
from ..joints import ELBOW
from .motions import SEGMENTS, Motion
from .sensors import PAPER_PLATFORM, SensorSet, measure

__all__ = [
    "ArmModel",
    "ArmKinematics",
    "arm_kinematics",
    "NodeRecording",
    "ArmRecording",
    "simulate_arm",
    "GYRO_SAMPLING",
    "SAMPLES_PER_PACKET",
]

#: The paper's platform groups 6 consecutive samples per radio packet.
SAMPLES_PER_PACKET = 6

#: Accepted ``gyro_sampling`` modes of :func:`simulate_arm`.
GYRO_SAMPLING = ("instant", "forward", "backward")


def _check_unit_quat(name: str, q) -> tuple[float, float, float, float]:
    arr = np.asarray(q, dtype=np.float64)
    if arr.shape != (4,) or not np.all(np.isfinite(arr)) or abs(np.linalg.norm(arr) - 1.0) > 1e-9:
        raise ValueError(f"{name} must be a unit quaternion [w, x, y, z], got {q}")
    return tuple(float(v) for v in arr)


@dataclass(frozen=True)
class ArmModel:
    """Segment lengths (m) and sensor placement of the two-segment arm.

    ``humerus_sensor`` is the node's distance from the shoulder and
    ``forearm_sensor`` from the elbow, both as **fractions** of the segment
    length (use :meth:`with_sensor_distances` to give metres). The
    ``*_mounting`` quaternions (scalar first) rotate sensor-frame vectors into
    the segment frame; identity means sensor frame = segment frame.
    """

    humerus_length: float = 0.30
    forearm_length: float = 0.27
    humerus_sensor: float = 0.5
    forearm_sensor: float = 0.75
    humerus_mounting: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    forearm_mounting: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)

    def __post_init__(self):
        for name in ("humerus_length", "forearm_length"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a positive length in metres, got {v}")
        for name in ("humerus_sensor", "forearm_sensor"):
            v = getattr(self, name)
            if not (np.isfinite(v) and 0.0 <= v <= 1.0):
                raise ValueError(f"{name} must be a fraction of the segment length in [0, 1], got {v}")
        for name in ("humerus_mounting", "forearm_mounting"):
            object.__setattr__(self, name, _check_unit_quat(name, getattr(self, name)))

    @classmethod
    def with_sensor_distances(cls, humerus_distance: float, forearm_distance: float, **kwargs) -> "ArmModel":
        """Arm whose nodes sit ``humerus_distance`` m from the shoulder and ``forearm_distance`` m from the elbow."""
        hl = kwargs.get("humerus_length", cls.humerus_length)
        fl = kwargs.get("forearm_length", cls.forearm_length)
        return cls(humerus_sensor=humerus_distance / hl, forearm_sensor=forearm_distance / fl, **kwargs)

    def segment_length(self, segment: str) -> float:
        """Length of ``segment`` ("humerus" or "forearm"), m."""
        return float(getattr(self, f"{_check_segment(segment)}_length"))

    def sensor_distance(self, segment: str) -> float:
        """Distance (m) of ``segment``'s node from the segment's proximal joint."""
        return self.segment_length(segment) * float(getattr(self, f"{_check_segment(segment)}_sensor"))

    def mounting(self, segment: str) -> np.ndarray:
        """Sensor-to-segment quaternion (scalar first) of ``segment``'s node."""
        return np.array(getattr(self, f"{_check_segment(segment)}_mounting"))


def _check_segment(segment: str) -> str:
    if segment not in SEGMENTS:
        raise ValueError(f"segment must be one of {SEGMENTS}, got {segment!r}")
    return segment


def _along(distance: float, n: int) -> np.ndarray:
    # A point on the long axis, `distance` m distal of the proximal joint (x points proximally).
    return np.broadcast_to(np.array([-distance, 0.0, 0.0]), (n, 3))


def _point_acceleration(w: np.ndarray, dw: np.ndarray, r: np.ndarray) -> np.ndarray:
    # Body-frame acceleration of a body-fixed point relative to a fixed pivot: α × r + ω × (ω × r).
    return np.cross(dw, r) + np.cross(w, np.cross(w, r))


@dataclass
class ArmKinematics:
    """True kinematics of the arm at times ``t``; ENU unless noted.

    ``q_segment[s]``: segment-to-ENU quaternions ``(N, 4)``;
    ``omega[s]``/``alpha[s]``: angular velocity (rad/s) / acceleration
    (rad/s²) in the segment frame; ``position[s]``/``acceleration[s]``:
    node position (m) and linear acceleration (m/s²) in ENU;
    ``elbow``/``wrist``: joint positions (m).
    """

    t: np.ndarray
    q_segment: dict[str, np.ndarray]
    omega: dict[str, np.ndarray]
    alpha: dict[str, np.ndarray]
    position: dict[str, np.ndarray]
    acceleration: dict[str, np.ndarray]
    elbow: np.ndarray
    wrist: np.ndarray


def arm_kinematics(motion: Motion, t, arm: ArmModel | None = None) -> ArmKinematics:
    """Orientations, rates, and node positions/accelerations of ``motion`` at times ``t``.

    Linear accelerations use the rigid-body relation ``a = a_pivot + R (α × r
    + ω × (ω × r))`` with the motion's angular velocity and acceleration,
    analytic for :class:`~wsnmocap.simulation.motions.PlanarArmMotion`.
    """
    arm = ArmModel() if arm is None else arm
    if not isinstance(arm, ArmModel):
        raise ValueError(f"arm must be an ArmModel, got {type(arm).__name__}")
    t = np.asarray(t, dtype=np.float64)
    if t.ndim != 1 or not np.all(np.isfinite(t)):
        raise ValueError("t must be a 1-D array of finite times")
    n = t.shape[0]
    q = motion.orientations(t)
    w = motion.angular_velocity(t)
    dw = motion.angular_acceleration(t)
    for s in SEGMENTS:
        if s not in q or s not in w or s not in dw:
            raise ValueError(f"motion must provide segment {s!r}")

    r_elbow = _along(arm.humerus_length, n)
    r_wrist = _along(arm.forearm_length, n)
    r_hs = _along(arm.sensor_distance("humerus"), n)
    r_fs = _along(arm.sensor_distance("forearm"), n)
    qh, qf = q["humerus"], q["forearm"]

    elbow = qt.rotate(qh, r_elbow)
    a_elbow = qt.rotate(qh, _point_acceleration(w["humerus"], dw["humerus"], r_elbow))
    position = {"humerus": qt.rotate(qh, r_hs), "forearm": elbow + qt.rotate(qf, r_fs)}
    acceleration = {
        "humerus": qt.rotate(qh, _point_acceleration(w["humerus"], dw["humerus"], r_hs)),
        "forearm": a_elbow + qt.rotate(qf, _point_acceleration(w["forearm"], dw["forearm"], r_fs)),
    }
    return ArmKinematics(
        t=t,
        q_segment={s: q[s] for s in SEGMENTS},
        omega={s: w[s] for s in SEGMENTS},
        alpha={s: dw[s] for s in SEGMENTS},
        position=position,
        acceleration=acceleration,
        elbow=elbow,
        wrist=elbow + qt.rotate(qf, r_wrist),
    )


@dataclass
class NodeRecording:
    """One sensor node's samples (sensor frame, SI) and its ground truth.

    ``gyr`` rad/s, ``acc`` m/s², ``mag`` µT, all ``(N, 3)``; ``*_counts``
    the int16 register values behind them; ``*_true`` the noise-free,
    unquantised signals; ``*_bias`` the bias applied ``(N, 3)``. ``q`` is
    the true sensor-to-ENU orientation and ``q_segment`` the segment's
    (scalar first, ``(N, 4)``); ``position`` the node position in ENU (m).
    """

    name: str
    gyr: np.ndarray
    acc: np.ndarray
    mag: np.ndarray
    gyr_counts: np.ndarray
    acc_counts: np.ndarray
    mag_counts: np.ndarray
    gyr_true: np.ndarray
    acc_true: np.ndarray
    mag_true: np.ndarray
    gyr_bias: np.ndarray = field(repr=False)
    acc_bias: np.ndarray = field(repr=False)
    mag_bias: np.ndarray = field(repr=False)
    q: np.ndarray = field(repr=False)
    q_segment: np.ndarray = field(repr=False)
    position: np.ndarray = field(repr=False)


@dataclass
class ArmRecording:
    """Output of :func:`simulate_arm`: 50 Hz samples of both nodes plus ground truth.

    ``nodes`` maps "humerus"/"forearm" to :class:`NodeRecording` (also
    reachable as ``rec["humerus"]``, ``rec.humerus``). ``elbow_angle`` is
    the paper's elbow angle (forearm pitch − humerus pitch, rad) of the true
    segment orientations and ``elbow_rotation_angle`` the angle of their
    relative rotation. ``samples_per_packet`` tells downstream packetisers
    (:mod:`wsnmocap.loss`) how the paper grouped samples.
    """

    t: np.ndarray
    rate: float
    nodes: dict[str, NodeRecording]
    elbow_angle: np.ndarray
    elbow_rotation_angle: np.ndarray
    elbow_position: np.ndarray = field(repr=False)
    wrist_position: np.ndarray = field(repr=False)
    gravity_reference: np.ndarray = field(repr=False)
    mag_reference: np.ndarray = field(repr=False)
    dip: float = 0.0
    field_intensity: float = 0.0
    gyro_sampling: str = "instant"
    ideal: bool = False
    seed: int = 0
    arm: ArmModel = field(default_factory=ArmModel, repr=False)
    motion: Motion | None = field(default=None, repr=False)
    sensors: Mapping[str, SensorSet] | None = field(default=None, repr=False)
    samples_per_packet: int = SAMPLES_PER_PACKET

    def __getitem__(self, name: str) -> NodeRecording:
        if name not in self.nodes:
            raise KeyError(f"no node {name!r}; nodes are {tuple(self.nodes)}")
        return self.nodes[name]

    def __len__(self) -> int:
        return int(self.t.shape[0])

    @property
    def humerus(self) -> NodeRecording:
        return self.nodes["humerus"]

    @property
    def forearm(self) -> NodeRecording:
        return self.nodes["forearm"]

    @property
    def dt(self) -> float:
        """Sample period, s."""
        return 1.0 / self.rate

    @property
    def orientations(self) -> dict[str, np.ndarray]:
        """True sensor-to-ENU quaternions per node (scalar first, ``(N, 4)``)."""
        return {name: node.q for name, node in self.nodes.items()}

    @property
    def segment_orientations(self) -> dict[str, np.ndarray]:
        """True segment-to-ENU quaternions per segment (scalar first, ``(N, 4)``)."""
        return {name: node.q_segment for name, node in self.nodes.items()}


def _interval_rate(q_from: np.ndarray, q_to: np.ndarray, dt: float) -> np.ndarray:
    # Constant body rate carrying q_from to q_to in dt: rotvec(q_from* ⊗ q_to) / dt.
    return qt.as_rotvec(qt.multiply(qt.conjugate(q_from), q_to)) / dt


def _sensor_sets(sensors) -> dict[str, SensorSet]:
    if isinstance(sensors, SensorSet):
        return {s: sensors for s in SEGMENTS}
    if isinstance(sensors, Mapping):
        missing = [s for s in SEGMENTS if s not in sensors]
        bad = [s for s in SEGMENTS if s in sensors and not isinstance(sensors[s], SensorSet)]
        if missing or bad:
            raise ValueError(f"sensors must map each of {SEGMENTS} to a SensorSet")
        return {s: sensors[s] for s in SEGMENTS}
    raise ValueError(f"sensors must be a SensorSet or a mapping node -> SensorSet, got {type(sensors).__name__}")


def _checked_sample_count(motion, duration, rate, seed, gyro_sampling, field_intensity) -> tuple[int, int]:
    """(sample count, seed) of :func:`simulate_arm`'s arguments, each checked with an error naming it."""
    if not isinstance(motion, Motion):
        raise ValueError(f"motion must be a wsnmocap.simulation Motion, got {type(motion).__name__}")
    duration = motion.duration if duration is None else duration
    if not (np.isfinite(duration) and duration > 0):
        raise ValueError(f"duration must be a positive number of seconds, got {duration}")
    if not (np.isfinite(rate) and rate > 0):
        raise ValueError(f"rate must be a positive sampling rate in Hz, got {rate}")
    n = int(round(duration * rate))
    if n < 1:
        raise ValueError(f"duration · rate must give at least one sample, got {duration} s at {rate} Hz")
    if isinstance(seed, (bool, np.bool_)) or int(seed) != seed or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed}")
    if gyro_sampling not in GYRO_SAMPLING:
        raise ValueError(f"gyro_sampling must be one of {GYRO_SAMPLING}, got {gyro_sampling!r}")
    if not (np.isfinite(field_intensity) and field_intensity > 0):
        raise ValueError(f"field_intensity must be a positive field in µT, got {field_intensity}")
    return n, int(seed)


def _true_signals(motion, t, rate, arm, kin, m_ref, g_up, gyro_sampling) -> dict:
    """Segment -> (sensor orientation q_s, {"gyr", "acc", "mag": noise-free sensor-frame signal})."""
    n = len(t)
    dt = 1.0 / rate
    if gyro_sampling != "instant":
        shift = dt if gyro_sampling == "forward" else -dt
        q_other = motion.orientations(t + shift)
    truth = {}
    for s in SEGMENTS:
        mount = arm.mounting(s)
        q_s = qt.multiply(kin.q_segment[s], mount)
        q_s_inv = qt.conjugate(q_s)
        if gyro_sampling == "instant":
            gyr_true = qt.rotate(qt.conjugate(mount), kin.omega[s])
        else:
            q_o = qt.multiply(q_other[s], mount)
            gyr_true = _interval_rate(q_s, q_o, dt) if gyro_sampling == "forward" else _interval_rate(q_o, q_s, dt)
        acc_true = qt.rotate(q_s_inv, kin.acceleration[s] + g_up)
        mag_true = qt.rotate(q_s_inv, np.broadcast_to(m_ref, (n, 3)))
        truth[s] = (q_s, {"gyr": gyr_true, "acc": acc_true, "mag": mag_true})
    return truth


def _measured_node(s: str, i: int, truth, sensor_set, kin, rate, seed: int, ideal: bool) -> NodeRecording:
    """Node ``s`` (the ``i``-th segment): its true signals measured by ``sensor_set``, one random stream per sensor."""
    q_s, true_signals = truth
    out = {}
    for j, (kind, true) in enumerate(true_signals.items()):
        spec = getattr(sensor_set, kind)
        rng = np.random.default_rng([seed, i, j])
        meas = measure(spec.noiseless() if ideal else spec, true, rate, rng)
        out[kind] = true.copy() if ideal else meas.values
        out[f"{kind}_counts"] = meas.counts
        out[f"{kind}_true"] = true
        out[f"{kind}_bias"] = meas.bias
    return NodeRecording(name=s, q=q_s, q_segment=kin.q_segment[s], position=kin.position[s], **out)


def simulate_arm(
    motion: Motion,
    duration: float | None = None,
    rate: float = 50.0,
    arm: ArmModel | None = None,
    sensors: SensorSet | Mapping[str, SensorSet] = PAPER_PLATFORM,
    seed: int = 0,
    ideal: bool = False,
    *,
    dip: float = np.deg2rad(60.0),
    field_intensity: float = 48.0,
    gyro_sampling: str = "instant",
) -> ArmRecording:
    """Simulate the humerus and forearm IMU nodes performing ``motion``.

    Samples are taken at ``t_k = k / rate`` for ``k = 0 … N−1``, ``N =
    round(duration · rate)`` (``duration`` defaults to ``motion.duration``).
    ``sensors`` is one :class:`SensorSet` for both nodes or a mapping per
    node; ``seed`` (int ≥ 0) fixes every random draw, each node and sensor
    having its own stream; ``ideal=True`` returns the noise-free, unbiased,
    unquantised, unsaturated signals (``*_counts`` then hold the quantised
    version of those). ``dip`` (rad, positive down) and ``field_intensity``
    (µT) define the earth field.

    ``gyro_sampling`` chooses what a gyroscope sample represents:

    * ``"instant"`` (default, physical): the angular velocity at ``t_k``;
      integrating it needs a higher-order scheme, and its 50 Hz
      zero-order-hold integration carries the usual discretisation error;
    * ``"forward"``: the constant rate carrying ``q_k`` to ``q_{k+1}``,
      ``rotvec(q_k* ⊗ q_{k+1}) / dt``, so that ``q_{k+1} = q_k ⊗
      exp(gyr_k · dt)`` holds exactly (noise-free);
    * ``"backward"``: the same over ``[t_{k−1}, t_k]``, for filters that
      update ``q_k = q_{k−1} ⊗ exp(gyr_k · dt)``.

    Returns an :class:`ArmRecording`; quaternions in it are Hamilton, scalar
    first, sensor (or segment) to ENU.
    """
    n, seed = _checked_sample_count(motion, duration, rate, seed, gyro_sampling, field_intensity)
    arm = ArmModel() if arm is None else arm
    sets = _sensor_sets(sensors)
    t = np.arange(n) / rate
    kin = arm_kinematics(motion, t, arm)
    m_ref = magnetic_reference(dip, "ENU", field_intensity)
    g_up = gravity_reference("ENU", STANDARD_GRAVITY)  # = −g_vec: specific force at rest
    truth = _true_signals(motion, t, rate, arm, kin, m_ref, g_up, gyro_sampling)
    nodes = {s: _measured_node(s, i, truth[s], sets[s], kin, rate, seed, ideal) for i, s in enumerate(SEGMENTS)}
    return ArmRecording(
        t=t, rate=float(rate), nodes=nodes,
        elbow_angle=ELBOW.pitch_difference_angle(kin.q_segment),
        elbow_rotation_angle=ELBOW.relative_rotation_angle(kin.q_segment),
        elbow_position=kin.elbow, wrist_position=kin.wrist,
        gravity_reference=g_up, mag_reference=m_ref, dip=float(dip), field_intensity=float(field_intensity),
        gyro_sampling=gyro_sampling, ideal=bool(ideal), seed=seed, arm=arm, motion=motion, sensors=sets,
    )
