"""Madgwick's gradient-descent orientation filter (MARG and IMU variants).

Reference: S. O. H. Madgwick, A. J. L. Harrison, R. Vaidyanathan, "Estimation of
IMU and MARG orientation using a gradient descent algorithm", IEEE ICORR 2011.
This implementation follows the paper's equations; it does **not** reproduce
the factor-of-two error in the magnetic reference (bx, bz) of the widely
copied C code (see :mod:`.madgwick_kernel`).
"""

from __future__ import annotations

from dataclasses import dataclass

from . import layout
from .base import FusionFilter
from ..setting import documented, setting
from .batch import run_madgwick

_BETA_CHOSEN_BY = ("no evaluation: the filter's starting value since it was written (commit 9c503bc); "
                   "BROAD's tuned value for this class of filter is 0.12, which the BROAD evaluations pass (--beta 0.12, "
                   "docs/evaluation.md)")


@documented
@dataclass(frozen=True)
class MadgwickSettings:
    """Settings of :class:`Madgwick`."""

    beta: float = setting(0.1, "rad/s", chosen_by=_BETA_CHOSEN_BY,
                          meaning="Gradient-descent step: how fast acc and mag pull the estimate (paper: β = √(3/4)·ω̃ for gyro error ω̃).")

    def __post_init__(self):
        if not (self.beta >= 0.0) or self.beta != self.beta or self.beta == float("inf"):
            raise ValueError(f"beta must be a finite number >= 0 rad/s, got {self.beta}")


class Madgwick(FusionFilter):
    """Madgwick filter. ``use_mag=False`` gives the IMU (6-axis) variant.

    Orientations are Hamilton quaternions, scalar first ``[w, x, y, z]``,
    rotating sensor vectors into the earth frame ``frame`` (ENU by default).
    Unless ``q0`` is given, the state is seeded by the single-frame (TRIAD, or
    accelerometer-only for IMU) estimate of the first valid sample.
    """

    _batch = staticmethod(run_madgwick)
    kind = layout.MADGWICK

    def __init__(self, beta: float = 0.1, *, use_mag: bool = True, q0=None, frame: str = "ENU"):
        super().__init__(MadgwickSettings(beta), use_mag=use_mag, q0=q0, frame=frame)

    def _param_values(self):
        return [self._settings.beta]
