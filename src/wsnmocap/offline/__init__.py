"""Offline gap filling for recorded sessions (both sides of every gap known).

* :mod:`.smoother` — :func:`smooth`: forward and backward passes of a fusion
  filter restarted at every gap end from the samples after it, combined,
  gaps filled by SO(3) Hermite interpolation;
* :mod:`.seeds` — :func:`seeded_pass`, :func:`window_seed`: the restarts;
* :mod:`.magnet` — :func:`without_carried_magnet`: a magnet carried with the
  sensor, learned before and after each sample, taken off the magnetometer;
* :mod:`.hermite` — :func:`hermite_fill`, cubic Hermite interpolation on SO(3)
  with the angular rates at both ends.

``wsnmocap eval --offline`` scores :func:`smooth` beside the causal
strategies, with ``bound:true-fill`` (the same fill between the true
orientations at the gap ends) as its reference; ``reevaluate(...,
offline=True)`` applies it to a recording.

Quaternions: Hamilton, scalar first ``[w, x, y, z]``, sensor→earth (ENU).
"""

from .hermite import hermite_fill, inverse_right_jacobian
from .magnet import carried_field, without_carried_magnet
from .reverse import reverse_inputs
from .seeds import seeded_pass, usable_runs, window_seed
from .smoother import OfflineResult, OfflineSettings, fill_gaps, smooth

__all__ = [
    "OfflineResult",
    "OfflineSettings",
    "carried_field",
    "fill_gaps",
    "hermite_fill",
    "inverse_right_jacobian",
    "reverse_inputs",
    "seeded_pass",
    "smooth",
    "usable_runs",
    "window_seed",
    "without_carried_magnet",
]
