"""The recovery loop for the VQF backend: vqf's C++ ``updateBatch`` between gaps, Python at each gap.

The compiled recovery loop (:mod:`.kernel`) cannot call VQF, so this loop
cuts the samples into runs of usable (received, finite gyro, valid dt)
samples, hands each run to ``updateBatch`` in one call and does the
strategy's work in Python at the first sample after each gap. Strategies,
with the same meaning as in :mod:`.strategy`:

* ``hold`` — the gap is skipped; VQF goes on from its last state.
* ``interp`` — the λ lost gyro samples are rebuilt by linear interpolation
  between the samples around the gap and fed to VQF (at its sample time
  ``ts``) before the received one; acc and mag with ``interp_accmag``,
  otherwise ``[0, 0, 0]``, which VQF skips: gyro-only steps.
* ``dt-stretch`` — the first received rate, bias-corrected with VQF's
  estimate, is held over the gap's time T: ``gyrQuat ← gyrQuat ⊗ exp((ω − b)·T)``
  (:meth:`~wsnmocap.filters.vqf.VQFFilter.rotate_sensor`), then the normal step.
* ``bridge`` / ``bridge+fill`` (wire format v2) — :func:`~wsnmocap.hybrid.bridged.run_bridged`
  sets the orientation to the pre-gap estimate times the node's increment;
  VQF takes a set orientation into ``gyrQuat`` alone, so this is exactly
  ``gyrQuat ← gyrQuat ⊗ increment``. This loop runs them as ``hold``.
* ``slerp`` / ``slerp-output`` — after VQF's step on the first received
  sample, ``q_f = SLERP(q_s, q_d, μ_λ)``; ``slerp`` re-seeds VQF with it
  (through ``gyrQuat``), ``slerp-output`` changes that output only.

Bias, rest detection and magnetic-disturbance state carry over every gap
untouched. A gap whose rotation was given from outside (the orientation set
while the gap is open: the v2 bridge) also gets its velocity change: the
received samples of ``gap_velocity_window`` seconds on each side estimate it
(:func:`missed_velocity`) and, once the window after the gap has been fused
(or the next gap comes first), VQF's accelerometer low-pass is given it
(:meth:`~wsnmocap.filters.vqf.VQFFilter.give_missed_velocity`).
Everything remembered between calls lives in :class:`VQFCarry`,
so a recording in one call and packet by packet give identical results.
Quaternions: Hamilton, scalar first, sensor→ENU.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .. import quaternion as qt
from ..quaternion import from_rotvec_s, slerp_s
from ..estimators import estimate
from ..filters import layout
from ..filters.vqf import TS_RTOL, VQFFilter, finite_rows, usable_runs, vqf_inputs
from .strategy import BRIDGE, DT_STRETCH, FILL, INTERP, SLERP_OUTPUT, SLERP_STATE, RecoverySettings

#: Strategy parts the VQF backend implements. ``bridge`` / ``bridge+fill`` act outside this loop
#: (:mod:`.bridged` sets the orientation, which VQF takes into ``gyrQuat``); here they are ``hold``.
VQF_FLAGS = SLERP_STATE | SLERP_OUTPUT | INTERP | DT_STRETCH | BRIDGE | FILL


@dataclass
class VQFCarry:
    """What the loop remembers between calls: the last received sample and the open gap."""

    have: bool = False
    gyr: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    acc: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    mag: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    last_q: np.ndarray = field(default_factory=lambda: np.full(4, np.nan))
    lam: int = 0
    gap_t: float = 0.0
    gap_q: np.ndarray = field(default_factory=lambda: np.full(4, np.nan))
    #: The last received run's fused pieces ``(6D orientations, acc rows)``, just enough to cover the
    #: velocity window: views inside a call (cheap at every gap), joined into one own copy at its end.
    tail: list = field(default_factory=list)
    #: A given gap waiting for the samples after it.
    velocity: _GapVelocity | None = None


def missed_velocity(before, after, dt: float) -> np.ndarray:
    """The velocity change (m/s, horizontal, 6D earth frame) over a gap, from the specific force on each side.

    ``before`` / ``after`` (K, 3) m/s², the received samples' specific force
    in VQF's 6D earth frame (z up) right before and right after the gap, in
    time order. Assumes the velocity averages to zero over each window
    (motion that goes and comes back, as every body segment's does): the
    velocity at each side of the gap is then the window's mean velocity
    relative to its sample next to the gap, and the change is their
    difference. The vertical part only scales the filtered vector, so it is
    left at zero, which also keeps gravity's magnitude out of it.
    """
    k0, k1 = len(before), len(after)
    v0 = (np.arange(1, k0 + 1)[:, None] * before[:, :2]).sum(axis=0) * (dt / k0)
    v1 = -(np.arange(k1, 0, -1)[:, None] * after[:, :2]).sum(axis=0) * (dt / k1)
    return np.array([v1[0] - v0[0], v1[1] - v0[1], 0.0])


@dataclass
class _Out:
    q: np.ndarray
    in_gap: np.ndarray
    lam: np.ndarray
    mu: np.ndarray


def run_vqf_recovery(f: VQFFilter, flags: int, s: RecoverySettings, single_frame: str, carry: VQFCarry,
                     g, a, m, d, rec) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Run VQF filter ``f`` with recovery ``flags`` over N samples; returns (q ENU, in_gap, lam, mu) as the kernel does."""
    n = g.shape[0]
    usable = usable_checked(f, rec, g, d)
    a0, m0 = vqf_inputs(a, m if f.use_mag else None)
    # Every row is written below (gaps by _gap or _hold_rows, received runs by _received): no NaN fill needed.
    out = _Out(np.empty((n, 4)), ~usable, np.zeros(n, dtype=np.int64), np.where(usable, 1.0, np.nan))
    runs = usable_runs(usable)
    q_single = None
    if runs and flags & (SLERP_STATE | SLERP_OUTPUT):
        # Only a run's first sample can follow a gap: one vectorised estimate for all of them, and
        # which of them are valid as Python bools (a NumPy test per gap costs more than the blend).
        q_single = estimate(a[[r[0] for r in runs]], m[[r[0] for r in runs]], method=single_frame)
        q_single = (q_single, np.isfinite(q_single[:, 0]).tolist())
    timed = s.gap_output == "predict" or bool(flags & DT_STRETCH)
    # Held outputs need no work per gap: written at once after the loop from what each gap held.
    gap = _gap if timed else _count_gap
    lead_q = _held_at_start(f, carry)
    w = f.gap_velocity_samples
    rows = (g, a, m, a0, m0)
    pos = 0
    for i, (start, end) in enumerate(runs):
        gap(f, s, carry, d, pos, start, out, timed)
        _received(f, flags, s, carry, rows, start, end, out, None if q_single is None else (q_single[0][i], q_single[1][i]), w)
        pos = end
    gap(f, s, carry, d, pos, n, out, timed)
    if not timed:
        _hold_rows(out, runs, n, lead_q)
    # Inside the call the carry holds views (rows are never rewritten); own copies outlive it.
    carry.gyr, carry.acc, carry.mag = carry.gyr.copy(), carry.acc.copy(), carry.mag.copy()
    carry.last_q, carry.gap_q = carry.last_q.copy(), carry.gap_q.copy()
    if carry.tail:
        q6, acc = _joined(carry.tail, f.gap_velocity_samples)
        carry.tail = [(q6.copy(), acc.copy())]
    return out.q, out.in_gap, out.lam, out.mu


def usable_checked(f: VQFFilter, rec, g, d) -> np.ndarray:
    """(N,) bool: the samples VQF fuses (received, finite gyro, dt in (0, MAX_DT]), their dt checked by ``f.check_dt``.

    When every dt lies in (0, MAX_DT] and within VQF's tolerance of its sample
    time (the usual case: one rate), min and max say so for every row, which
    spares the row-wise tests; anything else takes them (and ``check_dt``'s error).
    """
    if d.size:
        lo, hi = float(d.min()), float(d.max())  # NaN in d: both NaN, every test below False
        if lo > 0.0 and hi <= layout.MAX_DT:
            usable = rec & finite_rows(g)
            first = int(usable.argmax())
            if usable[first]:
                f.check_dt(d[first:first + 1])  # creates VQF at this dt if ts is not known yet
                tol = TS_RTOL * f.ts
                if abs(lo - f.ts) <= tol and abs(hi - f.ts) <= tol:
                    return usable
                f.check_dt(d[usable])
            return usable
    usable = rec & finite_rows(g) & (d > 0) & (d <= layout.MAX_DT)
    f.check_dt(d[usable])
    return usable


def _held_at_start(f: VQFFilter, carry: VQFCarry) -> np.ndarray:
    """What lost samples before this call's first usable one hold (as :func:`_gap` would give them)."""
    if not f.initialized:
        return np.full(4, np.nan)
    if carry.lam:
        return carry.gap_q
    return carry.last_q if carry.have else f._q_enu()


def _count_gap(f: VQFFilter, s: RecoverySettings, carry: VQFCarry, d, i0: int, i1: int, out: _Out, timed: bool) -> None:
    """:func:`_gap`'s bookkeeping for held outputs; the rows themselves are written by :func:`_hold_rows`."""
    if i1 <= i0 or not f.initialized:
        return
    if carry.velocity is not None:
        _give_velocity(f, carry)
    if carry.lam == 0:
        carry.gap_q = carry.last_q if carry.have else f._q_enu()
    carry.lam += i1 - i0


def _hold_rows(out: _Out, runs, n: int, lead_q) -> None:
    """Every lost row holds the output of the last usable row before it (``lead_q`` before the first)."""
    if not runs:
        out.q[:] = lead_q
        return
    starts = np.array([r[0] for r in runs])
    ends = np.array([r[1] for r in runs])
    out.q[:starts[0]] = lead_q
    # Gap k runs from ends[k] to starts[k + 1] (or n) and holds row ends[k] − 1.
    lens = np.append(starts[1:], n) - ends
    rows = np.repeat(ends - (lens.cumsum() - lens), lens) + np.arange(int(lens.sum()))
    out.q[rows] = np.repeat(out.q[ends - 1], lens, axis=0)


def _gap(f: VQFFilter, s: RecoverySettings, carry: VQFCarry, d, i0: int, i1: int, out: _Out, timed: bool) -> None:
    """Outputs at lost samples ``i0:i1``: the last emitted orientation, or it turned by the last rate (``predict``)."""
    if i1 <= i0:
        return
    out.mu[i0:i1] = np.nan
    if not f.initialized:
        out.q[i0:i1] = np.nan
        return
    _count_gap(f, s, carry, d, i0, i1, out, timed)
    if not timed:
        out.q[i0:i1] = carry.gap_q
        return
    h = d[i0:i1]
    h = np.where(np.isfinite(h) & (h > 0), h, 0.0)
    # Sequential sums from the gap's start, so a gap split over calls gives the same times.
    times = np.cumsum(np.concatenate(([carry.gap_t], h)))[1:]
    carry.gap_t = float(times[-1])
    if s.gap_output == "predict" and carry.have:
        out.q[i0:i1] = qt.multiply(carry.gap_q, qt.from_rotvec(times[:, None] * carry.gyr))
    else:
        out.q[i0:i1] = carry.gap_q


def _received(f: VQFFilter, flags: int, s: RecoverySettings, carry: VQFCarry, rows, start: int, end: int,
              out: _Out, q_s, w: int) -> None:
    """Fuse the run ``start:end`` of usable samples, doing the strategy's work at its first sample after a gap.

    ``q_s``: the single-frame estimate at ``start`` and whether it is valid (None without a blend);
    ``w``: ``f.gap_velocity_samples``.
    """
    g, a, m, a0, m0 = rows
    lam = carry.lam if f.initialized else 0
    mu = s.rho / (lam / s.tau + s.rho) if lam else 1.0
    fresh = bool(lam) or not carry.have or start > 0  # the run does not continue the previous call's last one
    if w and lam and carry.have and f.orientation_given and carry.tail:
        q6, acc = _joined(carry.tail, w)
        carry.velocity = _GapVelocity(qt.rotate(q6, acc), lam)
    blended = False
    if lam and carry.have:
        if flags & INTERP:
            _feed_interp(f, s, carry, g[start], a[start], m[start], lam)
        elif flags & DT_STRETCH:
            dw = (g[start] - f._bias()) * carry.gap_t
            f.rotate_sensor(np.array(from_rotvec_s(dw[0], dw[1], dw[2])))
    first = start
    if lam and q_s is not None:
        qd = f.fuse_one(g[start], a0[start], None if m0 is None else m0[start])
        # A blended (re-seeded) sample: not in the velocity windows, which start after it.
        if q_s[1]:
            blended = True
            # q_f = SLERP(q_s, q_d, μ), the compiled loop's own SLERP.
            qf = out.q[start]
            slerp_s(q_s[0], qd, mu, qf)
            if flags & SLERP_STATE:
                f._set_q_enu(qf)
        else:
            out.q[start] = qd
        first = start + 1
    if end > first:
        if not w:
            out.q[first:end] = f.fuse(g[first:end], a0[first:end], None if m0 is None else m0[first:end])
        elif fresh and carry.velocity is None:
            # The usual run (no gap waiting for its velocity): one batch, and it is the window before the next gap.
            out.q[first:end], q6 = f.fuse_6d(g[first:end], a0[first:end], None if m0 is None else m0[first:end])
            carry.tail = [(q6, a0[first:end])]
        else:
            _fuse_windowed(f, carry, rows, first, end, out, w, fresh)
    out.lam[start] = lam
    if blended:
        out.mu[start] = mu
    k = end - 1
    carry.gyr, carry.acc, carry.mag = g[k], a[k], m[k]
    carry.last_q = out.q[k]
    carry.have = True
    carry.lam = 0
    carry.gap_t = 0.0


@dataclass
class _GapVelocity:
    """A given gap waiting for the samples after it (:func:`missed_velocity`)."""

    before: np.ndarray  # (K, 3) specific force, 6D earth frame, before the gap
    lost: int
    q6: list = field(default_factory=list)
    acc: list = field(default_factory=list)
    count: int = 0


def _fuse_windowed(f: VQFFilter, carry: VQFCarry, rows, first: int, end: int, out: _Out, w: int, fresh: bool) -> None:
    """Fuse ``first:end`` booking the windows; a waiting gap is given its velocity after exactly ``w`` samples."""
    g, _, _, a0, m0 = rows
    while end > first:
        stop = end if carry.velocity is None else min(end, first + w - carry.velocity.count)
        out.q[first:stop], q6 = f.fuse_6d(g[first:stop], a0[first:stop], None if m0 is None else m0[first:stop])
        _after_fused(f, carry, q6, a0[first:stop], w, fresh)
        fresh = False
        first = stop


def _after_fused(f: VQFFilter, carry: VQFCarry, q6, acc, w: int, fresh: bool) -> None:
    """Book fused rows (their 6D orientations and acc): the window before the next gap, and a waiting gap's after it."""
    if fresh:
        carry.tail = []
    carry.tail.append((q6, acc))
    # Keep only the pieces the window needs (views: nothing is copied at a gap).
    while len(carry.tail) > 1 and sum(len(p[0]) for p in carry.tail[1:]) >= w:
        carry.tail.pop(0)
    v = carry.velocity
    if v is not None:
        v.q6.append(q6.copy())
        v.acc.append(acc.copy())
        v.count += len(q6)
        if v.count >= w:
            _give_velocity(f, carry)


def _joined(pieces, w: int) -> tuple[np.ndarray, np.ndarray]:
    """The last ``w`` rows of ``(6D orientations, acc)`` pieces, as two arrays."""
    if len(pieces) == 1:
        return pieces[0][0][-w:], pieces[0][1][-w:]
    return np.concatenate([p[0] for p in pieces])[-w:], np.concatenate([p[1] for p in pieces])[-w:]


def _give_velocity(f: VQFFilter, carry: VQFCarry) -> None:
    """Give VQF the waiting gap's velocity change, estimated from the samples fused since (all it will get)."""
    v, carry.velocity = carry.velocity, None
    if not v.count:
        return
    after = qt.rotate(np.concatenate(v.q6), np.concatenate(v.acc))
    f.give_missed_velocity(missed_velocity(v.before, after, f.ts), v.lost, v.count)


def _feed_interp(f: VQFFilter, s: RecoverySettings, carry: VQFCarry, g1, a1, m1, lam: int) -> None:
    """Feed VQF the λ gap samples rebuilt by linear interpolation (gyro; acc and mag with ``interp_accmag``)."""
    frac = (np.arange(1, lam + 1) / (lam + 1.0))[:, None]
    gi = np.ascontiguousarray((1.0 - frac) * carry.gyr + frac * g1)
    if s.interp_accmag:
        ai, mi = vqf_inputs((1.0 - frac) * carry.acc + frac * a1, (1.0 - frac) * carry.mag + frac * m1)
    else:
        ai, mi = np.zeros((lam, 3)), np.zeros((lam, 3))
    f.fuse(gi, ai, mi if f.use_mag else None)


def reseed_with_truth(f: VQFFilter, g, a, m, d, rec, q_true, out) -> None:
    """``bound:true-reseed`` on VQF (the compiled bound loop cannot call it): ``out`` (N, 4) filled in place.

    At the first usable sample after each gap VQF is re-seeded with the true
    orientation ``q_true`` (scalar first, sensor→ENU; through ``gyrQuat``)
    instead of fusing that sample; a NaN truth row means its own step there.
    Lost samples hold the orientation.
    """
    usable = usable_checked(f, rec, g, d)
    a0, m0 = vqf_inputs(a, m if f.use_mag else None)
    pos = 0
    for start, end in usable_runs(usable):
        first = start
        if start > pos:
            out[pos:start] = f._q_enu()
            if np.isfinite(q_true[start, 0]):
                f._set_q_enu(qt.normalize(q_true[start]))
                out[start] = f._q_enu()
                first = start + 1
        if end > first:
            out[first:end] = f.fuse(g[first:end], a0[first:end], None if m0 is None else m0[first:end])
        pos = end
    out[pos:] = f._q_enu()
