"""Loss-recovery strategies: names, parameters and the paper's interpolation weight.

A strategy says what a loss-tolerant estimator does on the first received
sample after ``λ`` consecutive lost samples:

==================  ==========================================================
``hold``            nothing: the filter just skipped the gap (every peer's
                    behaviour; the baseline)
``slerp``           the paper's method: ``q_f = SLERP(q_s, q_d, μ_λ)`` with
                    ``μ_λ = ρ / (λ/τ + ρ)``, and the filter is re-seeded with q_f
``slerp-output``    the same blend on the output of that sample only; the
                    filter state is left as it is
``dt-stretch``      the first gyro sample after the gap is integrated over
                    ``(1 + λ)·Δt`` (constant-rate assumption)
``interp``          the lost gyro samples (and optionally acc/mag) are rebuilt
                    by linear interpolation between the samples around the gap
                    and the filter runs through them first
``adaptive-gain``   the gain (β, Kp) is raised by ``gain_boost·(1 - μ_λ)`` and
                    decays back with time constant ``gain_decay``
``ekf``             the EKF's covariance grows over the gap by
                    ``(gap_rate·λ·Δt)²`` per axis, so the next update weighs
                    acc/mag by the real uncertainty (needs the EKF filter)
==================  ==========================================================

Combinations join names with ``+`` (``interp+slerp``, ``ekf+slerp``, ...);
``slerp`` excludes ``slerp-output`` and ``dt-stretch`` excludes ``interp``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

# Bit flags understood by the compiled recovery loop.
SLERP_STATE = 1
SLERP_OUTPUT = 2
DT_STRETCH = 4
INTERP = 8
ADAPTIVE_GAIN = 16
COV_INFLATE = 32

STRATEGY_FLAGS = {
    "hold": 0,
    "slerp": SLERP_STATE,
    "slerp-output": SLERP_OUTPUT,
    "dt-stretch": DT_STRETCH,
    "interp": INTERP,
    "adaptive-gain": ADAPTIVE_GAIN,
    "ekf": COV_INFLATE,
}

#: Every single strategy name, in the order reports list them.
STRATEGIES = tuple(STRATEGY_FLAGS)

_EXCLUSIVE = ((SLERP_STATE, SLERP_OUTPUT), (DT_STRETCH, INTERP))


def parse_strategy(name: str) -> int:
    """Turn a strategy string such as ``"interp+slerp"`` into its flag set.

    Raises ``ValueError`` for unknown parts and for combinations that exclude
    each other (``slerp`` with ``slerp-output``, ``dt-stretch`` with ``interp``).
    """
    if not isinstance(name, str) or not name.strip():
        raise ValueError("strategy must be a non-empty string such as 'slerp' or 'interp+slerp'")
    flags = 0
    for part in name.strip().lower().split("+"):
        part = part.strip()
        if part not in STRATEGY_FLAGS:
            raise ValueError(f"unknown strategy {part!r} in {name!r}; choose from {', '.join(STRATEGIES)}, joined with '+'")
        flags |= STRATEGY_FLAGS[part]
    for a, b in _EXCLUSIVE:
        if flags & a and flags & b:
            raise ValueError(f"strategy {name!r} combines parts that exclude each other")
    return flags


def strategy_name(flags: int) -> str:
    """Canonical name of a flag set (``hold`` for none)."""
    parts = [n for n, f in STRATEGY_FLAGS.items() if f and flags & f]
    return "+".join(parts) if parts else "hold"


def mu_lambda(lam, rho: int = 1, tau: int = 1):
    """The paper's interpolation weight ``μ_λ = ρ / (λ/τ + ρ)`` (eq. 3).

    ``μ = 1`` trusts the fusion filter (no loss), ``μ → 0`` the single-frame
    estimate as the gap length ``λ`` (samples) grows. ρ and τ are positive
    integers; ``ValueError`` otherwise, or for negative λ.
    """
    _check_positive_int("rho", rho)
    _check_positive_int("tau", tau)
    lam = np.asarray(lam, dtype=np.float64)
    if np.any(lam < 0) or np.any(~np.isfinite(lam)):
        raise ValueError("lambda (lost samples) must be finite and >= 0")
    out = rho / (lam / tau + rho)
    return float(out) if out.ndim == 0 else out


def _check_positive_int(name: str, v) -> None:
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
        raise ValueError(f"{name} must be a positive integer, got {v!r}")


@dataclass(frozen=True)
class RecoverySettings:
    """Parameters of the recovery strategies.

    Defaults were chosen by evaluation (``benchmarks/tune_recovery.py``, output
    in ``docs/recovery-defaults.md``): simulated arm motion, 10 % Gilbert–Elliott
    loss in 4-packet bursts, post-gap RMSE averaged over seeds.

    rho, tau : int
        ``μ_λ = ρ / (λ/τ + ρ) = ρτ / (λ + ρτ)``: only the product ρτ matters.
        Defaults ρ = 4, τ = 1 (ρτ = 4 scored best; the paper's ρ = τ = 1 is
        about 8 % worse there).
    gap_output : ``"hold"`` or ``"predict"``
        Output at lost sample times: the last orientation, or the last one
        propagated with the last received angular rate.
    interp_accmag : bool
        ``interp`` also rebuilds accelerometer and magnetometer samples (else
        the rebuilt samples are gyro-only steps).
    gain_boost : float, dimensionless
        ``adaptive-gain``: the gain is multiplied by ``1 + gain_boost·(1 - μ_λ)``
        right after a gap. Default 100 (the evaluation favoured a near-reset:
        β·100 pulls the estimate onto acc/mag within a few samples).
    gain_decay : float, s
        ``adaptive-gain``: time constant of the boost's exponential decay. Default 0.5.
    gap_rate : float, rad/s
        ``ekf``: standard deviation of the unknown angular rate during a gap;
        P grows by ``(gap_rate·λ·Δt)²`` per axis. Default 1.0.
    """

    rho: int = 4
    tau: int = 1
    gap_output: str = "hold"
    interp_accmag: bool = False
    gain_boost: float = 100.0
    gain_decay: float = 0.5
    gap_rate: float = 1.0

    def __post_init__(self):
        _check_positive_int("rho", self.rho)
        _check_positive_int("tau", self.tau)
        if self.gap_output not in ("hold", "predict"):
            raise ValueError(f"gap_output must be 'hold' or 'predict', got {self.gap_output!r}")
        for name in ("gain_boost", "gap_rate"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {v}")
        if not (math.isfinite(self.gain_decay) and self.gain_decay > 0):
            raise ValueError(f"gain_decay must be a finite number of seconds > 0, got {self.gain_decay}")
