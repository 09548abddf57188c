"""The paper's arm-extension experiment (De Vito et al., Section IV) on simulated data.

Set-up, following the paper:

* two nodes, humerus and forearm, sampled at 50 Hz by the paper's platform
  (:data:`wsnmocap.simulation.PAPER_PLATFORM`: L3GD20 gyroscope, LSM303DLHC
  accelerometer/magnetometer, seeded noise and residual biases);
* a 90° arm extension (:class:`~wsnmocap.simulation.ArmExtension`, shoulder
  flexion from hanging to horizontal, minimum-jerk, 2 s) with the elbow
  straight, so the ideal elbow angle is 0° throughout;
* the humerus stream loses packets by ``profile`` (default: 4 packets of 6
  samples right after sample 80, ``burst:at=80,packets=4``); the forearm is
  lossless;
* the same method runs on both nodes; the elbow angle is the paper's pitch
  difference (:func:`wsnmocap.joints.pitch_difference_angle`), the
  relative-rotation angle is reported beside it.

Methods: the single-frame estimator alone (TRIAD per sample, the last value
held at lost samples), the data-fusion filter alone (Madgwick, strategy
``hold``), the paper's hybrid (``slerp``) and every other recovery strategy of
:mod:`wsnmocap.hybrid` (``ekf`` strategies run on the EKF, the rest on
Madgwick), the paper's hybrid on the VQF backend (``slerp@vqf``, VQF's
defaults, started by VQF from its first sample), ``bridge`` and
``bridge+fill`` over wire format v2 (both nodes send v2 packets with their own
integrated orientation and history, :mod:`.wire_v2`), plus a lossless Madgwick
run as a reference.

Choices not fixed by the paper (documented in the report):

* Madgwick ``β = 0.1`` rad/s (:data:`MADGWICK_BETA`), the default of
  Madgwick's reference code and of this library. By Madgwick's rule
  ``β = √(3/4)·ω̃`` it allows a gyro error of ω̃ ≈ 6.6 °/s, generous for the
  L3GD20 after calibration, so the filter stays responsive at 50 Hz; it bounds
  the acc/mag correction to ``2β ≈ 11.5 °/s``, which is what makes the filter
  slow to pull back an orientation that missed the motion during a gap. A
  smaller β converges more slowly still; a larger one follows sensor noise and
  the arm's linear acceleration more.
* The filters start converged: they are seeded with the TRIAD estimate of the
  first sample, taken during :data:`REST_BEFORE` s of rest before the motion.
* :data:`REST_AFTER` s of rest after the motion (the motion's default is 2 s)
  so that a slow recovery after the loss is seen to its end.
* At lost samples every method outputs its last orientation (``gap_output =
  "hold"``); the paper does not say what it displayed during the gap.

Quaternions are Hamilton, scalar first ``[w, x, y, z]``, sensor→ENU. Angles in
the arrays are radians; row entries ending in ``_deg`` are degrees, ``_s``
seconds, ``_rad_s3`` rad/s³.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .. import joints, metrics
from ..arrays import check_int
from ..hybrid import RecoverySettings
from ..loss import LossRealisation, inject, parse_profile
from ..simulation import SEGMENTS, ArmExtension, ArmRecording, simulate_arm
from .linear_pitch import SECTION2_PROFILE, run_linear_pitch
from .methods import (
    DEFAULT_STRATEGIES,
    MADGWICK_BETA,
    REFERENCE,
    SINGLE_FRAME,
    MethodSpec,
    check_profile,
    hold_last,
    method_specs,
    run_method,
)

__all__ = [
    "DEFAULT_PROFILE",
    "DEFAULT_STRATEGIES",
    "MADGWICK_BETA",
    "REST_BEFORE",
    "REST_AFTER",
    "ERROR_THRESHOLD_DEG",
    "SINGLE_FRAME",
    "REFERENCE",
    "PAPER",
    "MethodSpec",
    "MethodRun",
    "ExperimentResult",
    "method_specs",
    "check_profile",
    "hold_last",
    "run_method",
    "run_arm_extension",
]

#: The paper's loss: four 6-sample packets right after sample 80 (humerus only).
DEFAULT_PROFILE = "burst:at=80,packets=4"

#: Rest (s) before the extension: the filters start from TRIAD and settle there.
REST_BEFORE = 1.0

#: Rest (s) after the extension, long enough to watch a slow recovery end.
REST_AFTER = 4.0

#: Elbow-angle error (deg) above which the joint angle counts as deviating.
ERROR_THRESHOLD_DEG = 5.0

#: What the paper reports (Sections II and IV), for the side-by-side table.
PAPER = {
    "data_fusion_deviation_s": 2.0,  # "considerable deviation ... for more than 2 s (about 100 samples)"
    "data_fusion_deviation_samples": 100,
    "single_frame_peak_bound_deg": 20.0,  # "upper-bound of elbow joint error below 20°", but jerky
    "hybrid_error_deg": 10.0,  # "error of elbow joint angle stays ... around 10° for about 1 s only"
    "hybrid_duration_s": 1.0,
    "section2_single_frame_max_deg": 8.5,  # Section II, Fig. 3
    "section2_data_fusion_max_deg": 14.9,
}


@dataclass
class MethodRun:
    """Per-sample output of one method on both nodes.

    ``q`` node → ``(N, 4)`` orientation (scalar first, sensor→ENU); ``pitch``
    node → ``(N,)`` rad; ``elbow`` the pitch-difference elbow angle (rad),
    ``elbow_rotation`` the relative-rotation angle (rad), ``elbow_error``
    ``elbow`` minus the true elbow angle (rad).
    """

    spec: MethodSpec
    q: dict[str, np.ndarray]
    pitch: dict[str, np.ndarray]
    elbow: np.ndarray
    elbow_rotation: np.ndarray
    elbow_error: np.ndarray

    @property
    def key(self) -> str:
        return self.spec.key

    @property
    def label(self) -> str:
        return self.spec.label


@dataclass
class ExperimentResult:
    """Everything :func:`run_arm_extension` computed.

    ``t`` sample times (s); ``received`` the humerus's per-sample received
    flags; ``loss`` the humerus :class:`~wsnmocap.loss.LossRealisation`;
    ``truth`` true arrays (``q_humerus``, ``q_forearm`` quaternions, ``pitch_humerus``,
    ``pitch_forearm``, ``elbow``, ``elbow_rotation`` in rad); ``methods``
    key → :class:`MethodRun` in run order; ``rows`` one dict of scalar metrics
    per method (below); ``section2`` the Section II
    analogue (:class:`~wsnmocap.experiments.linear_pitch.LinearPitchResult`)
    or ``None``; ``settings`` the parameters used; ``paper`` :data:`PAPER`.

    ``rows`` hold per method: ``peak_elbow_error_deg`` (whole run, the held
    gap included), ``peak_after_loss_deg`` (from the first sample received
    after a gap on), ``time_above_threshold_s`` (total time with error >
    ``threshold_deg``), ``recovery_time_s`` (from a gap's end until the
    error stays below the threshold; worst event), ``rms_elbow_error_deg``,
    ``peak_rotation_error_deg``/``rms_rotation_error_deg`` (relative-rotation
    angle), ``humerus_rms_error_deg`` (total orientation error), and the
    humerus trajectory's ``rms_jerk_rad_s3`` and ``jerk_ratio`` to the
    truth's, over all samples and (``*_received``) over jerk values made of
    received samples only.
    """

    seed: int
    profile: str
    rate: float
    t: np.ndarray
    received: np.ndarray
    loss: LossRealisation
    truth: dict[str, np.ndarray]
    methods: dict[str, MethodRun]
    rows: list[dict]
    settings: dict
    section2: object | None = None
    paper: dict = field(default_factory=lambda: dict(PAPER))
    timings: dict = field(default_factory=dict)

    @property
    def dt(self) -> float:
        """Sample period, s."""
        return 1.0 / self.rate

    @property
    def events(self):
        """Gaps of the humerus stream (:class:`wsnmocap.loss.LossEvent`, in samples)."""
        return self.loss.events

    def row(self, key: str) -> dict:
        """The metrics row of method ``key``."""
        for r in self.rows:
            if r["method"] == key:
                return r
        raise KeyError(f"no method {key!r}; methods are {[r['method'] for r in self.rows]}")


def _nanmax(x) -> float:
    x = np.asarray(x, dtype=np.float64)
    return float(np.nanmax(x)) if np.any(np.isfinite(x)) else math.nan


def _metrics_row(run: MethodRun, truth: dict, received: np.ndarray, events, rate: float, threshold_deg: float) -> dict:
    dt = 1.0 / rate
    n = len(received)
    abs_err = np.abs(run.elbow_error)
    err_deg = np.degrees(abs_err)
    rot_err = np.abs(run.elbow_rotation - truth["elbow_rotation"])
    q_h, q_true = run.q["humerus"], truth["q_humerus"]
    evs = [] if run.spec.lossless else list(events)
    if evs:
        # The window runs to the end of the recording so a slow recovery is measured, not cut.
        recs = metrics.event_recovery(abs_err, evs, rate, window=n / rate, tolerance_deg=threshold_deg)
        peak_after = _nanmax([r.peak_error_deg for r in recs])
        recovery = _nanmax([r.recovery_time_s for r in recs])
        recovered = all(r.recovered for r in recs)
    else:
        peak_after, recovery, recovered = math.nan, math.nan, True
    jerk_mask = np.ones(n, dtype=bool) if run.spec.lossless else received
    return {
        "method": run.key,
        "label": run.label,
        "filter": run.spec.filter or "triad",
        "peak_elbow_error_deg": _nanmax(err_deg),
        "peak_after_loss_deg": peak_after,
        "time_above_threshold_s": float(np.sum(err_deg > threshold_deg) * dt),
        "recovery_time_s": recovery,
        "recovered": bool(recovered),
        "rms_elbow_error_deg": metrics.rmse_deg(run.elbow_error),
        "peak_rotation_error_deg": math.degrees(_nanmax(rot_err)),
        "rms_rotation_error_deg": metrics.rmse_deg(rot_err),
        "humerus_rms_error_deg": metrics.rmse_deg(metrics.orientation_error(q_h, q_true).total),
        "rms_jerk_rad_s3": metrics.rms_jerk(q_h, dt),
        "jerk_ratio": metrics.jerk_ratio(q_h, q_true, dt),
        # Only jerk values whose four samples were all received: smoothness in normal operation.
        "rms_jerk_received_rad_s3": metrics.rms_jerk(q_h, dt, mask=jerk_mask),
        "jerk_ratio_received": metrics.jerk_ratio(q_h, q_true, dt, mask=jerk_mask),
    }


def _method_run(spec: MethodSpec, rec: ArmRecording, received: np.ndarray, beta: float, settings) -> MethodRun:
    q = {}
    for node in SEGMENTS:
        d = rec[node]
        # Only the humerus stream is lossy (paper, Section IV).
        q[node] = run_method(spec, d.gyr, d.acc, d.mag, rec.dt, received if node == "humerus" else None, beta, settings,
                             rec.samples_per_packet)
    elbow = joints.pitch_difference_angle(q["humerus"], q["forearm"])
    return MethodRun(
        spec=spec,
        q=q,
        pitch={node: joints.pitch(q[node]) for node in SEGMENTS},
        elbow=elbow,
        elbow_rotation=joints.relative_rotation_angle(q["humerus"], q["forearm"]),
        elbow_error=elbow - rec.elbow_angle,
    )


def run_arm_extension(
    seed: int = 0,
    profile: str = DEFAULT_PROFILE,
    strategies=None,
    duration: float | None = None,
    *,
    beta: float = MADGWICK_BETA,
    settings: RecoverySettings | None = None,
    section2: bool = True,
    section2_profile: str | None = None,
    threshold_deg: float = ERROR_THRESHOLD_DEG,
) -> ExperimentResult:
    """Run the paper's arm-extension experiment on one simulated recording.

    ``seed`` (int >= 0) fixes the sensor noise and biases (and random loss
    models); ``profile`` is the humerus stream's loss profile
    (:func:`wsnmocap.loss.parse_profile`); ``strategies`` (iterable,
    comma-separated str or None for :data:`DEFAULT_STRATEGIES`) the recovery
    strategies to compare: the single-frame method and the lossless reference
    always run. ``duration`` (s) defaults to the motion's (1 s rest, 2 s
    extension, :data:`REST_AFTER` s rest); ``beta`` is the Madgwick gain
    (rad/s); ``settings`` ρ, τ and the other strategy parameters (default
    ρ = τ = 1); ``section2`` also runs the Section II analogue
    (:func:`~.linear_pitch.run_linear_pitch`) with loss profile
    ``section2_profile`` (default :data:`~.linear_pitch.SECTION2_PROFILE`);
    ``threshold_deg`` is the elbow error (deg) counted as deviating. Returns an
    :class:`ExperimentResult`; its docstring lists the keys of ``rows``.
    """
    import time

    model, specs = _checked_arguments(seed, profile, strategies, duration, beta, threshold_deg)
    motion = ArmExtension(rest_before=REST_BEFORE, rest_after=REST_AFTER)
    timings = {}
    t0 = time.perf_counter()
    rec = simulate_arm(motion, duration=duration, seed=int(seed))
    loss = inject(len(rec), model, seed=int(seed), samples_per_packet=rec.samples_per_packet)
    received = loss.sample_received
    truth = _arm_truth(rec)
    methods = {s.key: _method_run(s, rec, received, beta, settings) for s in specs}
    rows = [_metrics_row(m, truth, received, loss.events, rec.rate, threshold_deg) for m in methods.values()]
    timings["arm_extension_s"] = time.perf_counter() - t0

    s2 = None
    if section2:
        t1 = time.perf_counter()
        s2 = run_linear_pitch(seed=int(seed), profile=section2_profile or SECTION2_PROFILE, beta=beta)
        timings["section2_s"] = time.perf_counter() - t1

    return ExperimentResult(
        seed=int(seed), profile=model.to_string(), rate=float(rec.rate), t=rec.t,
        received=received, loss=loss, truth=truth, methods=methods, rows=rows,
        settings=_settings_record(motion, rec, beta, settings or RecoverySettings(), threshold_deg, specs),
        section2=s2, timings=timings,
    )


def _checked_arguments(seed, profile, strategies, duration, beta, threshold_deg):
    """``(loss model, method specs)`` of :func:`run_arm_extension`'s arguments, or ``ValueError`` naming the bad one."""
    check_int(seed, "seed", lo=0)
    if not (isinstance(beta, (int, float)) and math.isfinite(beta) and beta >= 0):
        raise ValueError(f"beta must be a finite number >= 0 rad/s, got {beta!r}")
    if not (math.isfinite(threshold_deg) and threshold_deg > 0):
        raise ValueError(f"threshold_deg must be a positive number of degrees, got {threshold_deg!r}")
    model = parse_profile(profile)
    specs = method_specs(strategies)
    if duration is not None and not (math.isfinite(duration) and duration > 0):
        raise ValueError(f"duration must be a positive number of seconds, got {duration!r}")
    return model, specs


def _arm_truth(rec: ArmRecording) -> dict:
    """True humerus/forearm quaternions (scalar first, sensor to ENU), pitches and elbow angles (rad)."""
    return {
        "q_humerus": rec.humerus.q,
        "q_forearm": rec.forearm.q,
        "pitch_humerus": joints.pitch(rec.humerus.q),
        "pitch_forearm": joints.pitch(rec.forearm.q),
        "elbow": rec.elbow_angle,
        "elbow_rotation": joints.relative_rotation_angle(rec.humerus.q, rec.forearm.q),
    }


def _settings_record(motion, rec: ArmRecording, beta: float, settings_used, threshold_deg: float, specs) -> dict:
    """The parameters of the run, as stored in ``ExperimentResult.settings`` and ``results.json``."""
    n = len(rec)
    return {
        "motion": repr(motion),
        "duration_s": float(n / rec.rate),
        "n_samples": int(n),
        "rate_hz": float(rec.rate),
        "samples_per_packet": int(rec.samples_per_packet),
        "sensors": "PAPER_PLATFORM (ST L3GD20 + ST LSM303DLHC), seeded",
        "madgwick_beta": float(beta),
        "ekf": "EKF() defaults",
        "single_frame": "triad",
        "filter_init": "TRIAD of the first received sample, during rest",
        "gap_output": settings_used.gap_output,
        "rho": settings_used.rho,
        "tau": settings_used.tau,
        "threshold_deg": float(threshold_deg),
        "strategies": [s.strategy for s in specs if s.strategy and not s.lossless],
    }
