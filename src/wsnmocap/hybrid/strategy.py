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
                    ``(1 + λ)·Δt`` (constant-rate assumption): an exact
                    rotation by its rate over the gap, then the normal step
``interp``          the lost gyro samples (and optionally acc/mag) are rebuilt
                    by linear interpolation between the samples around the gap
                    and the filter runs through them first
``adaptive-gain``   the gain (β, Kp) is raised by ``gain_boost·(1 - μ_λ)`` and
                    decays back with time constant ``gain_decay``; the raised
                    gain is capped at ``0.5/Δt`` so a step never overshoots
``ekf``             the EKF's covariance grows over the gap by
                    ``(gap_rate·λ·Δt)²`` per axis, so the next update weighs
                    acc/mag by the real uncertainty (needs the EKF filter)
``gated``           confidence-weighted re-seeding (found by ``wsnmocap
                    eval`` on the BROAD recordings, docs/evaluation.md): a gap
                    leaves an uncertainty P (rad²) on inclination and on
                    heading, learned from how well the gap's rotation can be
                    predicted; from then on every received sample corrects
                    inclination from the accelerometer and heading from the
                    magnetometer with the Kalman weight ``P / (P + R)``, where
                    the sample's noise R grows with signs of body acceleration
                    and magnetic disturbance. The correction lasts until P is
                    below (0.01 rad)² or the filter's own correction is
                    faster, so a gap that ends during strong motion is
                    corrected once the measurements can be trusted.
``bridge``          (wire format v2 only) at the first packet after a gap the
                    filter is re-seeded with the pre-gap estimate carried
                    across by the node's own integrated increment
                    (:mod:`wsnmocap.hybrid.bridged`)
``bridge+fill``     ``bridge``, and the lost samples are rebuilt from the
                    packet's orientation history (a late correction)
``window``          ``gated``'s learned gap uncertainty as the prior, then an
                    estimate from every sample since the gap: acc vectors and
                    mag directions rotated into one frame with the gyro and
                    averaged (body acceleration averages away), the MAP
                    correction from the two means and the prior, trusted as
                    the evidence grows and the samples agree; a magnet carried
                    with the sensor is learned from gyro and mag and taken
                    off the mag samples; the filter carries on from it
                    (:mod:`wsnmocap.hybrid.window`)
==================  ==========================================================

Combinations join names with ``+`` (``interp+slerp``, ``interp+gated``, ...);
``slerp`` excludes ``slerp-output`` and ``gated``, and ``dt-stretch``
excludes ``interp``.

``gated`` in detail
-------------------
Quaternions: scalar first, sensor→ENU; ``q`` is the filter's orientation
after its own step on the sample.

*Gap uncertainty, learned.* While samples arrive, every received sample is
also the end of virtual gaps of L = 6, 12, 24 and 48 samples: ``y`` is the
rotation the gyro integrates over the L samples before it and ``u`` what
linear interpolation between the rates at the window's ends would integrate
(rotation vectors, small-angle sums). Running means (time constant
``gate_learn``, updated every 6th received sample of a run: the shortest L, so
every sample still lies in a measured window of each length) of ``|u|²``,
``u·y`` and ``|y|²`` give, for a real gap of λ
samples (interpolated between the Ls, scaled by λ/L beyond them), the
least-squares shrink factor ``α = clip(u·y / |u|², 0, 1)`` of the
interpolation and its residual ``σ² = |y − α·u|²``. With ``interp`` the
rebuilt gap rates are multiplied by α (fast back-and-forth motion makes the
interpolation overshoot, so it is shrunk toward holding); without it α = 0
(the gap is skipped). Both P grow by ``σ² + (gate_rate·T)²`` for a gap of
``T`` s. Before anything was learned the growth is ``(gate_rate·T + Δ)²`` with
``Δ = ½·|ω_after − ω_before|·T`` (rebuilt gap) or ``½·(|ω_before| + |ω_after|)·T``.

*Inclination.* ``v = R(q)·acc/|acc|`` is the measured up direction in the
earth frame, ``θ = ∠(v, z)``. Its noise is
``sd_t = gate_noise + gate_acc·| |acc|/g_ref − 1 | + gate_gyr·|ω| + gate_disp·s``
where ``s`` is the spread (running standard deviation, time constant
``gate_window``) of v: gravity stays put in the earth frame, body
acceleration does not. For three samples after a gap, until the spread means
something, nothing is corrected. Then ``w_t = P_t / (P_t + sd_t²)``,
``q ← exp(w_t·θ·(v × z)/|v × z|) ⊗ q``, ``P_t ← (1 − w_t)·P_t``.

*Heading.* ``m = R(q)·mag``, ``ψ = atan2(m_x, m_y)`` (the horizontal field
should point north, +y); ``sd_h = gate_noise + gate_mag·d_m`` with
``d_m = | |mag|/m_ref − 1 | + |δ − δ_ref|`` (δ the dip angle),
``R_h = sd_h² + tan²(δ_ref)·P_t``; ``w_h = P_h / (P_h + R_h)``,
``q ← exp(w_h·ψ·z) ⊗ q``, ``P_h ← (1 − w_h)·P_h``. Skipped while
``tan²(δ_ref)·P_t > P_h``: a wrong tilt turns every sample's heading the same
way, so the heading waits for the tilt.

Either correction is skipped when its innovation exceeds
``gate_sigma·sqrt(P + R)``; the filter is re-seeded with the result. A P below
(0.01 rad)² is set to 0: the correction ends and the strategy is the plain
filter again (a fixed cut, not a tuned constant: anywhere from 1e-4 to
0.05 rad it moved ``interp+gated``'s BROAD post-gap RMSE by under 0.15°). So is
a P whose best correction, the weight ``P / (P + gate_noise²)`` of an error
√P, removes no more than the filter's own step does: Madgwick's turns by
2β·Δt (``P·√P <= 2β·Δt·(P + gate_noise²)``), Mahony's removes the fraction
Kp·Δt; from there the filter closes the rest faster on its own (no constant:
the filter's gain; the EKF and ``window``, which takes P as its prior, keep the
fixed cut only). At full weight the two steps give the TRIAD
estimate. The references g_ref, m_ref (norms) and δ_ref follow the
measurements with time constant ``gate_ref_tau``, from samples whose acc and
mag norms are within 10 % of them, every 6th received sample of a run. Without loss P stays 0 and the strategy
is exactly the plain filter; everything it remembers lives in the carry
vector, so batch and packet-by-packet streaming agree.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np
from numba import njit

from ..arrays import check_int, check_real
from ..setting import documented, setting

# Bit flags understood by the compiled recovery loop.
SLERP_STATE = 1
SLERP_OUTPUT = 2
DT_STRETCH = 4
INTERP = 8
ADAPTIVE_GAIN = 16
COV_INFLATE = 32
GATED = 64
# Wire-format-v2 strategies: the compiled loop ignores these bits; hybrid.bridged acts on them.
BRIDGE = 128
FILL = 256
# Evidence since the gap (hybrid.window), on top of gated's learned gap uncertainty.
WINDOW = 512

STRATEGY_FLAGS = {
    "hold": 0,
    "slerp": SLERP_STATE,
    "slerp-output": SLERP_OUTPUT,
    "dt-stretch": DT_STRETCH,
    "interp": INTERP,
    "adaptive-gain": ADAPTIVE_GAIN,
    "ekf": COV_INFLATE,
    "gated": GATED,
    "bridge": BRIDGE,
    "fill": FILL,
    "window": WINDOW,
}

#: The paper's strategy and its classic alternatives, in the order reports list them
#: (what ``wsnmocap demo`` compares by default).
STRATEGIES = ("hold", "slerp", "slerp-output", "dt-stretch", "interp", "adaptive-gain", "ekf")

#: Every single strategy name: :data:`STRATEGIES`, the confidence-weighted ``gated`` and ``window``.
ALL_STRATEGIES = tuple(n for n, f in STRATEGY_FLAGS.items() if not f & (BRIDGE | FILL))

#: Strategies that need the node's orientation (wire format v2, ``--packet-format v2``).
NODE_STRATEGIES = ("bridge", "bridge+fill")

_EXCLUSIVE = ((SLERP_STATE, SLERP_OUTPUT), (DT_STRETCH, INTERP), (SLERP_STATE, GATED), (SLERP_OUTPUT, GATED),
              (SLERP_STATE, WINDOW), (SLERP_OUTPUT, WINDOW))
# The bridge replaces what these do at the end of a gap.
_NOT_WITH_BRIDGE = SLERP_STATE | SLERP_OUTPUT | DT_STRETCH | INTERP | ADAPTIVE_GAIN | COV_INFLATE | GATED | WINDOW


def parse_strategy(name: str) -> int:
    """Turn a strategy string such as ``"interp+slerp"`` into its flag set.

    Raises ``ValueError`` for unknown parts and for combinations that exclude
    each other (``slerp`` with ``slerp-output``, ``dt-stretch`` with ``interp``,
    ``gated`` with ``slerp`` or ``slerp-output``).
    """
    if not isinstance(name, str) or not name.strip():
        raise ValueError("strategy must be a non-empty string such as 'slerp' or 'interp+slerp'")
    flags = 0
    for part in name.strip().lower().split("+"):
        part = part.strip()
        if part not in STRATEGY_FLAGS:
            raise ValueError(f"unknown strategy {part!r} in {name!r}; choose from {', '.join(ALL_STRATEGIES)}, joined with '+'")
        flags |= STRATEGY_FLAGS[part]
    for a, b in _EXCLUSIVE:
        if flags & a and flags & b:
            raise ValueError(f"strategy {name!r} combines parts that exclude each other")
    if flags & FILL and not flags & BRIDGE:
        raise ValueError(f"strategy {name!r}: 'fill' needs 'bridge' (use 'bridge+fill')")
    if flags & BRIDGE and flags & _NOT_WITH_BRIDGE:
        raise ValueError(f"strategy {name!r}: 'bridge' is used alone or as 'bridge+fill'")
    return flags


def strategy_name(flags: int) -> str:
    """Canonical name of a flag set (``hold`` for none)."""
    parts = [n for n, f in STRATEGY_FLAGS.items() if f and flags & f]
    return "+".join(parts) if parts else "hold"


@njit(cache=True)
def mu_weight(lam, rho, tau):
    """``μ_λ = ρ / (λ/τ + ρ)`` without checks: the one statement of eq. 3.

    The compiled recovery loop calls it on floats; :func:`mu_lambda` runs the
    same source (``mu_weight.py_func``) on validated numpy arrays.
    """
    return rho / (lam / tau + rho)


def mu_lambda(lam, rho: int = 1, tau: int = 1):
    """The paper's interpolation weight ``μ_λ = ρ / (λ/τ + ρ)`` (eq. 3).

    ``μ = 1`` trusts the fusion filter (no loss), ``μ → 0`` the single-frame
    estimate as the gap length ``λ`` (samples) grows. ρ and τ are positive
    integers; ``ValueError`` otherwise, or for negative λ.
    """
    check_int(rho, "rho", lo=1)
    check_int(tau, "tau", lo=1)
    lam = np.asarray(lam, dtype=np.float64)
    if np.any(lam < 0) or np.any(~np.isfinite(lam)):
        raise ValueError("lambda (lost samples) must be finite and >= 0")
    out = mu_weight.py_func(lam, float(rho), float(tau))
    return float(out) if out.ndim == 0 else out


_TUNE_RECOVERY = ("benchmarks/tune_recovery.py (docs/recovery-defaults.md): simulated forearm node, 50 Hz, "
                  "ge:p=0.028,r=0.25, post-gap RMSE over 6 seeds × 90 s")
_BROAD_GATED = ("wsnmocap eval / sweep on BROAD at 50 Hz with 10 % loss (docs/evaluation.md): noise model fitted to "
                "TRIAD's inclination error, then swept; in-sample. Sensitivity (halved/doubled): "
                "benchmarks/tune_recovery.py --broad, docs/recovery-defaults.md")
_WINDOW_SMOOTH = ("held fixed in the BROAD cross-validation (a smoothness trade-off, two-stage low-pass): 0.1 s gives 13.59° post-gap and "
                  "1.08× the lossless hand-over jerk (worst trial 2.28×), 0.15 s 13.86° and 0.96× (worst 1.40×), 0.2 s 14.11° and 0.93× "
                  "(worst 1.14×) (docs/evaluation.md, raw-sample nodes, session 5)")
_BROAD_WINDOW = ("leave-one-group-out cross-validation on BROAD, 11 trials, 50 Hz, ge:p=0.028,r=0.25, 5 seeds "
                 "(benchmarks/tune_recovery.py --broad; in- and out-of-sample in docs/evaluation.md)")


@documented
@dataclass(frozen=True)
class RecoverySettings:
    """Parameters of the recovery strategies (the ``gated`` and ``window`` equations: module docstring).

    Every field's meaning, unit, default and the evaluation that chose it is
    declared with it (:func:`wsnmocap.setting.setting`) and listed below and
    in docs/settings.md. In short: ``rho``, ``tau``, ``gain_*`` and
    ``gap_rate`` come from ``benchmarks/tune_recovery.py`` on simulated arm
    motion (docs/recovery-defaults.md); the ``gate_*`` ones from ``wsnmocap
    eval`` / ``sweep`` on BROAD, chosen on the recordings the evaluation
    reports (expect them to be somewhat optimistic there); the ``window_*``
    ones from leave-one-group-out cross-validation on BROAD.
    """

    rho: int = setting(4, "", chosen_by=_TUNE_RECOVERY + ": ρτ = 4 best (7.63° post-gap; the paper's ρ = τ = 1 gives 8.29°)",
                       meaning="Weight of the filter's state after λ lost samples: μ_λ = ρτ / (λ + ρτ) (only ρτ matters).")
    tau: int = setting(1, "", chosen_by=_TUNE_RECOVERY + ": ρτ = 4 best (with rho)",
                       meaning="Second factor of μ_λ (see rho).")
    gap_output: str = setting("hold", "", chosen_by="no sweep; 'predict' was worse on BROAD (59.9° against 53.4° in-gap, 3-seed sweep, docs/evaluation.md)",
                              meaning="Output at lost sample times: 'hold' the last orientation, or 'predict' it with the last received angular rate.")
    interp_accmag: bool = setting(False, "", chosen_by="no evaluation: off, so only measured acc/mag correct the filter",
                                  meaning="``interp`` also rebuilds accelerometer and magnetometer samples (else the rebuilt samples are gyro-only steps).")
    gain_boost: float = setting(100.0, "", chosen_by=_TUNE_RECOVERY + ": 100 best of 5-100 (13.6°), effectively a reset onto acc/mag",
                                meaning="``adaptive-gain``: the gain is multiplied by 1 + gain_boost·(1 − μ_λ) right after a gap.")
    gain_decay: float = setting(0.5, "s", chosen_by=_TUNE_RECOVERY + ": 0.5 s best with gain_boost 100",
                                meaning="``adaptive-gain``: time constant of the boost's exponential decay.")
    gap_rate: float = setting(1.0, "rad/s", chosen_by=_TUNE_RECOVERY + ": 1.0 best (12.43°), flat from 0.5 to 4",
                              meaning="``ekf``: standard deviation of the unknown angular rate during a gap; P grows by (gap_rate·λ·Δt)² per axis.")
    gate_rate: float = setting(0.1, "rad/s", chosen_by=_BROAD_GATED,
                               meaning="``gated``: floor of the unknown rate in a gap: P grows by at least ``(gate_rate·T)²`` for a gap of T s.")
    gate_noise: float = setting(0.09, "rad", chosen_by=_BROAD_GATED,
                                meaning="``gated``: standard deviation of one accelerometer / magnetometer direction sample when nothing disturbs it.")
    gate_acc: float = setting(3.5, "rad", chosen_by=_BROAD_GATED,
                              meaning="``gated``: growth of the inclination noise per unit of ``| |acc|/g_ref − 1 |``.")
    gate_mag: float = setting(2.0, "rad", chosen_by=_BROAD_GATED,
                              meaning="``gated``: growth of the heading noise per unit of relative ``|mag|`` deviation plus dip deviation (rad).")
    gate_sigma: float = setting(3.0, "", chosen_by=_BROAD_GATED,
                                meaning="``gated``: innovation gate in standard deviations (0 disables it).")
    gate_ref_tau: float = setting(20.0, "s", chosen_by=_BROAD_GATED,
                                  meaning="``gated``: time constant of the running references of ``|acc|``, ``|mag|`` and the dip angle.")
    gate_gyr: float = setting(0.05, "s", chosen_by=_BROAD_GATED,
                              meaning="``gated``: growth of the inclination noise (rad) per rad/s of rotation rate.")
    gate_learn: float = setting(10.0, "s", chosen_by=_BROAD_GATED,
                                meaning="``gated``: time constant of the running virtual-gap statistics (shrink factor and gap uncertainty).")
    gate_disp: float = setting(5.0, "", chosen_by=_BROAD_GATED,
                               meaning="``gated``: inclination noise (rad) per rad of spread of the measured up direction, earth frame (0: ignored).")
    gate_window: float = setting(0.2, "s", chosen_by=_BROAD_GATED,
                                 meaning="``gated``: time constant of that spread.")
    window_noise: float = setting(0.1, "rad", chosen_by=_BROAD_WINDOW,
                                  meaning="``window``: noise floor of a mean direction.")
    window_spread: float = setting(1.0, "", chosen_by=_BROAD_WINDOW,
                                   meaning="``window``: weight of the angular spread of the rotated samples.")
    window_tau: float = setting(0.05, "s", chosen_by=_BROAD_WINDOW,
                                meaning="``window``: evidence time: the noise of the means falls as ``1 / (1 + T/window_tau)``.")
    window_acc: float = setting(3.5, "", chosen_by=_BROAD_WINDOW,
                                meaning="``window``: weight of the mean ``| |acc|/g_ref − 1 |``.")
    window_mag: float = setting(1.25, "", chosen_by=_BROAD_WINDOW,
                                meaning="``window``: weight of the mean ``|mag|`` deviation plus the dip deviation of the means.")
    window_tmax: float = setting(20.0, "s", chosen_by=_BROAD_WINDOW,
                                 meaning="``window``: the filter carries on alone this long after the gap.")
    window_smooth: float = setting(0.15, "s", chosen_by=_WINDOW_SMOOTH,
                                   meaning="``window``: time constant of the two-stage low-pass through which the correction is applied (0: none).")
    window_iron_tau: float = setting(5.0, "s", chosen_by=_BROAD_WINDOW,
                                     meaning="``window``: memory of the carried magnet's field learned from gyro and mag (:mod:`wsnmocap.hybrid.hard_iron`).")
    window_iron_prior: float = setting(0.1, "s", chosen_by="a small ridge, not tuned (issue 12, session 5): 0.003-0.1 s gives BROAD post-gap "
                                       "13.92-14.09°; its effect shows only on the attached-magnet trials, so leaving them out of the "
                                       "cross-validation picked a prior that turns the magnet model off (docs/evaluation.md)",
                                       meaning="``window``: weight of 'no magnet' in that estimate, in seconds of turning evidence.")
    window_every: float = setting(0.0, "s", chosen_by="0: every schedule tried costs BROAD post-gap accuracy (0.04 s: +0.15° in 11 of 11 trials; benchmarks/tune_recovery.py --schedule, docs/evaluation.md)",
                                  meaning="``window``: time between two solves for the correction (0: at every sample); the "
                                          "applied correction keeps its low-pass in between.")

    def __post_init__(self):
        check_int(self.rho, "rho", lo=1)
        check_int(self.tau, "tau", lo=1)
        if self.gap_output not in ("hold", "predict"):
            raise ValueError(f"gap_output must be 'hold' or 'predict', got {self.gap_output!r}")
        for name in ("gain_boost", "gap_rate", "gate_rate", "gate_acc", "gate_mag", "gate_sigma", "gate_gyr", "gate_disp"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {v}")
        if not (math.isfinite(self.gain_decay) and self.gain_decay > 0):
            raise ValueError(f"gain_decay must be a finite number of seconds > 0, got {self.gain_decay}")
        for name in ("window_spread", "window_acc", "window_mag", "window_smooth", "window_every"):
            check_real(getattr(self, name), name, lo=0)
        for name in ("gate_noise", "gate_ref_tau", "gate_learn", "gate_window", "window_noise", "window_tau",
                     "window_tmax", "window_iron_tau", "window_iron_prior"):
            check_real(getattr(self, name), name, lo=0, lo_open=True)

    def as_vector(self) -> np.ndarray:
        """The settings as the compiled loop reads them: float64, one per field, at the ``S_*`` indices.

        ``gap_output`` becomes 1.0 for ``"predict"`` (0.0 for ``"hold"``), booleans and
        integers their float values.
        """
        values = {f.name: getattr(self, f.name) for f in fields(self)}
        values["gap_output"] = self.gap_output == "predict"
        return np.array([float(v) for v in values.values()], dtype=np.float64)

    def window_params(self) -> np.ndarray:
        """The ``window`` parameters in the order :mod:`.window` reads them."""
        return np.array([self.window_noise, self.window_spread, self.window_tau, self.window_mag, self.window_tmax,
                         self.window_acc, self.window_smooth, self.window_iron_tau, self.window_iron_prior,
                         self.window_every],
                        dtype=np.float64)


# Index of each RecoverySettings field in RecoverySettings.as_vector(), in field order (a test
# checks the two agree). numba reads module-level integers as compile-time constants.
(S_RHO, S_TAU, S_PREDICT, S_INTERP_ACCMAG, S_GAIN_BOOST, S_GAIN_DECAY, S_GAP_RATE, S_GATE_RATE, S_GATE_NOISE,
 S_GATE_ACC, S_GATE_MAG, S_GATE_SIGMA, S_GATE_REF_TAU, S_GATE_GYR, S_GATE_LEARN, S_GATE_DISP,
 S_GATE_WINDOW, S_WINDOW_NOISE, S_WINDOW_SPREAD, S_WINDOW_TAU, S_WINDOW_ACC, S_WINDOW_MAG,
 S_WINDOW_TMAX, S_WINDOW_SMOOTH, S_WINDOW_IRON_TAU, S_WINDOW_IRON_PRIOR, S_WINDOW_EVERY) = range(27)
SETTINGS_SIZE = 27
