"""Simulated IMU recordings of a two-segment arm (humerus, forearm) for the paper's experiments.

* :mod:`.motions`: scripted segment orientation trajectories (:class:`Motion`
  and the paper's arm extension, elbow cycles, linear pitch sweep, smooth
  random motion), with the segment-frame conventions;
* :mod:`.sensors`: datasheet error models of the ST L3GD20 gyroscope and the
  ST LSM303DLHC accelerometer/magnetometer;
* :mod:`.arm`: arm geometry, kinematics and :func:`simulate_arm`.

Quaternions are Hamilton, scalar first ``[w, x, y, z]``, rotating
sensor-frame vectors into ENU. SI units (rad/s, m/s², µT, s).
"""

from .arm import (
    GYRO_SAMPLING,
    SAMPLES_PER_PACKET,
    ArmKinematics,
    ArmModel,
    ArmRecording,
    NodeRecording,
    arm_kinematics,
    simulate_arm,
)
from .motions import (
    Q_NEUTRAL,
    SEGMENTS,
    ArmExtension,
    ElbowFlexion,
    LinearPitch,
    Motion,
    PlanarArmMotion,
    RandomMotion,
    Static,
    body_rate_numerical,
    minimum_jerk,
    planar_arm_orientations,
)
from .sensors import (
    L3GD20_GYRO,
    LSM303DLHC_ACC,
    LSM303DLHC_MAG,
    PAPER_PLATFORM,
    Measurement,
    SensorSet,
    SensorSpec,
    measure,
)

__all__ = [
    "GYRO_SAMPLING",
    "SAMPLES_PER_PACKET",
    "ArmKinematics",
    "ArmModel",
    "ArmRecording",
    "NodeRecording",
    "arm_kinematics",
    "simulate_arm",
    "Q_NEUTRAL",
    "SEGMENTS",
    "ArmExtension",
    "ElbowFlexion",
    "LinearPitch",
    "Motion",
    "PlanarArmMotion",
    "RandomMotion",
    "Static",
    "body_rate_numerical",
    "minimum_jerk",
    "planar_arm_orientations",
    "L3GD20_GYRO",
    "LSM303DLHC_ACC",
    "LSM303DLHC_MAG",
    "PAPER_PLATFORM",
    "Measurement",
    "SensorSet",
    "SensorSpec",
    "measure",
]
