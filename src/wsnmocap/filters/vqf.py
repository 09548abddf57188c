"""VQF (Laidig & Seel 2023) as a wsnmocap fusion filter, over the ``vqf`` package's C++ core.

Reference: D. Laidig, T. Seel, "VQF: Highly accurate IMU orientation
estimation with bias estimation and magnetic disturbance rejection",
Information Fusion 91, 2023, 187–204 (doi:10.1016/j.inffus.2022.10.014).

How VQF holds its orientation (read from ``vqf/cpp/vqf.cpp``, ``getQuat6D``,
``getQuat9D``, ``updateGyr``, ``updateAcc``, ``updateMag``; all Hamilton,
scalar first, rotating sensor vectors into the frame on the left):

* ``gyrQuat`` — strapdown integration of the bias-corrected gyro,
  ``gyrQuat ← gyrQuat ⊗ exp((ω − b)·Ts)``: sensor → an inertial frame I;
* ``accQuat`` — inclination correction, I → the 6D earth frame E_i (z up,
  arbitrary heading). The accelerometer is low-pass filtered *in I*
  (``R(gyrQuat)·acc``), and each step ``accQuat`` is pre-multiplied by the
  rotation about a horizontal axis that takes the filtered vector onto +z;
* ``delta`` (rad) — heading offset E_i → E, applied as ``R_z(δ) ⊗ q6D``; the
  magnetometer turns δ so the horizontal field points along +y.

``q6D = accQuat ⊗ gyrQuat`` and ``q9D = R_z(δ) ⊗ accQuat ⊗ gyrQuat``: E is
east-north-up, the same convention as the rest of wsnmocap
(tests/test_filters_vqf.py checks it against TRIAD).

**Setting the orientation** (``q``, ``state``) writes the whole change into
``gyrQuat``: ``gyrQuat ← (R_z(δ) ⊗ accQuat)⁻¹ ⊗ q`` (``accQuat⁻¹ ⊗ q`` for the
6D filter). ``accQuat``, ``delta``, the bias, the rest detector, the
magnetic-disturbance detector and the low-pass states are left exactly as
they were. Why gyrQuat: the accelerometer history lives in the I frame, so a
re-seed that says "the sensor turned by this much more than the gyro saw"
(a recovery after lost samples) keeps that history consistent with the new
samples; putting the change into ``accQuat`` would be undone by the next
accelerometer step, which re-aligns ``accQuat`` to the old filtered vector.
:meth:`VQFFilter.rotate_sensor` applies a body-frame increment the same way.

VQF runs at one fixed sample time ``ts`` (s). If ``ts`` is not given, the
first sample's ``dt`` sets it; afterwards every fused sample's ``dt`` must be
within 1e-6 (relative) of it (``ValueError`` naming ``dt``). Missing
accelerometer or magnetometer rows (NaN) are passed to VQF as ``[0, 0, 0]``,
which VQF documents as "ignore this sample" for that sensor.

The ``vqf`` package is an optional extra: ``pip install wsnmocap[vqf]``.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields

import numpy as np

from .. import frames
from .. import quaternion as qt
from ..quaternion import mul_s, normalize_s
from ..arrays import as_bool_mask, as_rows, check_real
from ..setting import documented, setting
from . import layout
from .base import FilterResult, FilterState, FusionFilter, time_steps
from .vqf_lowpass import lowpass_pulse_response, lowpass_steps

#: Relative tolerance between a sample's dt and VQF's fixed sample time.
TS_RTOL = 1e-6


_VQF_DEFAULT = "the vqf package's own default (VQFParams; Laidig & Seel 2023), not re-tuned here"

#: Settings of this wrapper that are not VQF's parameters (kept out of :meth:`BasicVQFSettings.vqf_params`).
OWN_SETTINGS = ("gap_velocity_window",)


def _import_vqf():
    try:
        import vqf
    except ImportError as e:
        raise ImportError("the VQF filter needs the 'vqf' package: pip install 'wsnmocap[vqf]' (or pip install vqf)") from e
    return vqf


@documented
@dataclass(frozen=True)
class BasicVQFSettings:
    """Settings of :class:`BasicVQFFilter` (names as VQF's, in snake case; VQF's units)."""

    tau_acc: float = setting(3.0, "s", chosen_by=_VQF_DEFAULT,
                             meaning="Time constant of the acc low-pass (2nd-order Butterworth, cut-off √2/(2π·τ)): small trusts acc, large the gyro.")
    tau_mag: float = setting(9.0, "s", chosen_by=_VQF_DEFAULT,
                             meaning="Time constant of the heading (magnetometer) correction, a first-order low-pass of cut-off 1/(2π·τ).")
    gap_velocity_window: float = setting(
        1.0, "s", chosen_by="leave-one-group-out CV on BROAD, bridge+fill at ge:p=0.028,r=0.25 (docs/vqf.md); wsnmocap's, not VQF's",
        meaning="After a gap whose rotation was set from outside (the v2 bridge), the received samples this long on each "
                "side estimate the velocity change the accelerometer low-pass missed, which it is then given (0 disables).")

    def __post_init__(self):
        for f in fields(self):
            v = getattr(self, f.name)
            if f.type in ("bool", bool):
                if not isinstance(v, (bool, np.bool_)):
                    raise ValueError(f"{f.name} must be True or False, got {v!r}")
            else:
                check_real(v, f.name)
        check_real(self.gap_velocity_window, "gap_velocity_window", lo=0)

    def vqf_params(self) -> dict:
        """The settings under VQF's own (camel-case) parameter names (this wrapper's own settings left out)."""
        return {_camel(k): v for k, v in asdict(self).items() if k not in OWN_SETTINGS}


@documented
@dataclass(frozen=True)
class VQFSettings(BasicVQFSettings):
    """Settings of :class:`VQFFilter`: VQF's ``VQFParams``, same defaults and units.

    The units are VQF's (°/s and ° where its documentation says so) so every
    value reads as in the paper and the package; the defaults are the
    package's.
    """

    motion_bias_est_enabled: bool = setting(True, "", chosen_by=_VQF_DEFAULT,
                                            meaning="Gyro bias estimation during motion, from the inclination correction only.")
    rest_bias_est_enabled: bool = setting(True, "", chosen_by=_VQF_DEFAULT,
                                          meaning="Rest detection and bias estimation at rest.")
    mag_dist_rejection_enabled: bool = setting(True, "", chosen_by=_VQF_DEFAULT,
                                               meaning="Magnetic disturbance detection and rejection.")
    bias_sigma_init: float = setting(0.5, "°/s", chosen_by=_VQF_DEFAULT,
                                     meaning="Standard deviation of the initial bias uncertainty.")
    bias_forgetting_time: float = setting(100.0, "s", chosen_by=_VQF_DEFAULT,
                                          meaning="Time in which the bias uncertainty grows from 0 to 0.1 °/s (process noise).")
    bias_clip: float = setting(2.0, "°/s", chosen_by=_VQF_DEFAULT,
                               meaning="Largest expected bias; clips the estimate and keeps constant fast turns from counting as rest.")
    bias_sigma_motion: float = setting(0.1, "°/s", chosen_by=_VQF_DEFAULT,
                                       meaning="Converged bias uncertainty in motion (small: fast convergence).")
    bias_vertical_forgetting_factor: float = setting(0.0001, "", chosen_by=_VQF_DEFAULT,
                                                     meaning="Weight of an artificial zero measurement on the unobservable vertical bias in motion.")
    bias_sigma_rest: float = setting(0.03, "°/s", chosen_by=_VQF_DEFAULT,
                                     meaning="Converged bias uncertainty at rest.")
    rest_min_t: float = setting(1.5, "s", chosen_by=_VQF_DEFAULT,
                                meaning="How long the signals must stay near their low-passed values for rest.")
    rest_filter_tau: float = setting(0.5, "s", chosen_by=_VQF_DEFAULT,
                                     meaning="Time constant of that low-pass.")
    rest_th_gyr: float = setting(2.0, "°/s", chosen_by=_VQF_DEFAULT,
                                 meaning="Gyro deviation threshold of rest detection.")
    rest_th_acc: float = setting(0.5, "m/s²", chosen_by=_VQF_DEFAULT,
                                 meaning="Accelerometer deviation threshold of rest detection.")
    mag_current_tau: float = setting(0.05, "s", chosen_by=_VQF_DEFAULT,
                                     meaning="Low-pass of the current field norm and dip for disturbance detection (−1 disables).")
    mag_ref_tau: float = setting(20.0, "s", chosen_by=_VQF_DEFAULT,
                                 meaning="Time constant with which the field reference follows the undisturbed field.")
    mag_norm_th: float = setting(0.1, "", chosen_by=_VQF_DEFAULT,
                                 meaning="Relative field-norm threshold of disturbance detection.")
    mag_dip_th: float = setting(10.0, "°", chosen_by=_VQF_DEFAULT,
                                meaning="Dip-angle threshold of disturbance detection.")
    mag_new_time: float = setting(20.0, "s", chosen_by=_VQF_DEFAULT,
                                  meaning="Time within the thresholds (while moving) before a different field is accepted.")
    mag_new_first_time: float = setting(5.0, "s", chosen_by=_VQF_DEFAULT,
                                        meaning="The same for the first field reference.")
    mag_new_min_gyr: float = setting(20.0, "°/s", chosen_by=_VQF_DEFAULT,
                                     meaning="Rate below which that time does not count.")
    mag_min_undisturbed_time: float = setting(0.5, "s", chosen_by=_VQF_DEFAULT,
                                              meaning="Time within the thresholds before the field counts as undisturbed again.")
    mag_max_rejection_time: float = setting(60.0, "s", chosen_by=_VQF_DEFAULT,
                                            meaning="Longest full rejection of a disturbed field; afterwards heading is corrected slower.")
    mag_rejection_factor: float = setting(2.0, "", chosen_by=_VQF_DEFAULT,
                                          meaning="How much slower (and how fast the rejection time recovers).")


def _camel(name: str) -> str:
    head, *rest = name.split("_")
    return head + "".join(p[:1].upper() + p[1:] for p in rest)


def finite_rows(x: np.ndarray) -> np.ndarray:
    """(N,) bool: rows of an (N, 3) array with three finite values (column by column: ``all(axis=1)`` is slow)."""
    if np.isfinite(x).all():  # the usual case, and twice as fast as the columns
        return np.ones(x.shape[0], dtype=bool)
    return np.isfinite(x[:, 0]) & np.isfinite(x[:, 1]) & np.isfinite(x[:, 2])


def vqf_inputs(acc: np.ndarray, mag: np.ndarray | None) -> tuple[np.ndarray, np.ndarray | None]:
    """Contiguous copies with non-finite rows set to ``[0, 0, 0]``, VQF's "no sample" marker."""
    out = []
    for x in (acc, mag):
        if x is None:
            out.append(None)
            continue
        ok = finite_rows(x)
        out.append(np.ascontiguousarray(x) if ok.all() else np.where(ok[:, None], x, 0.0))
    return out[0], out[1]


class VQFFilter(FusionFilter):
    """VQF (full version: bias estimation, rest detection, magnetic disturbance rejection).

    Parameters
    ----------
    ts : float, s, optional
        VQF's fixed sample time; taken from the first sample's ``dt`` when omitted.
    use_mag : bool
        True: the 9D orientation (gyro, acc, mag); False: the 6D one (heading drifts).
    q0 : quaternion, optional
        Initial orientation, scalar first, sensor→``frame`` (written into ``gyrQuat``, see the module docstring).
    frame : str
        Earth frame of the orientations this object takes and returns (ENU default).
    **settings
        :class:`VQFSettings` fields (``tau_acc=3.0``, ``rest_th_gyr=2.0``, ...).

    Unlike the other filters, VQF is not seeded from a single-frame estimate:
    every usable sample, the first included, goes to VQF, whose own initial
    averaging sets the inclination and heading. So a run equals calling
    ``vqf.VQF(ts).updateBatch`` on the same samples.
    """

    _vqf_class = "VQF"
    _settings_class = VQFSettings
    #: The started flag as a plain attribute, not the base class's one-element array: VQF never joins an
    #: EstimatorBank (which shares those arrays), and the loss-tolerant loop reads and sets it at every gap.
    _initialized = False

    def __init__(self, ts: float | None = None, *, use_mag: bool = True, q0=None, frame: str = "ENU", **settings):
        self._module = _import_vqf()
        names = {f.name for f in fields(self._settings_class)}
        unknown = sorted(set(settings) - names)
        if unknown:
            raise ValueError(f"{type(self).__name__} has no parameter(s) {', '.join(unknown)}; it takes {', '.join(sorted(names))}")
        self._settings = self._settings_class(**settings)
        self._use_mag = bool(use_mag)
        self._frame = frames.check_frame(frame)
        self._ts = None if ts is None else check_real(ts, "ts", lo=0, lo_open=True)
        self._vqf = None
        self._pending: FilterState | None = None
        self._initialized = False
        self._last_t: float | None = None
        self._lowpass = None  # VQF's acc low-pass coefficients (b, a), read when VQF is made
        self._gap_w = None  # gap_velocity_window in samples, once ts is known
        #: Set by the public ``q``/``state`` setters, cleared when samples are fused: the loss-tolerant
        #: loop reads it at a gap's first received sample as "this gap's rotation was given" (the bridge).
        self.orientation_given = False
        if q0 is not None:
            self.q = q0
            self.orientation_given = False

    # -- settings ------------------------------------------------------------------------
    @property
    def ts(self) -> float | None:
        """VQF's sample time, s (None until given or taken from the first sample)."""
        return self._ts

    @property
    def params(self) -> dict:
        """VQF's parameters under its own names (``tauAcc``, ``restThGyr``, ...), a copy."""
        return self._settings.vqf_params()

    @property
    def vqf(self):
        """The underlying ``vqf.VQF`` / ``vqf.BasicVQF`` object (None before ``ts`` is known)."""
        return self._vqf

    @property
    def vqf_state(self) -> dict | None:
        """VQF's complete state dict (``gyrQuat``, ``accQuat``, ``delta``, ``bias``, rest and magnetic states).

        Setting it restores a saved state exactly (needs ``ts``); None before VQF was created.
        """
        return None if self._vqf is None else self._vqf.state

    @vqf_state.setter
    def vqf_state(self, st: dict) -> None:
        if self._vqf is None:
            raise ValueError("vqf_state needs the sample time: build the filter with ts=... or run a sample first")
        self._vqf.state = st
        self._initialized = True

    def _make(self, dt: float) -> None:
        """Create the VQF object at sample time ``ts`` (or ``dt``), then apply a pending state."""
        if self._ts is None:
            self._ts = float(dt)
        cls = getattr(self._module, self._vqf_class)
        self._vqf = cls(self._ts, **self._settings.vqf_params())
        co = self._vqf.coeffs
        self._lowpass = (np.asarray(co["accLpB"], dtype=np.float64), np.asarray(co["accLpA"], dtype=np.float64))
        if self._pending is not None:
            pending, self._pending = self._pending, None
            self._set_q_enu(pending.q)
            self._set_bias(pending.bias)

    def check_dt(self, dt: np.ndarray) -> None:
        """``ValueError`` unless every value of ``dt`` (s) equals VQF's sample time (creating VQF from ``dt[0]``)."""
        if dt.size == 0:
            return
        if self._vqf is None:
            self._make(float(dt[0]))
        bad = np.abs(dt - self._ts) > TS_RTOL * self._ts
        if bad.any():
            raise ValueError(
                f"dt must equal VQF's fixed sample time ts={self._ts} s; got dt={float(dt[bad][0])} s "
                "(VQF cannot vary its time step: resample, or build a filter per rate)"
            )

    # -- state (ENU inside) ----------------------------------------------------------------
    @property
    def initialized(self) -> bool:
        """False until the orientation was set or VQF fused a first sample."""
        return self._initialized

    def _q_enu(self) -> np.ndarray:
        if not self._initialized:
            return np.full(4, np.nan)
        if self._vqf is None:
            return self._pending.q.copy()
        return np.asarray(self._vqf.getQuat9D() if self._use_mag else self._vqf.getQuat6D())

    def _set_q_enu(self, q: np.ndarray) -> None:
        """Re-seed with ``q`` (scalar first, sensor→ENU, unit) through ``gyrQuat`` alone."""
        if self._vqf is None:
            self._pending = FilterState(q.copy(), np.zeros(3) if self._pending is None else self._pending.bias, np.zeros((3, 3)))
            self._initialized = True
            return
        st = self._vqf.state
        left = st["accQuat"]
        if self._use_mag:
            h = 0.5 * float(st["delta"])
            left = mul_s(math.cos(h), 0.0, 0.0, math.sin(h), *left)
        # Scalar products on Python floats (this runs at every re-seeded gap); the state takes the tuple.
        qw, qx, qy, qz = q.tolist()
        st["gyrQuat"] = normalize_s(*mul_s(left[0], -left[1], -left[2], -left[3], qw, qx, qy, qz))
        self._vqf.state = st
        self._initialized = True

    def rotate_sensor(self, dq) -> None:
        """Turn the estimate by a sensor-frame increment ``dq`` (scalar first): ``gyrQuat ← gyrQuat ⊗ dq``.

        What the strapdown integration does with a gyro step; accQuat, delta,
        bias and the rest / magnetic states are untouched.
        """
        if self._vqf is None:
            raise ValueError("rotate_sensor needs a running filter (no sample fused and no ts yet)")
        d = qt.as_quat_array(dq, "dq")
        if d.shape != (4,) or not np.all(np.isfinite(d)) or not np.any(d):
            raise ValueError(f"dq must be one finite non-zero quaternion [w, x, y, z], got {dq!r}")
        st = self._vqf.state
        st["gyrQuat"] = np.array(normalize_s(*mul_s(*st["gyrQuat"], d[0], d[1], d[2], d[3])))
        self._vqf.state = st

    @property
    def gap_velocity_samples(self) -> int:
        """``gap_velocity_window`` in samples at ``ts`` (0: off, or ``ts`` not known yet)."""
        if self._gap_w is None and self._ts:
            self._gap_w = int(round(self._settings.gap_velocity_window / self._ts))
        return self._gap_w or 0

    def give_missed_velocity(self, dv, lost: int, after: int) -> bool:
        """Give VQF's accelerometer low-pass a velocity change it never saw; False if it cannot take one yet.

        ``dv`` (3,) m/s in VQF's 6D earth frame (z up): the change over
        ``lost`` samples that were never fused, ``after`` fused samples ago.
        The low-pass (VQF's 2nd-order filter of the acc in the gyro frame I,
        linear) gets exactly the response it would have had to a constant
        ``dv / (lost·ts)`` over those samples: its state and last output are
        added to. Why: VQF aligns the inclination with that low-passed vector,
        and motion with translation only averages to gravity when no part of
        it is missing; one lost part of an oscillation tilts the filter for
        seconds (docs/vqf.md). Nothing else of the state changes. False (and
        nothing done) while VQF still averages its first ``tau_acc`` seconds.
        """
        if self._vqf is None or lost < 1 or after < 0:
            return False
        st = self._vqf.state
        lp = np.asarray(st["accLpState"], dtype=np.float64)
        if not np.all(np.isfinite(lp)):
            return False
        x = qt.rotate(qt.conjugate(np.asarray(st["accQuat"])), np.asarray(dv, dtype=np.float64)) / (lost * self._ts)
        s, y = lowpass_pulse_response(*self._lowpass, int(lost), int(after))
        st["accLpState"] = lp + np.outer(x, s).reshape(-1)
        st["lastAccLp"] = np.asarray(st["lastAccLp"]) + x * y
        self._vqf.state = st
        return True

    def give_missed_specific_force(self, dv, lost: int) -> bool:
        """Step VQF's accelerometer low-pass through ``lost`` samples it never fused, given their specific force.

        ``dv`` (3,) m/s: the specific force integrated over the lost samples,
        gravity included, in this filter's earth frame (``frame``) as the
        current orientation places it — what a node that integrates its
        accelerometer in its own frame knows, turned into the earth frame
        with the bridged orientation. Call it at the gap's end, after the
        orientation was set and before the next sample is fused. The
        low-pass (VQF's 2nd-order filter of the acc in the gyro frame I) takes
        ``lost`` steps with the constant input ``dv / (lost·ts)`` in I: what
        ``lost`` accelerometer updates with that mean would have done to it.
        Nothing else of the state changes; the inclination follows at the
        next accelerometer step. The gap's velocity change is then known, so
        the loop's estimate of it (:meth:`give_missed_velocity`) is not made
        (``orientation_given`` is cleared). False (nothing done) before VQF
        runs or while it averages its first ``tau_acc`` seconds.
        """
        v = np.asarray(dv, dtype=np.float64)
        if v.shape != (3,) or not np.all(np.isfinite(v)):
            raise ValueError(f"dv must be 3 finite values (m/s), got {dv!r}")
        if self._vqf is None or lost < 1:
            return False
        st = self._vqf.state
        if not np.all(np.isfinite(st["accLpState"])):
            return False
        # Earth frame → I: undo the heading offset and the inclination correction (q = R_z(δ) ⊗ accQuat ⊗ gyrQuat).
        to_earth = np.asarray(st["accQuat"])
        if self._use_mag:
            to_earth = qt.multiply(qt.from_rotvec(np.array([0.0, 0.0, float(st["delta"])])), to_earth)
        v_i = qt.rotate(qt.conjugate(to_earth), qt.rotate(frames.frame_rotation(self._frame, "ENU"), v))
        st["accLpState"], st["lastAccLp"] = lowpass_steps(*self._lowpass, st["accLpState"], v_i / (lost * self._ts),
                                                          int(lost))
        self._vqf.state = st
        self.orientation_given = False
        return True

    def _bias(self) -> np.ndarray:
        if self._vqf is None:
            return np.zeros(3) if self._pending is None else self._pending.bias.copy()
        return np.asarray(self._vqf.getBiasEstimate()[0], dtype=np.float64)

    def _set_bias(self, b: np.ndarray) -> None:
        if self._vqf is None:
            self._pending = FilterState(self._pending.q, b.copy(), np.zeros((3, 3)))
        else:
            self._vqf.setBiasEstimate(np.ascontiguousarray(b, dtype=np.float64), -1.0)

    @property
    def q(self) -> np.ndarray:
        """Current orientation, scalar first, sensor→``frame`` (NaN before initialisation).

        Setting it re-seeds VQF through ``gyrQuat`` only (module docstring).
        """
        return frames.convert(self._q_enu(), "ENU", self._frame) if self._initialized else self._q_enu()

    @q.setter
    def q(self, value) -> None:
        v = qt.as_quat_array(value, "q")
        if v.shape != (4,) or not np.all(np.isfinite(v)) or np.linalg.norm(v) == 0:
            raise ValueError(f"q must be one finite non-zero quaternion [w, x, y, z], got {value!r}")
        self._set_q_enu(frames.convert(qt.normalize(v), self._frame, "ENU"))
        self.orientation_given = True

    @property
    def state(self) -> FilterState:
        """q (scalar first, sensor→ENU), VQF's gyro bias (rad/s) and a zero covariance (VQF keeps none on attitude).

        Setting it sets q (through gyrQuat) and the bias (its uncertainty is
        kept); the covariance is ignored. :attr:`vqf_state` saves and restores everything.
        """
        return FilterState(self._q_enu(), self._bias(), np.zeros((3, 3)))

    @state.setter
    def state(self, st: FilterState) -> None:
        q = qt.as_quat_array(st.q, "state.q")
        b = np.asarray(st.bias, dtype=np.float64)
        if q.shape != (4,) or b.shape != (3,) or not (np.all(np.isfinite(q)) and np.all(np.isfinite(b))) or not np.any(q):
            raise ValueError("state needs a finite non-zero q (4,) and a finite bias (3,)")
        self._set_q_enu(q if abs(np.linalg.norm(q) - 1.0) <= 1e-12 else qt.normalize(q))
        self._set_bias(b)
        self.orientation_given = True

    def reset(self, q0=None) -> None:
        """Forget the state (a fresh VQF at the same ``ts``); ``q0`` (frame ``self.frame``) seeds it if given."""
        if self._vqf is not None:
            self._vqf.resetState()
        self._pending = None
        self._initialized = False
        self._last_t = None
        if q0 is not None:
            self.q = q0

    def _try_init(self, acc, mag) -> bool:
        raise TypeError("VQF is not seeded from a single-frame estimate; it fuses its first sample itself")

    # -- running -----------------------------------------------------------------------------
    def fuse(self, gyr: np.ndarray, acc: np.ndarray, mag: np.ndarray | None) -> np.ndarray:
        """VQF's ``updateBatch`` on prepared rows (contiguous, finite gyro, acc/mag from :func:`vqf_inputs`).

        Returns the orientations (scalar first, sensor→ENU). The caller has
        checked dt (:meth:`check_dt`). Used by the loss-tolerant estimator.
        """
        out = self._vqf.updateBatch(gyr, acc, mag if self._use_mag else None)
        self._initialized = True
        self.orientation_given = False
        return out["quat9D"] if self._use_mag else out["quat6D"]

    def fuse_6d(self, gyr: np.ndarray, acc: np.ndarray, mag: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`fuse`, returning VQF's 6D orientations (sensor → its 6D earth frame, z up) as well."""
        out = self._vqf.updateBatch(gyr, acc, mag if self._use_mag else None)
        self._initialized = True
        self.orientation_given = False
        return (out["quat9D"] if self._use_mag else out["quat6D"]), out["quat6D"]

    def fuse_one(self, gyr: np.ndarray, acc: np.ndarray, mag: np.ndarray | None) -> np.ndarray:
        """:meth:`fuse` for one sample (``(3,)`` rows): VQF's ``update``, cheaper than a one-row batch."""
        if self._use_mag:
            self._vqf.update(gyr, acc, mag)
            q = self._vqf.getQuat9D()
        else:
            self._vqf.update(gyr, acc)
            q = self._vqf.getQuat6D()
        self._initialized = True
        self.orientation_given = False
        return np.asarray(q)

    def step(self, gyr, acc, mag=None, dt: float = 0.02) -> np.ndarray:
        """Process one sample and return the orientation (scalar first, sensor→``frame``).

        ``gyr`` rad/s, ``acc`` m/s², ``mag`` any unit (ignored by the 6D
        variant), ``dt`` s (must equal ``ts``). A NaN gyro row or a
        non-positive dt is skipped without touching the state.
        """
        g = np.asarray(gyr, dtype=np.float64).reshape(1, 3)
        a = np.asarray(acc, dtype=np.float64).reshape(1, 3)
        m = np.zeros((1, 3)) if mag is None else np.asarray(mag, dtype=np.float64).reshape(1, 3)
        if np.all(np.isfinite(g)) and np.isfinite(dt) and 0 < dt <= layout.MAX_DT:
            self.check_dt(np.array([float(dt)]))
            a, m = vqf_inputs(a, m)
            self.fuse(np.ascontiguousarray(g), a, m)
        return self.q

    def run(self, gyr, acc, mag=None, *, dt=None, t=None, valid=None) -> FilterResult:
        """Process N samples, continuing from the current state: ``updateBatch`` over each run of usable samples.

        Same arguments and result as :meth:`FusionFilter.run`; skipped samples
        (``valid`` False, NaN gyro, dt outside (0, MAX_DT]) hold the
        orientation. ``q`` is scalar first, sensor→``frame``.
        """
        g = as_rows(gyr, "gyr")
        n = g.shape[0]
        a = as_rows(acc, "acc", n=n)
        m = np.zeros((n, 3)) if mag is None else as_rows(mag, "mag", n=n)
        d = time_steps(n, dt, t, self._last_t if t is not None else None)
        use = np.ones(n, dtype=np.bool_) if valid is None else as_bool_mask(valid, "valid", n)
        usable = use & finite_rows(g) & (d > 0) & (d <= layout.MAX_DT)
        self.check_dt(d[usable])
        if t is not None and n:
            self._last_t = float(np.asarray(t)[-1])
        a, m = vqf_inputs(a, m)
        out = np.full((n, 4), np.nan)
        pos = 0
        for s, e in usable_runs(usable):
            out[pos:s] = self._q_enu()
            out[s:e] = self.fuse(g[s:e], a[s:e], m[s:e])
            pos = e
        out[pos:] = self._q_enu()
        if self._frame != "ENU":
            out = frames.convert(out, "ENU", self._frame)
        return FilterResult(out, usable, self._bias())

    def __repr__(self) -> str:
        kind = "9D" if self._use_mag else "6D"
        return f"{type(self).__name__}(ts={self._ts}, {asdict(self._settings)}, {kind}, frame={self._frame!r})"


class BasicVQFFilter(VQFFilter):
    """BasicVQF: VQF without bias estimation, rest detection or magnetic disturbance rejection.

    Same interface and orientation handling as :class:`VQFFilter`;
    ``state.bias`` is always zero (a bias given to ``state`` is ignored).
    Settings: :class:`BasicVQFSettings`.
    """

    _vqf_class = "BasicVQF"
    _settings_class = BasicVQFSettings

    def _bias(self) -> np.ndarray:
        return np.zeros(3)

    def _set_bias(self, b: np.ndarray) -> None:
        return None


def usable_runs(usable: np.ndarray) -> list[tuple[int, int]]:
    """``(start, end)`` index pairs of the runs of True in a bool array."""
    n = usable.shape[0]
    if n == 0:
        return []
    # Where the value changes, plus the ends when they are True (cheaper than a diff of a padded copy).
    edges = (np.flatnonzero(usable[1:] != usable[:-1]) + 1).tolist()
    if usable[0]:
        edges.insert(0, 0)
    if usable[-1]:
        edges.append(n)
    return list(zip(edges[0::2], edges[1::2]))
