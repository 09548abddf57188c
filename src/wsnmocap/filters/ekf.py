"""Quaternion extended Kalman filter (multiplicative form), in the spirit of Sabatini 2006.

Reference: A. M. Sabatini, "Quaternion-based extended Kalman filter for
determining orientation by inertial and magnetic sensing", IEEE Trans.
Biomedical Engineering 53(7), 2006. See :mod:`.ekf_kernel` for the equations.
Unlike the paper's filter, the magnetometer corrects the heading only (as VQF and
Fusion do), so a disturbed field cannot tilt the estimate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import layout
from .base import FusionFilter
from ..setting import documented, setting
from .batch import run_ekf


_NOT_TUNED = "no evaluation: the filter's starting value since it was written (commit 9c503bc)"


@documented
@dataclass(frozen=True)
class EKFSettings:
    """Settings of :class:`EKF`."""

    gyr_noise: float = setting(0.05, "rad/s", chosen_by=_NOT_TUNED,
                               meaning="Standard deviation of the gyro rate error per sample (process noise ``(gyr_noise·dt)²`` rad² per step).")
    acc_noise: float = setting(0.15, "", chosen_by=_NOT_TUNED,
                               meaning="Standard deviation on the unit specific-force direction (covers sensor noise and body acceleration).")
    mag_noise: float = setting(0.3, "", chosen_by=_NOT_TUNED,
                               meaning="Standard deviation on the unit field direction; the heading it gives has variance "
                                       "mag_noise² / (horizontal part of the unit field)² rad².")
    initial_std: float = setting(0.1, "rad", chosen_by=_NOT_TUNED,
                                 meaning="Standard deviation of the initial attitude error (P0 = initial_std²·I).")

    def __post_init__(self):
        for name in ("gyr_noise", "acc_noise", "mag_noise", "initial_std"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"{name} must be a finite number > 0, got {v}")


class EKF(FusionFilter):
    """Error-state quaternion EKF. ``use_mag=False`` gives the IMU variant.

    Orientations are Hamilton quaternions, scalar first ``[w, x, y, z]``,
    sensor→``frame`` (ENU default). ``state.covariance`` is the 3×3 covariance
    (rad²) of the attitude error δθ in the ENU earth frame (``q_true = [1, δθ/2] ⊗ q``).
    """

    _batch = staticmethod(run_ekf)
    kind = layout.EKF

    def __init__(
        self,
        gyr_noise: float = 0.05,
        acc_noise: float = 0.15,
        mag_noise: float = 0.3,
        initial_std: float = 0.1,
        *,
        use_mag: bool = True,
        q0=None,
        frame: str = "ENU",
    ):
        super().__init__(EKFSettings(gyr_noise, acc_noise, mag_noise, initial_std), use_mag=use_mag, q0=q0, frame=frame)

    def _param_values(self):
        s = self._settings
        return [s.gyr_noise, s.acc_noise, s.mag_noise]

    def _initial_covariance(self) -> np.ndarray:
        return self._settings.initial_std**2 * np.eye(3)

    @property
    def covariance(self) -> np.ndarray:
        """Copy of the attitude-error covariance P (3×3, rad², error in the ENU earth frame)."""
        return self._state[layout.COV].reshape(3, 3).copy()
