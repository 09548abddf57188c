"""The methods the paper's experiments compare, and how one of them runs on one node.

Shared by :mod:`.arm_extension` (Section IV) and :mod:`.linear_pitch`
(Section II), so neither imports the other's experiment. Quaternions are
Hamilton, scalar first ``[w, x, y, z]``, sensor→ENU.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..estimators import estimate
from ..filters import EKF, Madgwick, make_filter
from ..hybrid import STRATEGIES, LossTolerantEstimator, RecoverySettings, parse_strategy, strategy_name
from ..hybrid.strategy import ADAPTIVE_GAIN, BRIDGE, COV_INFLATE
from ..hybrid.vqf_loop import VQF_FLAGS
from ..loss import parse_profile
from .wire_v2 import V2_LABEL, run_v2_node

__all__ = ["DEFAULT_STRATEGIES", "MADGWICK_BETA", "SINGLE_FRAME", "REFERENCE", "MethodSpec", "method_specs",
           "check_profile", "hold_last", "run_method"]

#: Every single strategy of :mod:`wsnmocap.hybrid` plus the raw-data + SLERP combination.
# "slerp@vqf": the paper's strategy on the VQF backend (STRATEGY@FILTER as in ``wsnmocap eval``);
# "bridge", "bridge+fill": the node's own orientation over wire format v2 (:mod:`.wire_v2`).
DEFAULT_STRATEGIES = tuple(STRATEGIES) + ("interp+slerp", "slerp@vqf", "bridge", "bridge+fill")

#: Madgwick gradient step (rad/s): the reference code's and this library's default (gyro error allowance ≈ 6.6 °/s).
MADGWICK_BETA = 0.1

#: Method key of the single-frame estimator alone (TRIAD, last value held in gaps).
SINGLE_FRAME = "single-frame"

#: Method key of the lossless Madgwick reference run.
REFERENCE = "no-loss"


@dataclass(frozen=True)
class MethodSpec:
    """One estimation method of the experiment.

    ``key`` names it in tables and files (a strategy name, :data:`SINGLE_FRAME`
    or :data:`REFERENCE`); ``filter`` is ``"madgwick"``, ``"ekf"`` or ``None``
    (single frame); ``strategy`` the recovery strategy (``None`` for single
    frame); ``lossless`` runs the humerus without loss (the reference).
    """

    key: str
    label: str
    filter: str | None
    strategy: str | None
    lossless: bool = False


def _strategy_label(name: str, filter_name: str) -> str:
    if name == "hold":
        return "data fusion alone (Madgwick, hold)"
    if name == "slerp":
        return "hybrid SLERP (the paper's blend; ρ, τ as in the run's settings)"
    if filter_name == "vqf":
        return f"VQF + {name.partition('@')[0]}"
    if parse_strategy(name) & BRIDGE:
        return f"Madgwick + {name} ({V2_LABEL})"
    return f"{'EKF' if filter_name == 'ekf' else 'Madgwick'} + {name}"


def method_specs(strategies=None, include_single_frame: bool = True, include_reference: bool = True) -> list[MethodSpec]:
    """The methods to run: single frame, then each strategy, then the lossless reference.

    ``strategies`` is an iterable of strategy strings (``"slerp"``,
    ``"interp+slerp"``, ...) or one comma-separated string; ``None`` means
    :data:`DEFAULT_STRATEGIES`. Strategies with ``ekf`` run on the EKF, the
    others on Madgwick. Raises ``ValueError`` naming a bad strategy (unknown
    part, exclusive combination, ``adaptive-gain`` together with ``ekf``) or a
    duplicate.
    """
    if strategies is None:
        names = list(DEFAULT_STRATEGIES)
    elif isinstance(strategies, str):
        names = [s for s in (p.strip() for p in strategies.split(",")) if s]
    else:
        names = [str(s).strip() for s in strategies]
    if strategies is not None and not names:
        raise ValueError(f"strategies must name at least one strategy, got {strategies!r}")
    specs = [MethodSpec(SINGLE_FRAME, "single-frame alone (TRIAD, hold)", None, None)] if include_single_frame else []
    seen = {}
    for raw in names:
        raw, at, on = raw.partition("@")
        if at and on.strip().lower() != "vqf":
            raise ValueError(f"strategy {raw + at + on!r}: only '@vqf' may follow a strategy (ekf strategies pick the EKF)")
        flags = parse_strategy(raw)  # ValueError names the bad part and the whole string
        canonical = strategy_name(flags)
        # Keep the caller's spelling ("interp+slerp") as the key; duplicates are caught on the canonical form.
        name = "+".join(p.strip() for p in raw.strip().lower().split("+")) + ("@vqf" if at else "")
        if flags & COV_INFLATE and flags & ADAPTIVE_GAIN:
            raise ValueError(
                f"strategy {raw!r} mixes 'ekf' (needs the EKF filter) with 'adaptive-gain' (needs a gain filter)"
            )
        if at and flags & ~VQF_FLAGS:
            raise ValueError(f"strategy {raw!r} does not run on VQF; use hold, slerp, slerp-output, interp, dt-stretch")
        canonical += "@vqf" if at else ""
        if canonical in seen:
            raise ValueError(f"strategy {raw!r} is listed twice (as {seen[canonical]!r} too)")
        seen[canonical] = raw
        filt = "vqf" if at else ("ekf" if flags & COV_INFLATE else "madgwick")
        specs.append(MethodSpec(name, _strategy_label(name, filt), filt, name.partition("@")[0]))
    if include_reference:
        specs.append(MethodSpec(REFERENCE, "Madgwick without loss (reference)", "madgwick", "hold", lossless=True))
    return specs


def check_profile(profile) -> str:
    """Canonical text of a loss profile; ``ValueError`` naming the profile if it does not parse."""
    return parse_profile(profile).to_string()


def hold_last(q, received) -> np.ndarray:
    """Orientations with each lost (or invalid) row replaced by the last good one.

    ``q`` ``(N, 4)`` scalar-first quaternions, ``received`` ``(N,)`` bool. Rows
    before the first good one are NaN. This is what a display shows for a
    stateless estimator while packets are missing.
    """
    q = np.asarray(q, dtype=np.float64)
    ok = np.asarray(received, dtype=bool) & np.all(np.isfinite(q), axis=1)
    idx = np.where(ok, np.arange(len(q)), -1)
    idx = np.maximum.accumulate(idx) if len(idx) else idx
    out = np.full_like(q, np.nan)
    have = idx >= 0
    out[have] = q[idx[have]]
    return out


def _make_filter(name: str, beta: float):
    if name == "vqf":
        return make_filter("vqf")  # VQF's own defaults; it starts from its first sample, not from TRIAD
    return EKF() if name == "ekf" else Madgwick(beta=beta)


def run_method(
    spec: MethodSpec,
    gyr,
    acc,
    mag,
    dt: float,
    received=None,
    beta: float = MADGWICK_BETA,
    settings: RecoverySettings | None = None,
    samples_per_packet: int = 6,
) -> np.ndarray:
    """Orientation ``(N, 4)`` (scalar first, sensor→ENU) of one node by method ``spec``.

    ``gyr`` rad/s, ``acc`` m/s², ``mag`` µT ``(N, 3)``; ``received`` ``(N,)``
    bool (``None``: all received). Filters are seeded by the TRIAD estimate of
    the first received sample. ``bridge`` / ``bridge+fill`` run the node's
    samples through wire format v2 in packets of ``samples_per_packet``
    (:func:`.wire_v2.run_v2_node`).
    """
    n = len(gyr)
    rec = np.ones(n, dtype=bool) if received is None or spec.lossless else np.asarray(received, dtype=bool)
    if spec.filter is None:
        return hold_last(estimate(acc, mag, method="triad"), rec)
    if parse_strategy(spec.strategy) & BRIDGE:
        est = LossTolerantEstimator(_make_filter(spec.filter, beta), "hold", single_frame="triad", settings=settings)
        return run_v2_node(est, spec.strategy, gyr, acc, mag, dt, rec, samples_per_packet)[0]
    est = LossTolerantEstimator(_make_filter(spec.filter, beta), spec.strategy, single_frame="triad", settings=settings)
    return est.run(gyr, acc, mag, dt=dt, received=rec).q
