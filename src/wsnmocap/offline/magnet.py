"""A magnet carried with the sensor, taken off the magnetometer samples of a recording before it is smoothed.

A magnet fixed to the sensor adds a constant field ``b`` (µT, sensor frame) to
every magnetometer sample, and the heading the filter and the restarts take
from the magnetometer turns with it. :func:`wsnmocap.hybrid.hard_iron.iron_track`
learns ``b`` from gyro and mag as the causal ``window`` strategy does, from the
samples up to each sample; offline the samples after it are known too, so it
also runs on the time-reversed recording. A magnet put on or taken off is a
step in ``b`` that the forward estimate learns only after it and the backward
one only before it, so the two are not added: each sample takes whichever of
its own reading, its reading without the forward estimate and its reading
without the backward one has ``|mag|`` nearest the earth's field. That field's
strength is the median of ``|mag − b|`` over both estimates and all samples:
where no magnet is carried ``b`` is about 0 and it is ``|mag|``; where one is,
``|mag|`` swings with the orientation and ``|mag − b|`` does not, once ``b`` is
learned (by one of the two estimates at every sample). Only a real gain
counts: a sample is changed when that brings ``|mag|`` nearer by more than the
noise of ``|mag|`` (the median over the samples of the smallest of the three
deviations), so a recording without a magnet, where ``b`` is a few tenths of
a µT of noise, keeps its samples. A carried magnet can leave ``|mag|`` near the
earth's field at some orientations; those samples keep it.
"""

from __future__ import annotations

import numpy as np

from ..hybrid.hard_iron import iron_track
from .reverse import reverse_inputs

__all__ = ["carried_field", "without_carried_magnet"]


def carried_field(gyr, mag, dt, usable, tau: float, prior: float):
    """The carried field (µT, sensor frame) learned before and after each usable sample: ``(forward, backward)``, (N, 3) each.

    NaN where a sample is unusable (and, for the backward estimate, where the
    reversed step would span an unusable sample). ``gyr`` rad/s, ``mag`` µT
    (N, 3), ``dt`` s (N,), ``usable`` (N,) bool; ``tau``, ``prior`` s.
    """
    n = len(gyr)
    fwd = np.empty((n, 3))
    iron_track(gyr, mag, dt, usable, tau, prior, fwd)
    g_r, _, m_r, d_r, u_r = reverse_inputs(gyr, np.zeros_like(gyr), mag, dt, usable)
    bwd = np.empty((n, 3))
    iron_track(g_r, m_r, d_r, u_r, tau, prior, bwd)
    return fwd, bwd[::-1]


def without_carried_magnet(gyr, mag, dt, usable, tau: float, prior: float):
    """``(mag, changed)``: the samples with the carried magnet's field taken off where that helps (module docstring).

    ``changed`` (N,) bool marks the samples that were changed; rows with a
    non-finite reading are left as they are.
    """
    mag = np.asarray(mag, dtype=np.float64)
    out = mag.copy()
    changed = np.zeros(len(mag), dtype=bool)
    norm = np.linalg.norm(mag, axis=1)
    ok = usable & np.isfinite(norm)
    cands = [mag - b for b in carried_field(gyr, mag, dt, usable, tau, prior)]
    norms = [np.linalg.norm(c, axis=1) for c in cands]
    pooled = np.concatenate([v[ok & np.isfinite(v)] for v in norms])
    if pooled.size == 0:
        return out, changed
    m_ref = float(np.median(pooled))
    dev = np.abs(norm - m_ref)
    devs = [np.abs(v - m_ref) for v in norms]
    # The noise of |mag|: how far the best of the three readings typically is (a magnet would inflate |mag|'s own).
    noise = float(np.median(np.fmin(dev, np.fmin(*devs))[ok]))
    best = np.where(ok, dev - noise, -np.inf)
    for cand, d in zip(cands, devs):
        take = ok & np.isfinite(d) & (d < best)
        out[take] = cand[take]
        best[take] = d[take]
        changed |= take
    return out, changed
