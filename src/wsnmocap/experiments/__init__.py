"""Reproducible experiments of the paper (De Vito et al.) on simulated data.

* :func:`run_arm_extension` — Section IV: humerus + forearm nodes, 90° arm
  extension, humerus loses 4 packets after sample 80; every method on the
  same data, elbow-angle errors and smoothness per method;
* :func:`run_linear_pitch` — Section II: linear pitch sweep with a loss after
  40 s, single-frame vs data-fusion pitch errors;
* :func:`write_report` — figures (PNG), ``report.md``, ``table.csv``,
  ``results.json`` in one folder.

Quaternions are Hamilton, scalar first ``[w, x, y, z]``, sensor→ENU.
"""

from .arm_extension import (
    DEFAULT_PROFILE,
    DEFAULT_STRATEGIES,
    ERROR_THRESHOLD_DEG,
    MADGWICK_BETA,
    PAPER,
    REFERENCE,
    REST_AFTER,
    REST_BEFORE,
    SINGLE_FRAME,
    ExperimentResult,
    MethodRun,
    MethodSpec,
    check_profile,
    hold_last,
    method_specs,
    run_arm_extension,
    run_method,
)
from .linear_pitch import SECTION2_METHODS, SECTION2_PROFILE, LinearPitchResult, run_linear_pitch
from .report import write_report

__all__ = [
    "DEFAULT_PROFILE",
    "DEFAULT_STRATEGIES",
    "ERROR_THRESHOLD_DEG",
    "MADGWICK_BETA",
    "PAPER",
    "REFERENCE",
    "REST_AFTER",
    "REST_BEFORE",
    "SINGLE_FRAME",
    "SECTION2_METHODS",
    "SECTION2_PROFILE",
    "ExperimentResult",
    "LinearPitchResult",
    "MethodRun",
    "MethodSpec",
    "check_profile",
    "hold_last",
    "method_specs",
    "run_arm_extension",
    "run_linear_pitch",
    "run_method",
    "write_report",
]
