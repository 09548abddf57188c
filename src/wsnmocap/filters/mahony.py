"""Mahony's explicit complementary filter with gyro-bias integral.

Reference: R. Mahony, T. Hamel, J.-M. Pflimlin, "Nonlinear complementary filters
on the special orthogonal group", IEEE Trans. Automatic Control 53(5), 2008.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from . import layout
from .base import FusionFilter
from ..setting import documented, setting
from .batch import run_mahony


_NOT_TUNED = "no evaluation: the filter's starting value since it was written (commit 9c503bc)"


@documented
@dataclass(frozen=True)
class MahonySettings:
    """Settings of :class:`Mahony`."""

    kp: float = setting(1.0, "rad/s", chosen_by=_NOT_TUNED,
                        meaning="Proportional gain on the vector-measurement error.")
    ki: float = setting(0.01, "rad/s²", chosen_by=_NOT_TUNED,
                        meaning="Integral gain building the gyro-bias estimate; 0 disables it.")

    def __post_init__(self):
        for name in ("kp", "ki"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"{name} must be a finite number >= 0, got {v}")


class Mahony(FusionFilter):
    """Mahony filter. ``use_mag=False`` gives the IMU (6-axis) variant.

    Orientations are Hamilton quaternions, scalar first ``[w, x, y, z]``,
    sensor→``frame`` (ENU default). ``state.bias`` is the gyro bias estimate
    (rad/s), subtracted from the measured rate.
    """

    _batch = staticmethod(run_mahony)
    kind = layout.MAHONY

    def __init__(self, kp: float = 1.0, ki: float = 0.01, *, use_mag: bool = True, q0=None, frame: str = "ENU"):
        super().__init__(MahonySettings(kp, ki), use_mag=use_mag, q0=q0, frame=frame)

    def _param_values(self):
        return [self._settings.kp, self._settings.ki]
