"""Orientation-error metrics, gap-aware recovery metrics and smoothness.

Conventions
-----------
* Quaternions are Hamilton, scalar first ``[w, x, y, z]``, and rotate
  sensor-frame vectors into the earth frame (ENU): ``v_e = q ⊗ v_s ⊗ q*``.
* Per-sample error arrays are **radians**. Scalar summaries whose name ends in
  ``_deg`` are degrees, ``_s`` seconds, ``_deg_s`` degree·seconds. :func:`rmse`
  keeps the unit of its input; :func:`rmse_deg` takes radians, returns degrees.
* NaN marks "unknown" (e.g. the optical ground truth lost the body): NaN rows
  in either input give NaN errors, and every reduction skips NaN samples.

Error definitions (those of the BROAD benchmark)
------------------------------------------------
``q_e = q_est ⊗ q_ref⁻¹`` is the error rotation expressed in the earth frame.

* total error ``2·acos(|w_e|)``, computed as ``2·atan2(|(x_e, y_e, z_e)|, |w_e|)``;
* heading error ``2·atan(|z_e / w_e|)``, computed as ``2·atan2(|z_e|, |w_e|)``;
* inclination error ``2·acos(sqrt(w_e² + z_e²))``, computed as
  ``2·atan2(sqrt(x_e² + y_e²), sqrt(w_e² + z_e²))``.

The atan2 forms are exact for unit quaternions and keep full precision for
small errors, where ``acos`` near 1 loses half the digits. Writing ``q_e`` as
a rotation about the vertical by ``h`` followed (on the right) by a rotation
about a horizontal axis by ``i`` gives ``cos(total/2) = cos(h/2)·cos(i/2)``,
hence ``max(h, i) <= total <= h + i``. Heading is undefined where
``w_e = z_e = 0`` (inclination error π, upside down); there it is whatever
the rounding of ``atan2(|z_e|, |w_e|)`` gives, still in ``[0, π]``.

Loss events
-----------
A loss event is anything with integer attributes ``start`` (first lost sample),
``length`` (λ, samples) and ``end`` (first received sample after the gap; also
read from ``next_received``; ``None`` means ``start + length``), or a tuple
``(start, length, end)`` / ``(start, length)`` (then ``end = start + length``).
:class:`LossEvent` is a minimal such type. Samples ``start <= k < end`` are
inside the gap. The post-gap window of an event starts at ``end`` and
lasts ``window`` seconds, cut short at the next event's ``start`` and at the end
of the recording, so that error from a following gap is never charged to the
previous one.
"""

from .errors import OrientationError, orientation_error, rmse, rmse_deg, to_deg
from .gaps import (
    EventRecovery,
    LossEvent,
    as_loss_events,
    event_recovery,
    gap_mask,
    gap_rmse,
    loss_events_from_mask,
    post_gap_mask,
    post_gap_rmse,
)
from .smoothness import angular_jerk, angular_velocity, jerk_ratio, rms_jerk
from .summary import METRIC_HEADERS, RunSummary, summaries_table, summaries_to_rich_table, summarize

__all__ = [
    "OrientationError",
    "orientation_error",
    "rmse",
    "rmse_deg",
    "to_deg",
    "LossEvent",
    "as_loss_events",
    "loss_events_from_mask",
    "gap_mask",
    "post_gap_mask",
    "gap_rmse",
    "post_gap_rmse",
    "EventRecovery",
    "event_recovery",
    "angular_velocity",
    "angular_jerk",
    "rms_jerk",
    "jerk_ratio",
    "METRIC_HEADERS",
    "RunSummary",
    "summarize",
    "summaries_table",
    "summaries_to_rich_table",
]
