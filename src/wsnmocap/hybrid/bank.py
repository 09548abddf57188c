"""Many loss-tolerant estimators stepped by one compiled call per batch of packets (the receiver's path).

:meth:`LossTolerantEstimator.push_packet` costs about 20 µs per packet, nearly all of it Python and
numpy around a kernel call of about 1 µs. :class:`EstimatorBank` keeps the state of many estimators
as rows of 2-D arrays (filter state, filter parameters, settings vector, carry, window carry, window
parameters) and runs a whole batch of packets, from any nodes in any order, in one compiled loop
that calls the same recovery loop (:func:`~wsnmocap.hybrid.kernel._recovery_rows`) per packet on those rows.

The estimators keep working alone: their arrays become *views* of the bank's rows (adoption), so
``push_packet``, ``run``, ``reset`` and the filter's ``state``/``q`` setters write the same memory
the bank reads, and the two paths can be interleaved freely with bit-identical results. Building a
new bank over an estimator adopts it again (the values are copied over); the old bank then refuses
that row.

What takes the compiled path (:meth:`EstimatorBank.bankable`): an initialised Madgwick, Mahony or
EKF filter in any frame (ENU, NED, NWU: the output rotation is done as ``frames.convert`` does it),
with any strategy of the compiled loop (``hold``, ``slerp``, ``slerp-output``, ``dt-stretch``,
``interp``, ``adaptive-gain``, ``ekf``, ``gated``, ``window`` and their combinations) and TRIAD as
the single-frame estimator whenever the strategy blends with one. Not bankable: the VQF backend
(its own Python loop, :mod:`.vqf_loop`), the wire-v2 strategies ``bridge`` / ``bridge+fill`` (the
receiver's v2 path, :mod:`.bridged`), other single-frame estimators with a blending strategy, and a
filter not started yet (the first packet seeds it through ``push_packet``).

Quaternions are Hamilton, scalar first ``[w, x, y, z]``, sensor→earth frame (the filter's ``frame``).
"""

from __future__ import annotations

import weakref
from typing import NamedTuple, Sequence

import numpy as np
from numba import njit

from .. import frames
from ..filters import layout
from ..filters.ekf import EKF
from ..filters.madgwick import Madgwick
from ..filters.mahony import Mahony
from .carry import CARRY_SIZE
from .estimator import _NO_ROWS, LossTolerantEstimator
from .kernel import _recovery_rows
from .strategy import BRIDGE, FILL, GATED, SETTINGS_SIZE, SLERP_OUTPUT, SLERP_STATE, WINDOW
from .window import W_SIZE, WP_SIZE

__all__ = ["BankResult", "EstimatorBank", "NotBankableError"]

# Which bank (weakly) and row hold each adopted estimator's arrays: a newer bank takes the row from an older one.
_ADOPTED: "weakref.WeakKeyDictionary[LossTolerantEstimator, tuple]" = weakref.WeakKeyDictionary()


def filter_replaced(e: LossTolerantEstimator) -> None:
    """``e.filter`` was assigned (the estimator's setter calls this): the bank that holds ``e``'s row takes it off the
    compiled path unless the filter is the one it adopted (then the row is bankable again).

    Only the newest bank can hold the row (an older one was refused it at the newer adoption, for good), and only
    a row it adopted: so its ``_adopted[row]`` is exactly "the filter is still the adopted one", and the bank's batch
    checks need no walk over the estimators.
    """
    previous = _ADOPTED.get(e)
    bank = None if previous is None else previous[0]()
    if bank is not None:
        bank._adopted[previous[1]] = e.filter is bank._filters[previous[1]]


class NotBankableError(ValueError):
    """:meth:`EstimatorBank.push_packets` (or ``push_packets_into``) refused a row that cannot take the compiled
    path now; nothing ran.

    ``row`` is the bank row (:meth:`EstimatorBank.why_not_bankable` says why). A caller that asked
    :meth:`EstimatorBank.bankable_rows` first sees this only when the answer changed since (a ``filter``
    assigned between the two calls, from another thread): it can run the batch's packets through
    ``push_packet`` instead. (This covers the check-then-push window only: an estimator is not to be given a
    new filter while it runs in another thread, see ``LossTolerantEstimator.filter``.)
    """

    def __init__(self, message: str, row: int):
        super().__init__(message)
        self.row = row


# Filters whose step the compiled loop dispatches (dispatch.step_scalars); subclasses may override Python methods.
_FILTER_TYPES = (Madgwick, Mahony, EKF)


class BankResult(NamedTuple):
    """What :meth:`EstimatorBank.push_packets` returns; packet ``j``'s rows are ``start[j]:start[j + 1]``.

    q : (n, 4) float64
        Orientation, Hamilton, scalar first, sensor→the filter's frame (as ``RecoveryResult.q``).
    in_gap : (n,) bool; lam : (n,) int64; mu : (n,) float64
        As in :class:`~wsnmocap.hybrid.estimator.RecoveryResult`.
    start : (k + 1,) int64
        Row offsets: packet ``j`` owns ``lost_before[j] + P`` rows (its gap, then its samples).
    needs_reset : (k,) bool
        True where packet ``j`` left its filter with a non-finite orientation (the receiver's
        ``f.initialized and not np.all(np.isfinite(f.q))``).
    """

    q: np.ndarray
    in_gap: np.ndarray
    lam: np.ndarray
    mu: np.ndarray
    start: np.ndarray
    needs_reset: np.ndarray


def _not_bankable_kind(e) -> str | None:
    """Why estimator ``e`` can never take the compiled path, or None when it can once its filter is started."""
    if type(e) is not LossTolerantEstimator:
        return f"not a LossTolerantEstimator ({type(e).__name__})"
    if e._vqf_carry is not None:
        return "the VQF backend runs its own loop"
    if type(e.filter) not in _FILTER_TYPES:
        return f"filter {type(e.filter).__name__} is not one the compiled loop steps (Madgwick, Mahony, EKF)"
    if e.flags & (BRIDGE | FILL):
        return f"strategy {e.strategy!r} is a wire-v2 strategy (the receiver's v2 path)"
    if e.flags & (SLERP_STATE | SLERP_OUTPUT) and e.filter.use_mag and e.single_frame != "triad":
        return f"single_frame {e.single_frame!r}: the compiled loop computes TRIAD only"
    return None


class EstimatorBank:
    """Many LossTolerantEstimators stepped by one compiled call per batch of packets.

    ``estimators`` are adopted (module docstring): each bankable kind's arrays become views of
    row ``i`` of the bank's arrays, so ``estimators[i]`` keeps working alone, bit for bit. The
    kind, strategy, single-frame estimator and frame are read at adoption; ``settings`` may be
    replaced later (the estimator rebuilds its vectors in place); a ``filter`` assigned later takes the
    row off the compiled path (the estimator's setter tells the bank) until the adopted one is back.
    """

    def __init__(self, estimators: Sequence[LossTolerantEstimator]):
        ests = list(estimators)
        if len({id(e) for e in ests}) != len(ests):
            raise ValueError("estimators: the same estimator appears twice (each needs a row of its own)")
        n = len(ests)
        self.estimators = ests
        self.state = np.zeros((n, layout.STATE_SIZE))
        self.params = np.zeros((n, layout.PARAM_SIZE))
        self.settings_vectors = np.zeros((n, SETTINGS_SIZE))
        self.carry = np.zeros((n, CARRY_SIZE))
        self.wcarry = np.zeros((n, W_SIZE))
        self.wparams = np.zeros((n, WP_SIZE))
        self._started = np.zeros(n, dtype=np.bool_)  # the filters' started flags (views)
        # False: never bankable, adopted by a newer bank since, or its filter replaced (filter_replaced keeps it).
        self._adopted = np.zeros(n, dtype=np.bool_)
        self._kind = np.zeros(n, dtype=np.int64)
        self._flags = np.zeros(n, dtype=np.int64)  # as the loop takes them (window: | GATED)
        self._convert = np.zeros(n, dtype=np.bool_)
        self._rotation = np.zeros((n, 4))
        self._why_not = [_not_bankable_kind(e) for e in ests]
        self._filters = [None] * n
        self._scratch_rows = None
        # The loop's two work arrays per packet (what _recovery_loop allocates each call): a copy of the row's
        # parameters for adaptive-gain's boosted gain, and TRIAD's (1, 4) row. Kept, as the sample rows are.
        self._boosted = np.zeros(layout.PARAM_SIZE)
        self._q_row = np.zeros((1, 4))
        for i, e in enumerate(ests):
            if self._why_not[i] is None:
                self._adopt(i, e)

    def __len__(self) -> int:
        return len(self.estimators)

    def _adopt(self, i: int, e: LossTolerantEstimator) -> None:
        """Copy estimator ``e``'s arrays into row ``i`` and make them views of it."""
        f = e.filter
        previous = _ADOPTED.get(e)
        if previous is not None and previous[0]() is not None:
            bank, row = previous[0](), previous[1]
            bank._adopted[row] = False
            bank._why_not[row] = "a newer EstimatorBank adopted it"
        _ADOPTED[e] = (weakref.ref(self), i)
        for bank_rows, owner, name in ((self.state, f, "_state"), (self.params, f, "_params"),
                                       (self.settings_vectors, e, "_vector"), (self.carry, e, "_carry"),
                                       (self.wcarry, e, "_wcarry"), (self.wparams, e, "_wvector"),
                                       (self._started, f, "_started")):
            bank_rows[i] = getattr(owner, name)[0] if name == "_started" else getattr(owner, name)
            setattr(owner, name, bank_rows[i:i + 1] if name == "_started" else bank_rows[i])
        self._adopted[i] = True
        self._kind[i] = f.kind
        self._flags[i] = e.flags | GATED if e.flags & WINDOW else e.flags
        if f.frame != "ENU":
            self._convert[i] = True
            self._rotation[i] = frames.frame_rotation("ENU", f.frame)
        self._filters[i] = f

    def why_not_bankable(self, i: int) -> str | None:
        """Why row ``i`` cannot take the compiled path now (use ``estimators[i].push_packet``), or None if it can."""
        e = self.estimators[i]
        if self._why_not[i] is not None:
            return self._why_not[i]
        if e.filter is not self._filters[i]:
            return "its filter was replaced after the bank adopted it"
        if not e.filter.initialized:
            return "its filter is not started yet (the first usable sample seeds it through push_packet)"
        return None

    def bankable(self, i: int) -> bool:
        """True when estimator ``i`` can take the compiled path now (see the module docstring)."""
        return self.why_not_bankable(i) is None

    def bankable_rows(self, rows) -> np.ndarray:
        """:meth:`bankable` of many rows at once, as a (k,) bool array (no Python per row).

        From the bank's arrays: the row was adopted (a bankable kind, not taken by a newer bank, its filter
        still the one adopted: the estimator's ``filter`` setter tells the bank) and its filter is started.
        """
        r = _int_vector(rows, "rows")
        ok = np.empty(r.shape[0], dtype=np.bool_)
        # One compiled pass (range check, both flags) instead of five numpy calls: the receive path asks every batch.
        if not _bankable_into(r, self._adopted, self._started, ok):
            self._check_range(r)
        return ok

    def _check_range(self, rows: np.ndarray) -> None:
        if rows.size and (rows.min() < 0 or rows.max() >= len(self)):
            raise ValueError(f"rows must be bank rows in [0, {len(self)}), got {int(rows.min())}..{int(rows.max())}")

    def push_packets(self, rows, gyr, acc, mag, lost_before, dt, *, reset_non_finite: bool = False) -> BankResult:
        """Packets from many nodes in one compiled call; bit for bit ``estimators[rows[j]].push_packet`` for j in order.

        ``rows`` (k,) int: bank row per packet, in arrival order (a row may repeat);
        ``gyr`` rad/s, ``acc`` m/s², ``mag`` µT: (k, P, 3) float64, sensor frame, NaN allowed (such
        samples count as lost, as in ``push_packet``); ``lost_before`` (k,) int >= 0 lost samples
        before each packet; ``dt`` (k,) float > 0 sample period, s. Every row must be bankable
        (:class:`NotBankableError`, a ``ValueError``, naming the row otherwise; everything is checked before any
        state changes).
        The estimators' state afterwards is what the ``push_packet`` loop leaves.

        With ``reset_non_finite`` the bank also does what the receiver does after each packet: an
        estimator whose filter went non-finite (``needs_reset``) is reset right after that packet, and
        its later packets in the batch run through its ``push_packet`` (which re-seeds it).
        """
        rows, g, a, m, lb, d = self._checked(rows, gyr, acc, mag, lost_before, dt)
        return self._push(rows, g, a, m, lb, d, reset_non_finite, None, None)

    def push_packets_into(self, rows, gyr, acc, mag, dt, q, in_gap) -> BankResult:
        """:meth:`push_packets` of packets with no lost samples before them, ``reset_non_finite`` on, written into
        ``q (k·P, 4)`` and ``in_gap (k·P,)`` (the result's ``q`` and ``in_gap`` are these arrays).

        For arrays already of the kinds the compiled loop takes (the receiver's fast lane builds them): ``rows``
        C-contiguous int64; ``gyr``, ``acc``, ``mag`` C-contiguous float64 ``(k, P, 3)``; ``dt`` float64 ``(k,)``;
        ``q`` float64, ``in_gap`` bool. Shapes are checked (ValueError), kinds are not converted; the rows'
        checks are :meth:`push_packets`' own.
        """
        k = rows.shape[0]
        shape = gyr.shape
        if not (len(shape) == 3 and shape[0] == k and shape[2] == 3 and acc.shape == shape and mag.shape == shape
                and dt.shape == (k,) and q.shape == (k * shape[1], 4) and in_gap.shape == (k * shape[1],)):
            raise ValueError(f"push_packets_into: shapes do not fit rows ({k},): gyr {gyr.shape}, acc {acc.shape}, "
                             f"mag {mag.shape}, dt {dt.shape}, q {q.shape}, in_gap {in_gap.shape}")
        return self._push(rows, gyr, acc, mag, np.zeros(k, dtype=np.int64), dt, True, q, in_gap)

    def _push(self, rows, g, a, m, lb, d, reset_non_finite: bool, q, in_gap) -> BankResult:
        """:meth:`push_packets` on checked arrays; ``q``, ``in_gap``: output arrays of the batch's rows (None: new ones)."""
        k, p = g.shape[0], g.shape[1]
        start = np.empty(k + 1, dtype=np.int64)
        problem, j = _batch_problem(rows, self._adopted, self._started, lb, d, p, start)
        if problem:
            self._refuse(problem, j, rows, lb, d)
        n = int(start[-1])
        out = BankResult(np.empty((n, 4)) if q is None else q, np.empty(n, dtype=np.bool_) if in_gap is None else in_gap,
                         np.empty(n, dtype=np.int64), np.empty(n), start, np.zeros(k, dtype=np.bool_))
        deferred = np.zeros(k, dtype=np.bool_)
        _bank_loop(self._kind, self._flags, self.state, self.params, self.settings_vectors, self.carry, self.wcarry, self.wparams,
                   self._convert, self._rotation, rows, g, a, m, lb, d, start, *self._scratch(n), _NO_ROWS, out.q, out.in_gap,
                   out.lam, out.mu, out.needs_reset, deferred, reset_non_finite, np.zeros(len(self), dtype=np.bool_),
                   self._boosted, self._q_row)
        if reset_non_finite and np.count_nonzero(out.needs_reset):  # not any(): a C loop, no reduction machinery
            self._reset_and_rerun(rows, g, a, m, lb, d, out, deferred)
        return out

    def _reset_and_rerun(self, rows, g, a, m, lb, d, out: BankResult, deferred) -> None:
        """Reset the estimators that went non-finite; run their later packets of the batch one by one (in order)."""
        for j in np.flatnonzero(out.needs_reset | deferred).tolist():
            e = self.estimators[rows[j]]
            if deferred[j]:
                res = e.push_packet(g[j], a[j], m[j], dt=float(d[j]), lost_before=int(lb[j]))
                sl = slice(out.start[j], out.start[j + 1])
                out.q[sl], out.in_gap[sl], out.lam[sl], out.mu[sl] = res.q, res.in_gap, res.lam, res.mu
                f = e.filter
                out.needs_reset[j] = f.initialized and not np.all(np.isfinite(f.q))
            if out.needs_reset[j]:
                e.reset()

    def _scratch(self, n: int) -> tuple:
        """The loop's sample rows (g, a, m, dt, received) for ``n`` rows, kept between calls (grown when short)."""
        if self._scratch_rows is None or self._scratch_rows[3].shape[0] < n:
            n = max(n, 1024)
            self._scratch_rows = (np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 3)), np.empty(n), np.empty(n, dtype=np.bool_))
        return self._scratch_rows

    def _refuse(self, problem: int, j: int, rows, lb, d) -> None:
        """The ValueError for what :func:`_batch_problem` found at packet ``j``."""
        if problem == _ROW_RANGE:
            raise ValueError(f"rows must be bank rows in [0, {len(self)}), got {int(rows[j])} at packet {j}")
        if problem == _NEGATIVE_LOST:
            raise ValueError(f"lost_before must be >= 0 samples, got {int(lb[j])} at packet {j}")
        if problem == _BAD_DT:
            raise ValueError(f"dt must be finite and > 0 s, got {float(d[j])} at packet {j}")
        i = int(rows[j])
        raise NotBankableError(f"rows: row {i} is not bankable ({self.why_not_bankable(i)}); run it with estimators[{i}].push_packet", i)

    def _checked(self, rows, gyr, acc, mag, lost_before, dt):
        """The arguments of :meth:`push_packets` as arrays the compiled loop takes; ValueError naming a bad shape or type."""
        r = _int_vector(rows, "rows")
        k = r.shape[0]
        g = _packet_samples(gyr, "gyr", k, None)
        a = _packet_samples(acc, "acc", k, g.shape[1])
        m = _packet_samples(mag, "mag", k, g.shape[1])
        lb = _int_vector(lost_before, "lost_before", k)
        try:
            d = np.ascontiguousarray(dt, dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError(f"dt must be a (k,) array of sample periods (s), got {dt!r}") from None
        if d.shape != (k,):
            raise ValueError(f"dt must have shape ({k},) like rows, got {d.shape}")
        return r, g, a, m, lb, d


def _int_vector(x, name: str, k: int | None = None) -> np.ndarray:
    """C-contiguous int64 copy (or view) of a 1-D integer array; ValueError naming ``name`` otherwise."""
    if type(x) is np.ndarray and x.dtype == np.int64 and x.ndim == 1 and x.flags.c_contiguous and (k is None or x.shape[0] == k):
        return x
    arr = np.asarray(x)
    if arr.ndim != 1 or not (arr.dtype.kind in "iu" or arr.size == 0):
        raise ValueError(f"{name} must be a 1-D integer array, got {arr.dtype} with shape {arr.shape}")
    if k is not None and arr.shape[0] != k:
        raise ValueError(f"{name} must have shape ({k},) like rows, got {arr.shape}")
    return np.ascontiguousarray(arr, dtype=np.int64)


def _packet_samples(x, name: str, k: int, p: int | None) -> np.ndarray:
    """C-contiguous float64 (k, P, 3) samples; ValueError naming ``name`` for another shape."""
    try:
        arr = np.ascontiguousarray(x, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a numeric (k, P, 3) array") from None
    if arr.ndim != 3 or arr.shape[0] != k or arr.shape[2] != 3 or arr.shape[1] < 1 or (p is not None and arr.shape[1] != p):
        want = f"({k}, P, 3)" if p is None else f"({k}, {p}, 3)"
        raise ValueError(f"Expected `{name}` to have shape {want} with P >= 1, got {arr.shape}")
    return arr


# ----------------------------------------------------------------- the compiled loop
# What _batch_problem finds (0: nothing).
_ROW_RANGE, _NEGATIVE_LOST, _BAD_DT, _NOT_BANKABLE = 1, 2, 3, 4


@njit(cache=True, _nrt=False)
def _batch_problem(rows, adopted, started, lost_before, dt, p, start):
    """Check a batch before anything runs and fill ``start`` (row offsets); (problem, packet) or (0, -1).

    One compiled pass instead of a dozen numpy reductions: the fixed cost of a call is what
    small batches pay per packet.
    """
    start[0] = 0
    for j in range(rows.shape[0]):
        r = rows[j]
        if r < 0 or r >= adopted.shape[0]:
            return _ROW_RANGE, j
        if lost_before[j] < 0:
            return _NEGATIVE_LOST, j
        if not (np.isfinite(dt[j]) and dt[j] > 0.0):
            return _BAD_DT, j
        if not (adopted[r] and started[r]):
            return _NOT_BANKABLE, j
        start[j + 1] = start[j] + lost_before[j] + p
    return 0, -1


@njit(cache=True, _nrt=False)
def _bankable_into(rows, adopted, started, ok):
    """``ok[j] = adopted[rows[j]] and started[rows[j]]``; False (``ok`` incomplete) when a row is out of range."""
    for j in range(rows.shape[0]):
        r = rows[j]
        if r < 0 or r >= adopted.shape[0]:
            return False
        ok[j] = adopted[r] and started[r]
    return True


@njit(cache=True, _nrt=False)
def _stage_packet(j, lb, gyr, acc, mag, dt, s0, s1, g, a, m, d, rec, out_q, in_gap, lam, mu):
    """Rows ``s0:s1`` as ``push_packet`` builds them: ``lb`` lost (NaN) rows, then packet ``j``'s samples."""
    for i in range(s1 - s0):
        r = s0 + i
        lost = i < lb
        for c in range(3):
            g[r, c] = np.nan if lost else gyr[j, i - lb, c]
            a[r, c] = np.nan if lost else acc[j, i - lb, c]
            m[r, c] = np.nan if lost else mag[j, i - lb, c]
        for c in range(4):
            out_q[r, c] = np.nan
        d[r] = dt[j]
        rec[r] = not lost
        in_gap[r] = lost
        lam[r] = 0
        mu[r] = np.nan


@njit(cache=True, _nrt=False)
def _to_frame(rotation, r, out_q, s0, s1):
    """``frames.convert(q, "ENU", frame)`` on rows ``s0:s1`` in place: ``rotation[r] ⊗ q``, in ``qt.multiply``'s order."""
    pw, px, py, pz = rotation[r, 0], rotation[r, 1], rotation[r, 2], rotation[r, 3]
    for k in range(s0, s1):
        qw, qx, qy, qz = out_q[k, 0], out_q[k, 1], out_q[k, 2], out_q[k, 3]
        out_q[k, 0] = pw * qw - px * qx - py * qy - pz * qz
        out_q[k, 1] = pw * qx + px * qw + py * qz - pz * qy
        out_q[k, 2] = pw * qy - px * qz + py * qw + pz * qx
        out_q[k, 3] = pw * qz + px * qy - py * qx + pz * qw


@njit(cache=True, _nrt=False)
def _bank_loop(kind, flags, state, params, svec, carry, wcarry, wparams, convert, rotation, rows, gyr, acc, mag,
               lost_before, dt, start, g, a, m, d, rec, q_single, out_q, in_gap, lam, mu, needs_reset, deferred,
               defer_after_reset, stopped, boosted, q_row):
    """Packet ``j`` runs the recovery loop on bank row ``rows[j]``, as ``push_packet`` does on that estimator.

    ``g``, ``a``, ``m``, ``d``, ``rec`` are scratch for the whole batch, ``boosted`` (PARAM_SIZE,) and ``q_row``
    (1, 4) the recovery loop's work arrays, refilled per packet as :func:`~.kernel._recovery_loop` makes them
    (``boosted`` = the row's parameters; ``q_row`` is written before it is read): no allocation per packet.
    With ``defer_after_reset`` a row whose filter went non-finite is not run again in this batch:
    its later packets are marked ``deferred`` (the caller resets it and runs them one by one);
    ``stopped`` (one per bank row, False) marks those rows. No reference counting (``_nrt=False``):
    the row views and slices live only while the caller holds the arrays (kernel.py's reason).
    """
    for j in range(rows.shape[0]):
        r = rows[j]
        s0 = start[j]
        s1 = start[j + 1]
        _stage_packet(j, lost_before[j], gyr, acc, mag, dt, s0, s1, g, a, m, d, rec, out_q, in_gap, lam, mu)
        if stopped[r]:
            deferred[j] = True
            continue
        # Window rows carry WINDOW | GATED (run_window_recovery's flags); for the others the loop never
        # touches wcarry / wparams (run_recovery masks WINDOW out), so the row's own may be passed.
        for c in range(boosted.shape[0]):
            boosted[c] = params[r, c]
        _recovery_rows(kind[r], flags[r], state[r], params[r], svec[r], carry[r], wcarry[r], wparams[r],
                       g[s0:s1], a[s0:s1], m[s0:s1], d[s0:s1], rec[s0:s1], q_single,
                       out_q[s0:s1], in_gap[s0:s1], lam[s0:s1], mu[s0:s1], boosted, q_row)
        if convert[r]:
            _to_frame(rotation, r, out_q, s0, s1)
        if not (np.isfinite(state[r, 0]) and np.isfinite(state[r, 1]) and np.isfinite(state[r, 2])
                and np.isfinite(state[r, 3])):
            needs_reset[j] = True
            stopped[r] = defer_after_reset
