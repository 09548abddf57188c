"""What every fusion filter shares: input checks, state access, per-sample and batch runs.

A filter object holds a read-only *settings* record (gains and noises, with
units) apart from its *state* (orientation, bias, covariance), which can be
read and set so another component, such as a loss-recovery strategy, can
re-seed it. Orientations are Hamilton quaternions, scalar first
``[w, x, y, z]``, rotating sensor-frame vectors into the earth frame given
by ``frame`` (ENU by default; the filter itself always works in ENU).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from .. import frames
from .. import quaternion as qt
from ..arrays import as_bool_mask, as_rows
from ..estimators import triad_into
from . import layout
from .dispatch import step_any


@dataclass(frozen=True)
class FilterResult:
    """Named arrays from a batch run.

    Attributes
    ----------
    q : (N, 4) float64
        Orientation after each sample, scalar first, sensor→``frame``; NaN rows
        before the filter could initialise.
    updated : (N,) bool
        True where the sample advanced the state; False where it was skipped
        (masked, NaN gyro, non-positive dt) or used only to initialise.
    bias : (3,) float64
        Gyro bias estimate at the end of the run, rad/s (zeros for filters
        without one).
    """

    q: np.ndarray
    updated: np.ndarray
    bias: np.ndarray


@dataclass(frozen=True)
class FilterState:
    """A copy of a filter's state: orientation (scalar first, sensor→ENU), bias (rad/s), covariance (rad²)."""

    q: np.ndarray
    bias: np.ndarray
    covariance: np.ndarray


def time_steps(n: int, dt=None, t=None, t_prev: float | None = None) -> np.ndarray:
    """Per-sample time steps (s) from a scalar/array ``dt`` or from timestamps ``t``.

    With timestamps, ``dt[k] = t[k] - t[k-1]``; the first sample takes
    ``t[0] - t_prev`` when the previous chunk's last timestamp is given (so a
    stream cut into chunks gets the same steps as one batch), else the first
    interval. Timestamps must be finite and strictly increasing (``ValueError``
    naming ``t``); give lost samples their nominal times, not NaN. Exactly one
    of ``dt`` and ``t`` must be given.
    """
    if (dt is None) == (t is None):
        raise ValueError("give exactly one of dt (s) and t (timestamps, s)")
    if t is not None:
        t = np.asarray(t, dtype=np.float64)
        if t.shape != (n,):
            raise ValueError(f"t must have shape ({n},), got {t.shape}")
        if not np.all(np.isfinite(t)):
            raise ValueError(f"t must be finite; row {int(np.flatnonzero(~np.isfinite(t))[0])} is {t[~np.isfinite(t)][0]}")
        full = t if t_prev is None else np.concatenate([[t_prev], t])
        steps = np.diff(full)
        if np.any(steps <= 0):
            raise ValueError("t must be strictly increasing (timestamps in s)")
        if t_prev is not None:
            return steps
        if n < 2:
            raise ValueError("timestamps t need at least two samples to give a time step; pass dt instead")
        return np.concatenate([steps[:1], steps])
    d = np.asarray(dt, dtype=np.float64)
    if d.ndim == 0:
        if not (np.isfinite(d) and d > 0):
            raise ValueError(f"dt must be a positive number of seconds, got {float(d)}")
        return np.full(n, float(d))
    if d.shape != (n,):
        raise ValueError(f"dt must be a scalar or have shape ({n},), got {d.shape}")
    return np.ascontiguousarray(d)


def single_frame_init(acc, mag, use_mag: bool) -> np.ndarray:
    """Initial orientation (scalar first, sensor→ENU) from one sample, NaN row if impossible.

    With the magnetometer: TRIAD. Without: the smallest rotation taking the
    measured specific force to up (heading 0).
    """
    acc = np.asarray(acc, dtype=np.float64).reshape(1, 3)
    if use_mag:
        q = np.empty((1, 4))
        # estimate(acc, mag, method="triad") bit for bit, without its validation (a tenth of a ms per run).
        triad_into(acc, np.asarray(mag, dtype=np.float64).reshape(1, 3), q)
        return q[0]
    a = acc[0]
    n = np.linalg.norm(a)
    if not (np.isfinite(n) and n > 0):
        return np.full(4, np.nan)
    a = a / n
    # Half-way quaternion between a and up gives the shortest arc; antiparallel → 180° about x.
    c = a[2]
    if c < -1.0 + 1e-12:
        return np.array([0.0, 1.0, 0.0, 0.0])
    q = np.array([1.0 + c, a[1], -a[0], 0.0])
    return q / np.linalg.norm(q)


class FusionFilter:
    """Base class of the stateful fusion filters (Madgwick, Mahony, EKF).

    Subclasses set ``kind`` and turn their settings into the parameter vector.
    """

    kind: int = -1
    # The compiled batch loop of this filter (see :mod:`.batch`), set by subclasses.
    _batch = None

    def __init__(self, settings, *, use_mag: bool = True, q0=None, frame: str = "ENU"):
        self._settings = settings
        self._use_mag = bool(use_mag)
        self._frame = frames.check_frame(frame)
        self._state = np.zeros(layout.STATE_SIZE)
        self._params = self._make_params()
        self._initialized = False
        # Last timestamp seen by run(t=...), so chunked runs get the batch's time steps.
        self._last_t: float | None = None
        if q0 is not None:
            self.q = q0

    # -- settings and parameters -------------------------------------------------
    @property
    def settings(self):
        """The filter's settings record (read-only; build a new filter to change it)."""
        return self._settings

    @property
    def use_mag(self) -> bool:
        """True for the MARG (9-axis) variant, False for the IMU (6-axis) one."""
        return self._use_mag

    @property
    def frame(self) -> str:
        """Earth frame of the orientations this object takes and returns."""
        return self._frame

    def _param_values(self) -> list[float]:
        raise NotImplementedError

    def _make_params(self) -> np.ndarray:
        p = np.zeros(layout.PARAM_SIZE)
        vals = self._param_values()
        p[: len(vals)] = vals
        p[layout.USE_MAG] = 1.0 if self._use_mag else 0.0
        return p

    @property
    def params(self) -> np.ndarray:
        """Copy of the compiled kernels' parameter vector (see :mod:`wsnmocap.filters.layout`)."""
        return self._params.copy()

    def _initial_covariance(self) -> np.ndarray:
        return np.zeros((3, 3))

    # -- state ---------------------------------------------------------------------
    # The started flag lives in a one-element array, like the state in its vector, so an
    # EstimatorBank can hold many filters' flags as one array (views) and check them at once.
    @property
    def _initialized(self) -> bool:
        return bool(self._started[0])

    @_initialized.setter
    def _initialized(self, value: bool) -> None:
        if "_started" not in self.__dict__:
            # Subclasses that do not call FusionFilter.__init__ (VQFFilter) get the array here.
            self._started = np.zeros(1, dtype=np.bool_)
        self._started[0] = value

    @property
    def initialized(self) -> bool:
        """False until the state was set or seeded from a first valid sample."""
        return self._initialized

    @property
    def q(self) -> np.ndarray:
        """Current orientation, scalar first, sensor→``frame`` (NaN before initialisation).

        Setting it re-seeds the filter (bias and covariance are kept, or set to
        their initial values if the filter was not yet initialised).
        """
        if not self._initialized:
            return np.full(4, np.nan)
        return frames.convert(self._state[layout.Q], "ENU", self._frame)

    @q.setter
    def q(self, value) -> None:
        v = qt.as_quat_array(value, "q")
        if v.shape != (4,) or not np.all(np.isfinite(v)) or np.linalg.norm(v) == 0:
            raise ValueError(f"q must be one finite non-zero quaternion [w, x, y, z], got {value!r}")
        v = frames.convert(qt.normalize(v), self._frame, "ENU")
        if not self._initialized:
            self._state[layout.BIAS] = 0.0
            self._state[layout.COV] = self._initial_covariance().ravel()
        self._state[layout.Q] = v
        self._initialized = True

    @property
    def state(self) -> FilterState:
        """A copy of the whole state (q scalar first sensor→ENU, bias rad/s, covariance rad²)."""
        s = self._state
        return FilterState(s[layout.Q].copy(), s[layout.BIAS].copy(), s[layout.COV].reshape(3, 3).copy())

    @state.setter
    def state(self, st: FilterState) -> None:
        q = qt.as_quat_array(st.q, "state.q")
        if abs(np.linalg.norm(q) - 1.0) > 1e-12:
            # Keep a saved unit state bit for bit; only repair a non-unit one.
            q = qt.normalize(q)
        b = np.asarray(st.bias, dtype=np.float64)
        p = np.asarray(st.covariance, dtype=np.float64)
        if q.shape != (4,) or b.shape != (3,) or p.shape != (3, 3):
            raise ValueError("state needs q (4,), bias (3,), covariance (3, 3)")
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(b)) and np.all(np.isfinite(p))):
            raise ValueError("state contains non-finite values")
        self._state[layout.Q] = q
        self._state[layout.BIAS] = b
        self._state[layout.COV] = p.ravel()
        self._initialized = True

    def reset(self, q0=None) -> None:
        """Forget the state; the next valid sample (or ``q0``, frame ``self.frame``) seeds it."""
        self._state[:] = 0.0
        self._initialized = False
        self._last_t = None
        if q0 is not None:
            self.q = q0

    def _try_init(self, acc, mag) -> bool:
        q = single_frame_init(acc, mag, self._use_mag)
        if not np.all(np.isfinite(q)):
            return False
        self._state[layout.Q] = q
        self._state[layout.BIAS] = 0.0
        self._state[layout.COV] = self._initial_covariance().ravel()
        self._initialized = True
        return True

    # -- running -------------------------------------------------------------------
    def step(self, gyr, acc, mag=None, dt: float = 0.02) -> np.ndarray:
        """Process one sample and return the orientation (scalar first, sensor→``frame``).

        ``gyr`` rad/s, ``acc`` m/s² (any scale), ``mag`` µT (any scale; ignored
        by the IMU variant), ``dt`` s. A NaN gyro row or non-positive ``dt`` is
        skipped without touching the state. Before initialisation the sample
        seeds the filter with its single-frame estimate instead.
        """
        g = np.asarray(gyr, dtype=np.float64).reshape(3)
        a = np.asarray(acc, dtype=np.float64).reshape(3)
        m = np.full(3, np.nan) if mag is None else np.asarray(mag, dtype=np.float64).reshape(3)
        usable = bool(np.all(np.isfinite(g)) and np.isfinite(dt) and 0 < dt <= layout.MAX_DT)
        if not self._initialized:
            # Same rule as run(): only a sample with a usable gyro row may seed.
            if usable:
                self._try_init(a, m)
            return self.q
        if usable:
            step_any(self.kind, self._state, g, a, m, float(dt), self._params)
        return self.q

    def run(self, gyr, acc, mag=None, *, dt=None, t=None, valid=None) -> FilterResult:
        """Process N samples in one compiled loop, continuing from the current state.

        Parameters
        ----------
        gyr, acc, mag : (N, 3) arrays
            rad/s, m/s², µT in the sensor frame (acc and mag: any scale).
            ``mag`` may be None for the IMU variant.
        dt : float or (N,) array, s — or ``t`` : (N,) timestamps, s.
        valid : (N,) bool, optional
            False marks a missing sample: skipped, state untouched.

        Returns
        -------
        FilterResult with ``q`` (N, 4) scalar first, sensor→``frame``.
        """
        g = as_rows(gyr, "gyr")
        n = g.shape[0]
        a = as_rows(acc, "acc", n=n)
        m = np.full((n, 3), np.nan) if mag is None else as_rows(mag, "mag", n=n)
        d = time_steps(n, dt, t, self._last_t if t is not None else None)
        use = np.ones(n, dtype=np.bool_) if valid is None else as_bool_mask(valid, "valid", n)
        if t is not None and n:
            self._last_t = float(np.asarray(t)[-1])
        # The batch writes every row from ``start`` on; only the rows before the seed need filling.
        out = np.empty((n, 4))
        updated = np.zeros(n, dtype=bool)
        start = 0
        if not self._initialized:
            # Seed from the first usable sample; it is not also fused.
            for k in range(n):
                if use[k] and np.all(np.isfinite(g[k])) and 0 < d[k] <= layout.MAX_DT and self._try_init(a[k], m[k]):
                    out[:k] = np.nan
                    out[k] = self._state[layout.Q]
                    start = k + 1
                    break
            else:
                out[:] = np.nan
                return FilterResult(out, updated, self._state[layout.BIAS].copy())
        self._batch(self._state, g[start:], a[start:], m[start:], d[start:], use[start:], self._params, out[start:], updated[start:])
        if self._frame != "ENU":
            out = frames.convert(out, "ENU", self._frame)
        return FilterResult(out, updated, self._state[layout.BIAS].copy())

    def __repr__(self) -> str:
        kind = "MARG" if self._use_mag else "IMU"
        return f"{type(self).__name__}({asdict(self._settings)}, {kind}, frame={self._frame!r})"
