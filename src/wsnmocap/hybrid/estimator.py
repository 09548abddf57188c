"""The loss-tolerant estimator: a fusion filter, a single-frame estimator and a recovery strategy.

Orientations are Hamilton quaternions, scalar first ``[w, x, y, z]``,
rotating sensor vectors into the earth frame (ENU unless the filter was built
with another ``frame``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .. import frames
from ..estimators import METHODS, estimate
from ..filters import FusionFilter, layout, make_filter, time_steps
from ..arrays import as_bool_mask, as_rows
from ..filters.vqf import VQFFilter
from .carry import C_LASTQ, CARRY_SIZE
from .kernel import run_recovery, run_window_recovery
from .strategy import (
    ADAPTIVE_GAIN, COV_INFLATE, GATED, SETTINGS_SIZE, SLERP_OUTPUT, SLERP_STATE, WINDOW, RecoverySettings, parse_strategy,
    strategy_name,
)
from .window import W_SIZE, WP_SIZE
from .vqf_loop import VQF_FLAGS, VQFCarry, run_vqf_recovery


@dataclass(frozen=True)
class RecoveryResult:
    """Named per-sample arrays of a loss-tolerant run.

    q : (N, 4)
        Orientation, scalar first, sensor→frame; NaN before the filter could start.
    in_gap : (N,) bool
        True at lost (or unusable) samples; the output there is held or predicted.
    lam : (N,) int
        At the first received sample after a gap, the gap's length λ in samples; 0 elsewhere.
    mu : (N,) float
        The blend weight μ_λ applied at each received sample: 1 where nothing
        was blended (no gap, a strategy without SLERP, or no valid
        single-frame estimate at that sample); NaN in gaps.
    """

    q: np.ndarray
    in_gap: np.ndarray
    lam: np.ndarray
    mu: np.ndarray

    @staticmethod
    def concatenate(parts: list["RecoveryResult"]) -> "RecoveryResult":
        """Join the results of consecutive calls (streaming) into one."""
        return RecoveryResult(*(np.concatenate([getattr(p, f) for p in parts]) for f in ("q", "in_gap", "lam", "mu")))


# The kernel's q_single when it needs none or computes TRIAD itself (no rows: nothing to read or write).
_NO_ROWS = np.empty((0, 4))


def _is_rows3(x, n: int) -> bool:
    """True when ``x`` is a float64 ``(n, 3)`` ndarray, which ``as_rows`` would pass on with the same values.

    Strided views (the wire decoder's column slices) qualify: the fast path copies the rows anyway.
    """
    return type(x) is np.ndarray and x.dtype == np.float64 and x.shape == (n, 3)


class LossTolerantEstimator:
    """Orientation from one IMU node whose samples may be lost in bursts.

    Parameters
    ----------
    filter : FusionFilter or str
        The data-fusion filter (``"madgwick"``, ``"mahony"``, ``"ekf"``,
        ``"vqf"``, ``"basicvqf"`` or an instance); keyword settings go in
        ``filter_options``. VQF runs in its own gap-aware loop
        (:mod:`.vqf_loop`) with ``hold``, ``slerp``, ``slerp-output``,
        ``interp``, ``dt-stretch`` and their combinations.
    strategy : str
        Recovery strategy, see :mod:`wsnmocap.hybrid.strategy` (e.g. ``"slerp"``,
        ``"interp+slerp"``, ``"hold"``).
    single_frame : str
        Single-frame estimator for the blend (``"triad"`` as in the paper, or
        any of :data:`wsnmocap.estimators.METHODS`).
    settings : RecoverySettings
        ρ, τ, gap output, gain boost and decay, EKF gap rate.

    The same object serves batch use (:meth:`run` on a whole recording) and
    streaming use (:meth:`run` on consecutive chunks, or :meth:`push_packet`);
    both give identical results because all carried state lives in the object.
    """

    def __init__(
        self,
        filter: FusionFilter | str = "madgwick",
        strategy: str = "slerp",
        single_frame: str = "triad",
        settings: RecoverySettings | None = None,
        filter_options: dict | None = None,
    ):
        # Not through the setter: no bank can have adopted an estimator being built.
        f = make_filter(filter, **(filter_options or {})) if isinstance(filter, str) else filter
        if not isinstance(f, FusionFilter):
            raise ValueError(f"filter must be a FusionFilter or a filter name, got {filter!r}")
        self.flags = parse_strategy(strategy)
        self.strategy = strategy_name(self.flags)
        if str(single_frame).lower() not in METHODS:
            raise ValueError(f"unknown single_frame estimator {single_frame!r}; choose one of {', '.join(METHODS)}")
        self.single_frame = str(single_frame).lower()
        self._check_filter(f)
        self._filter = f
        self._vqf_carry = VQFCarry() if isinstance(f, VQFFilter) else None
        self._carry = np.zeros(CARRY_SIZE)
        self._wcarry = np.zeros(W_SIZE)
        # The settings as the kernels read them, refreshed in place when ``settings`` is replaced: these
        # (like the carries and the filter's state) may be rows of an EstimatorBank's arrays (.bank), so
        # they are only ever written in place.
        self._vector_of: RecoverySettings | None = None
        self._vector = np.zeros(SETTINGS_SIZE)
        self._wvector = np.zeros(WP_SIZE)
        self.settings = settings or RecoverySettings()
        # Last timestamp seen by run(t=...), so chunked runs get the batch's time steps.
        self._last_t: float | None = None

    @property
    def filter(self) -> FusionFilter:
        """The fusion filter; a new one may be assigned (the estimator then runs alone, see below).

        An assigned filter is checked as at construction (a :class:`~wsnmocap.filters.FusionFilter` that can run
        the strategy; ValueError otherwise, and nothing changes). A filter of the same backend continues the
        carried gap state; switching between the VQF backend and the compiled loop starts the new backend's
        carry afresh (no last sample, no open gap).

        An :class:`~.bank.EstimatorBank` that adopted this estimator holds the adopted filter's state as its
        row: assigning another filter takes the row off the bank's compiled path (and assigning the adopted
        one back puts it on again). The setter tells the bank, so the bank's batch check is an array test.

        Assign it from the thread that runs the estimator, or while nothing runs it: a run reads the filter
        and its backend's carry separately, so an assignment in the middle of a run in another thread is not
        supported (a bank's batch is: :class:`~.bank.NotBankableError`).
        """
        return self._filter

    @filter.setter
    def filter(self, value: FusionFilter) -> None:
        # Checked as in __init__, before anything changes: a refused filter leaves the estimator as it was.
        if not isinstance(value, FusionFilter):
            raise ValueError(f"filter must be a FusionFilter, got {value!r}")
        self._check_filter(value)
        vqf = isinstance(value, VQFFilter)
        if vqf != (self._vqf_carry is not None):
            # Another backend: what it carries between calls starts afresh (no last sample, no open gap), as in a
            # new estimator; the other backend's carry is stale (it did not see the samples since). The same
            # backend keeps its carry (the stream's gap goes on with the new filter).
            self._vqf_carry = VQFCarry() if vqf else None
            if not vqf:
                self._carry[:] = 0.0  # in place: they may be rows of a bank
                self._wcarry[:] = 0.0
        self._filter = value
        from .bank import filter_replaced  # here, not at the top: bank.py imports this module

        filter_replaced(self)

    def _check_filter(self, f: FusionFilter) -> None:
        """ValueError when filter ``f`` cannot run this estimator's strategy (at construction and on assignment)."""
        if isinstance(f, VQFFilter) and self.flags & ~VQF_FLAGS:
            raise ValueError(
                f"strategy {self.strategy!r} is not available on the VQF backend (adaptive-gain: VQF has no scalar gain; "
                "ekf: no attitude covariance; gated, window: they live in the compiled recovery loop, which cannot call VQF); "
                "use hold, slerp, slerp-output, interp, dt-stretch, a combination, or bridge / bridge+fill (wire v2)"
            )
        if self.flags & COV_INFLATE and f.kind != layout.EKF:
            raise ValueError(f"strategy {self.strategy!r} (covariance growth) needs the 'ekf' filter, not {type(f).__name__}")
        if self.flags & ADAPTIVE_GAIN and f.kind == layout.EKF:
            raise ValueError("strategy 'adaptive-gain' needs a filter with a gain (madgwick, mahony); the EKF's analogue is 'ekf'")
        if self.flags & (SLERP_STATE | SLERP_OUTPUT) and not f.use_mag:
            raise ValueError(
                f"strategy {self.strategy!r} blends with a single-frame estimate, which needs the magnetometer; "
                "build the filter with use_mag=True"
            )

    @property
    def settings(self) -> RecoverySettings:
        """The recovery settings (frozen); assigning new ones takes effect from the next sample."""
        return self._settings

    @settings.setter
    def settings(self, value: RecoverySettings) -> None:
        self._settings = value
        # Now, not at the next call: an EstimatorBank reads the vectors without asking the estimator.
        self._settings_vector()

    def reset(self) -> None:
        """Forget the filter state and every carried gap; the next valid sample re-initialises."""
        self.filter.reset()
        self._carry[:] = 0.0
        self._wcarry[:] = 0.0
        self._last_t = None
        if self._vqf_carry is not None:
            self._vqf_carry = VQFCarry()

    def run(self, gyr, acc, mag=None, *, dt=None, t=None, received=None) -> RecoveryResult:
        """Process N samples (a whole recording, or the next chunk of a stream).

        ``gyr`` rad/s, ``acc`` m/s², ``mag`` µT, all ``(N, 3)`` sensor frame;
        ``dt`` s (scalar or ``(N,)``) or timestamps ``t``; ``received`` (N,)
        bool, False for lost samples (their rows are ignored, may be NaN).
        """
        g = as_rows(gyr, "gyr")
        n = g.shape[0]
        a = as_rows(acc, "acc", n=n)
        m = np.full((n, 3), np.nan) if mag is None else as_rows(mag, "mag", n=n)
        d = time_steps(n, dt, t, self._last_t if t is not None else None)
        rec = np.ones(n, dtype=np.bool_) if received is None else as_bool_mask(received, "received", n)
        if t is not None and n:
            self._last_t = float(np.asarray(t)[-1])
        f = self.filter
        if self._vqf_carry is not None:
            s = self.settings
            return self._result(*run_vqf_recovery(f, self.flags, s, self.single_frame, self._vqf_carry, g, a, m, d, rec))
        # The kernel writes every row from ``start`` on; only the rows up to the seed are filled here.
        out_q = np.empty((n, 4))
        in_gap = np.empty(n, dtype=np.bool_)
        lam = np.empty(n, dtype=np.int64)
        mu = np.empty(n)
        start = 0
        if not f.initialized:
            k = self._seed(g, a, m, d, rec)
            out_q[:k] = np.nan
            in_gap[:k] = ~rec[:k]
            lam[:k] = 0
            mu[:k] = np.nan
            if k == n:
                return self._result(out_q, in_gap, lam, mu)
            out_q[k] = f._state[layout.Q]
            in_gap[k] = False
            lam[k] = 0
            mu[k] = 1.0
            start = k + 1
        sl = slice(start, n)
        self._recover(g[sl], a[sl], m[sl], d[sl], rec[sl], self._single_frame(a[sl], m[sl]), out_q[sl], in_gap[sl], lam[sl], mu[sl])
        return self._result(out_q, in_gap, lam, mu)

    def _seed(self, g, a, m, d, rec) -> int:
        """Start the filter on the first usable sample's single-frame estimate; its index, or N if none could."""
        f = self.filter
        for k in range(g.shape[0]):
            if rec[k] and np.all(np.isfinite(g[k])) and 0 < d[k] <= layout.MAX_DT and f._try_init(a[k], m[k]):
                self._carry[:] = 0.0
                self._wcarry[:] = 0.0
                self._remember(g[k], a[k], m[k])
                return k
        return g.shape[0]

    def _single_frame(self, a, m) -> np.ndarray:
        """The kernel's ``q_single``: single-frame estimates of every row, or no rows when none is needed or it is TRIAD.

        The kernel computes TRIAD itself at the few samples that close a gap (bit for bit
        ``estimate(..., "triad")``), instead of at every sample here.
        """
        if not (self.flags & (SLERP_STATE | SLERP_OUTPUT) and self.filter.use_mag) or self.single_frame == "triad":
            return _NO_ROWS
        return np.ascontiguousarray(estimate(a, m, method=self.single_frame))

    def _recover(self, g, a, m, d, rec, q_s, out_q, in_gap, lam, mu) -> None:
        """The compiled recovery loop (with the ``window`` step when the strategy has it) on prepared arrays."""
        f = self.filter
        s = self._settings_vector()
        if self.flags & WINDOW:
            # The window's prior is gated's learned gap uncertainty.
            run_window_recovery(f.kind, self.flags | GATED, f._state, f._params, s, self._carry,
                                self._wcarry, self._wvector, g, a, m, d, rec, q_s, out_q, in_gap, lam, mu)
        else:
            run_recovery(f.kind, self.flags, f._state, f._params, s, self._carry,
                         g, a, m, d, rec, q_s, out_q, in_gap, lam, mu)

    def push_packet(self, gyr, acc, mag=None, *, dt: float, lost_before: int = 0) -> RecoveryResult:
        """Streaming entry: one received packet, after ``lost_before`` lost samples.

        Returns the result for the ``lost_before`` gap samples (held or
        predicted outputs) followed by the packet's samples.
        """
        fast = self._push_fast(gyr, acc, mag, dt, lost_before)
        if fast is not None:
            return fast
        if isinstance(lost_before, bool) or int(lost_before) != lost_before or lost_before < 0:
            raise ValueError(f"lost_before must be an integer >= 0, got {lost_before!r}")
        g = as_rows(gyr, "gyr")
        a = as_rows(acc, "acc", n=g.shape[0])
        mm = np.full_like(g, np.nan) if mag is None else as_rows(mag, "mag", n=g.shape[0])
        k = int(lost_before)
        nan = np.full((k, 3), np.nan)
        rec = np.concatenate([np.zeros(k, dtype=bool), np.ones(g.shape[0], dtype=bool)])
        return self.run(np.vstack([nan, g]), np.vstack([nan, a]), np.vstack([nan, mm]), dt=dt, received=rec)

    def _push_fast(self, gyr, acc, mag, dt, lost_before) -> RecoveryResult | None:
        """:meth:`push_packet` of an initialised filter on arrays that need no conversion, else None.

        The receiver's case, once per packet: skips the generic validation, ``vstack`` and
        ``estimate`` dispatch but builds the same arrays and calls the same kernels in the same
        order as :meth:`run`, so the result is bit for bit the same. Anything unusual (filter not
        started, ``mag`` None, lists, other dtypes, non-float ``dt``, bad ``lost_before``) returns
        None and takes the generic path, which validates and raises as before.
        """
        f = self.filter
        if self._vqf_carry is not None or not f.initialized or type(lost_before) is not int or lost_before < 0 or type(dt) is not float:
            return None
        if not (math.isfinite(dt) and dt > 0.0) or type(gyr) is not np.ndarray:
            return None
        p = gyr.shape[0] if gyr.ndim == 2 else -1
        if p < 1 or not (_is_rows3(gyr, p) and _is_rows3(acc, p) and _is_rows3(mag, p)):
            return None
        k = lost_before
        n = k + p
        g = np.empty((n, 3))
        a = np.empty((n, 3))
        m = np.empty((n, 3))
        g[:k] = np.nan
        a[:k] = np.nan
        m[:k] = np.nan
        g[k:] = gyr
        a[k:] = acc
        m[k:] = mag
        rec = np.ones(n, dtype=np.bool_)
        rec[:k] = False
        q_s = self._single_frame(a, m)
        out_q = np.full((n, 4), np.nan)
        in_gap = ~rec
        lam = np.zeros(n, dtype=np.int64)
        mu = np.full(n, np.nan)
        self._recover(g, a, m, np.full(n, dt), rec, q_s, out_q, in_gap, lam, mu)
        return self._result(out_q, in_gap, lam, mu)

    def _settings_vector(self) -> np.ndarray:
        """``self.settings.as_vector()``, rebuilt only when ``settings`` was replaced (it is frozen).

        Rebuilt in place, with ``_wvector`` (``window_params()``), so a bank's view of them stays valid.
        """
        if self._vector_of is not self.settings:
            self._vector[:] = self.settings.as_vector()
            self._wvector[:] = self.settings.window_params()
            self._vector_of = self.settings
        return self._vector

    def _remember(self, g, a, m) -> None:
        self._carry[0:3] = g
        self._carry[3:6] = a
        self._carry[6:9] = m
        self._carry[9] = 1.0
        self._carry[C_LASTQ:C_LASTQ + 4] = self.filter._state[layout.Q]

    def _result(self, q, in_gap, lam, mu) -> RecoveryResult:
        if self.filter.frame != "ENU":
            q = frames.convert(q, "ENU", self.filter.frame)
        return RecoveryResult(q, in_gap, lam, mu)

    def __repr__(self) -> str:
        return f"LossTolerantEstimator({self.filter!r}, strategy={self.strategy!r}, single_frame={self.single_frame!r}, {self.settings})"
