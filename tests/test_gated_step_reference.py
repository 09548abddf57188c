"""``gated``'s compiled step against a plain NumPy statement of the same formulas.

The kernel (``hybrid/gated_kernel.py``) is scalar code on carry slots: turns as
quaternion products and Rodrigues' formula, running means written out.
``reference_update`` below is the straightforward form (rotation matrices from
quaternions, normalise after the product). One algorithm, two implementations: from random states and
carries they must land on the same state and carry to 1e-12. Quaternions scalar first,
sensor→ENU; angles rad, variances rad².
"""

import numpy as np
import pytest

from wsnmocap import quaternion as qt
from wsnmocap.filters import layout
from wsnmocap.hybrid import RecoverySettings
from wsnmocap.hybrid import carry as C
from wsnmocap.hybrid import strategy as S
from wsnmocap.hybrid.gated_kernel import gated_update

TOL = 1e-12
UP = np.array([0.0, 0.0, 1.0])


# ----------------------------------------------------------------------------- reference
def turn(q, abar, angle, axis):
    """Earth-frame turn by ``angle`` about unit ``axis``: q ← normalise(exp ⊗ q), abar ← R·abar."""
    p = qt.from_rotvec(angle * np.asarray(axis))
    q = qt.multiply(p, q)
    return q / np.linalg.norm(q), qt.to_matrix(p) @ abar


def track_up(q, c, a, dt, s):
    """The measured up direction in the earth frame and the spread (running mean/variance) of it."""
    v = qt.to_matrix(q) @ (a / np.linalg.norm(a))
    c["cnt"] += 1.0
    beta = max(1.0 / c["cnt"], min(1.0, dt / s[S.S_GATE_WINDOW]))
    dc = v - c["abar"]
    c["abar"] = c["abar"] + beta * dc
    c["avar"] = (1.0 - beta) * (c["avar"] + beta * dc @ dc)
    return v, np.sqrt(max(c["avar"], 0.0))


def tilt(q, c, v, dev, spread, wn, s):
    sd = s[S.S_GATE_NOISE] + s[S.S_GATE_ACC] * dev + s[S.S_GATE_DISP] * spread + s[S.S_GATE_GYR] * wn
    if c["cnt"] < 3 and s[S.S_GATE_DISP] > 0.0:
        return q, False  # w = 0: no turn, P_t unchanged
    r = sd * sd
    axis = np.cross(v, UP)
    sn = np.linalg.norm(axis)
    theta = np.arctan2(sn, v[2])
    p = c["pt"]
    w = p / (p + r)
    sig2 = s[S.S_GATE_SIGMA] ** 2
    if w > 0.0 and not (sig2 > 0.0 and theta**2 > sig2 * (p + r)):
        c["pt"] = (1.0 - w) * p
        if sn > 1e-12:
            q, c["abar"] = turn(q, c["abar"], w * theta, axis / sn)
            return q, True
    return q, False


def heading(q, c, m, dev, tan_d, s):
    noise = s[S.S_GATE_NOISE]
    sd = noise + s[S.S_GATE_MAG] * dev
    tilt_h = tan_d**2 * c["pt"]
    r = sd * sd + tilt_h
    e = qt.to_matrix(q) @ m
    if np.hypot(e[0], e[1]) > 1e-9 * np.linalg.norm(m) and tilt_h <= c["ph"]:
        psi = np.arctan2(e[0], e[1])
        p = c["ph"]
        w = p / (p + r)
        sig2 = s[S.S_GATE_SIGMA] ** 2
        if not (sig2 > 0.0 and psi**2 > sig2 * (p + r)):
            q, c["abar"] = turn(q, c["abar"], w * psi, UP)
            c["ph"] = (1.0 - w) * p
            return q, True
    return q, False


def filter_is_faster(p, own_turn, own_fraction, s):
    """The filter's own step (a turn of ``own_turn`` rad, or the fraction ``own_fraction`` of the error) removes at
    least what gated's best step, weight p / (p + gate_noise²), removes from an error of sd √p."""
    best = p / (p + s[S.S_GATE_NOISE] ** 2)
    return best * np.sqrt(p) <= own_turn or best <= own_fraction


def reference_update(q, c, g, a, m, dt, s, own=(0.0, 0.0, 0.0, 0.0)):
    """One gated step on finite, non-zero acc and mag with the references set; returns (q, changed).

    ``own``: the filter's own correction rates (turn rad/s and fraction 1/s, tilt then heading).
    """
    an, mn = np.linalg.norm(a), np.linalg.norm(m)
    dip = np.arcsin(np.clip(-(a @ m) / (an * mn), -1.0, 1.0))
    changed = False
    if c["pt"] > 0.0:  # without P_t the spread is not tracked (it restarts at the next gap)
        v, spread = track_up(q, c, a, dt, s)
        q, changed = tilt(q, c, v, abs(an / c["gref"] - 1.0), spread, np.linalg.norm(g), s)
    if c["ph"] > 0.0:
        dev = abs(mn / c["mref"] - 1.0) + abs(dip - c["dref"])
        q, moved = heading(q, c, m, dev, min(5.0, abs(np.tan(c["dref"]))), s)
        changed |= moved
    lim = 0.01**2  # the correction ends below (0.01 rad)², or once the filter's own correction is faster
    if c["pt"] > 0.0 and (c["pt"] < lim or filter_is_faster(c["pt"], own[0] * dt, own[1] * dt, s)):
        c["pt"] = 0.0
    if c["ph"] > 0.0 and (c["ph"] < lim or filter_is_faster(c["ph"], own[2] * dt, own[3] * dt, s)):
        c["ph"] = 0.0
    if c["run"] % C.LEARN_STRIDE != 0:
        return q, changed  # the references move every LEARN_STRIDE-th sample of a run
    alpha = min(1.0, C.LEARN_STRIDE * dt / s[S.S_GATE_REF_TAU])
    if abs(an / c["gref"] - 1.0) < 0.1:
        c["gref"] += alpha * (an - c["gref"])
        if abs(mn / c["mref"] - 1.0) < 0.1:
            c["mref"] += alpha * (mn - c["mref"])
            c["dref"] += alpha * (dip - c["dref"])
    return q, changed


# ----------------------------------------------------------------------------- data
FIELDS = {"cnt": C.C_ACNT, "avar": C.C_AVAR, "pt": C.C_PT, "ph": C.C_PH, "gref": C.C_GREF, "mref": C.C_MREF, "dref": C.C_DREF,
          "run": C.C_RUN}


def random_case(rng):
    """A unit q, a carry with the uncertainties (mostly) open and the references set, and one 9-axis sample."""
    q = qt.from_rotvec(rng.normal(0.0, 1.5, 3))
    # Now and then one uncertainty is already closed (P = 0: that correction, and for P_t the up tracking, are off).
    c = {"cnt": float(rng.integers(0, 8)), "avar": rng.uniform(0.0, 0.05),
         "pt": rng.uniform(0.0, 0.3) ** 2 * (rng.random() > 0.15), "ph": rng.uniform(0.0, 0.5) ** 2 * (rng.random() > 0.15), "gref": 9.81 * rng.uniform(0.95, 1.05), "mref": 48.0 * rng.uniform(0.95, 1.05),
         "dref": rng.uniform(0.3, 1.3), "abar": UP + rng.normal(0.0, 0.1, 3), "run": float(rng.integers(0, 20))}
    g = rng.normal(0.0, 1.0, 3)
    # acc/mag near what the orientation predicts (so the tests pass and corrections happen), sometimes far.
    wrong = qt.multiply(qt.from_rotvec(rng.normal(0.0, 0.2, 3)), q)
    field = np.array([0.0, np.cos(c["dref"]), -np.sin(c["dref"])]) * c["mref"]
    a = qt.to_matrix(wrong).T @ (9.81 * UP) + rng.normal(0.0, rng.choice([0.05, 2.0]), 3)
    m = qt.to_matrix(wrong).T @ field + rng.normal(0.0, rng.choice([0.5, 8.0]), 3)
    return q, c, g, a, m, rng.uniform(0.005, 0.05)


def random_own(rng):
    """The filter's own correction rates: none (EKF, window), Madgwick's turn 2β or Mahony's fraction Kp (rad/s, 1/s)."""
    kind = rng.integers(0, 3)
    rate = rng.uniform(0.05, 3.0)
    mag = rng.random() < 0.8
    if kind == 0:
        return 0.0, 0.0, 0.0, 0.0
    if kind == 1:
        return 2.0 * rate, 0.0, 2.0 * rate * mag, 0.0
    return 0.0, rate, 0.0, rate * mag


def kernel_update(q, c, g, a, m, dt, s, own=(0.0, 0.0, 0.0, 0.0)):
    state = np.zeros(layout.STATE_SIZE)
    state[:4] = q
    carry = np.zeros(C.CARRY_SIZE)
    for k, i in FIELDS.items():
        carry[i] = c[k]
    carry[C.C_ABAR:C.C_ABAR + 3] = c["abar"]
    carry[C.C_REFOK] = 1.0
    carry[C.C_TREF] = min(5.0, abs(np.tan(c["dref"])))
    changed = gated_update(state, carry, s, *g, *a, *m, dt, own)
    # The tangent kept beside the dip reference is that reference's.
    np.testing.assert_allclose(carry[C.C_TREF], min(5.0, abs(np.tan(carry[C.C_DREF]))), rtol=1e-14)
    out = {k: carry[i] for k, i in FIELDS.items()}
    out["abar"] = carry[C.C_ABAR:C.C_ABAR + 3].copy()
    return state[:4].copy(), out, changed


def assert_kernel_matches_reference(q, c, g, a, m, dt, s, own, case):
    """The compiled step and the plain statement from one state agree (1e-12): the turn, whether it turned, every
    carried field; the kernel's (carry, changed)."""
    c_ref = dict(c)
    q_ref, changed_ref = reference_update(q.copy(), c_ref, g, a, m, dt, s, own)
    q_k, c_k, changed = kernel_update(q, c, g, a, m, dt, s, own)
    assert changed == changed_ref, f"case {case}"
    np.testing.assert_allclose(q_k, q_ref, rtol=0, atol=TOL, err_msg=f"q, case {case}")
    for k in FIELDS:
        np.testing.assert_allclose(c_k[k], c_ref[k], rtol=TOL, atol=TOL * 1e-3, err_msg=f"{k}, case {case}")
    np.testing.assert_allclose(c_k["abar"], c_ref["abar"], rtol=0, atol=TOL, err_msg=f"abar, case {case}")
    return c_k, changed


# ----------------------------------------------------------------------------- tests
@pytest.mark.parametrize("overrides", [{}, {"gate_sigma": 0.0}], ids=["defaults", "nosigma"])
def test_gated_step_matches_the_plain_numpy_statement(overrides):
    """From 2,000 random states the compiled step lands where the straightforward formulas do (1e-12)."""
    s = RecoverySettings(**overrides).as_vector()
    rng = np.random.default_rng(15)
    moved = handed_over = refs_moved = 0
    for case in range(2000):
        q, c, g, a, m, dt = random_case(rng)
        own = random_own(rng)
        c_k, changed = assert_kernel_matches_reference(q, c, g, a, m, dt, s, own, case)
        moved += changed
        # P above the fixed cut before, gone after: the filter took over.
        handed_over += (c["pt"] >= 1e-4 and c_k["pt"] == 0.0) + (c["ph"] >= 1e-4 and c_k["ph"] == 0.0)
        refs_moved += c_k["gref"] != c["gref"]
    # Both corrections and their refusals are exercised, and so are the hand-over and the reference updates.
    assert 200 < moved < 1900, moved
    assert 100 < handed_over < 3000, handed_over
    assert 50 < refs_moved < 400, refs_moved


def test_small_angle_forms_equal_libm_to_the_last_bit():
    """Below their thresholds the series of the turn's sin/cos (the one home shared with the EKF's step,
    quaternion.kernels.cos_sinc_series_s) and the Taylor form of the innovation's atan2 are libm's values to one
    unit in the last place (the terms left out are under 1e-16 of the result); beyond, libm itself."""
    from wsnmocap.hybrid.gated_kernel import _ATAN_SERIES_RATIO, _angle, _sin_cos
    from wsnmocap.quaternion.kernels import SERIES_H2

    rng = np.random.default_rng(3)
    h = np.sqrt(SERIES_H2)
    for x in np.concatenate([rng.uniform(-h, h, 3000), [0.0, np.nextafter(h, 0.0), -np.nextafter(h, 0.0)]]):
        sn, c = _sin_cos(x)
        assert abs(sn - np.sin(x)) <= 2.3e-16 * abs(np.sin(x)) and abs(c - np.cos(x)) <= 1.2e-16
    for x in np.concatenate([rng.uniform(-_ATAN_SERIES_RATIO, _ATAN_SERIES_RATIO, 3000), [0.0, _ATAN_SERIES_RATIO]]):
        for r in (1.0, 7.5, 1e-3):
            assert abs(_angle(x * r, r) - np.arctan2(x * r, r)) <= 2.3e-16 * abs(np.arctan2(x * r, r))
    for y, x in ((0.3, 1.0), (1.0, -2.0), (-0.5, 0.0), (2.0, 1.0)):
        assert _angle(y, x) == np.arctan2(y, x)
    for x in (0.5, h, -h, 1.5):
        assert _sin_cos(x) == (np.sin(x), np.cos(x))
