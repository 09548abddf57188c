"""What decides whether and how long ``gated`` corrects (session-8 mutation review of hybrid/gated_kernel.py).

* ``own_correction``: the filter's own correction rates that the end rule compares ``gated``'s best step with.
  Known answers from the filters' definitions: Madgwick's normalised gradient step turns by 2β rad/s, Mahony's
  proportional term removes the fraction Kp per second; heading only with the magnetometer in use; the EKF and
  ``window`` get none. (The recorded-output and step-reference tests take these rates as given: on their
  inputs the error never reaches the band where Madgwick's or Mahony's rate decides.)
* ``gated_due``: the loop skips the step when it says False, so False must mean the step would change
  nothing, neither the state nor anything in the carry (references, statistics, uncertainties).
Quaternions: scalar first, sensor→ENU; angles rad, variances rad².
"""

import numpy as np
import pytest

from wsnmocap import quaternion as qt
from wsnmocap.filters import EKF, Madgwick, Mahony, layout
from wsnmocap.hybrid import RecoverySettings
from wsnmocap.hybrid import carry as C
from wsnmocap.hybrid.gated_kernel import gated_due, gated_update, own_correction


@pytest.mark.parametrize("use_mag", [True, False])
def test_the_filters_own_correction_rates(use_mag):
    """(turn tilt rad/s, fraction tilt 1/s, turn heading, fraction heading)."""
    mad = Madgwick(beta=0.037, use_mag=use_mag)
    mah = Mahony(kp=0.62, ki=0.01, use_mag=use_mag)
    ekf = EKF()
    heading = 1.0 if use_mag else 0.0
    assert own_correction(mad.kind, mad.params, False) == pytest.approx((2 * 0.037, 0.0, 2 * 0.037 * heading, 0.0), abs=0)
    assert own_correction(mah.kind, mah.params, False) == pytest.approx((0.0, 0.62, 0.0, 0.62 * heading), abs=0)
    assert own_correction(ekf.kind, ekf.params, False) == (0.0, 0.0, 0.0, 0.0)
    for f in (mad, mah, ekf):  # window takes gated's P at the gap as its prior: the fixed cut only
        assert own_correction(f.kind, f.params, True) == (0.0, 0.0, 0.0, 0.0)


def _random_carry(rng, s):
    """A carry in any phase: references set or not, each uncertainty open or closed, any position in a run."""
    carry = np.zeros(C.CARRY_SIZE)
    carry[C.C_PT] = rng.uniform(0.0, 0.1) * (rng.random() < 0.3)
    carry[C.C_PH] = rng.uniform(0.0, 0.1) * (rng.random() < 0.3)
    carry[C.C_REFOK] = float(rng.random() < 0.7)
    carry[C.C_GREF] = 9.81 * rng.uniform(0.97, 1.03)
    carry[C.C_MREF] = 48.0 * rng.uniform(0.97, 1.03)
    carry[C.C_DREF] = rng.uniform(0.3, 1.3)
    carry[C.C_TREF] = min(5.0, abs(np.tan(carry[C.C_DREF])))
    carry[C.C_RUN] = float(rng.integers(0, 40))
    carry[C.C_ACNT] = float(rng.integers(0, 8))
    carry[C.C_AVAR] = rng.uniform(0.0, 0.01)
    carry[C.C_ABAR:C.C_ABAR + 3] = (0.0, 0.0, 1.0) + rng.normal(0.0, 0.05, 3)
    carry[C.C_RINGS:C.C_RINGS + 6 * C.RING] = rng.normal(0.0, 0.5, 6 * C.RING)
    return carry


def _sample(rng, q):
    """One 9-axis sample near what q predicts (acc ~ gravity, mag ~ a field dipping 60°), a row missing now and then."""
    up, north = np.array([0.0, 0.0, 9.81]), 48.0 * np.array([0.0, np.cos(1.05), -np.sin(1.05)])
    r = qt.to_matrix(q).T
    a = r @ up + rng.normal(0.0, 0.3, 3)
    m = r @ north + rng.normal(0.0, 2.0, 3)
    if rng.random() < 0.15:
        a = np.full(3, np.nan)
    if rng.random() < 0.15:
        m = np.full(3, np.nan)
    return rng.normal(0.0, 1.0, 3), a, m


def test_a_step_gated_due_skips_would_have_changed_nothing():
    s = RecoverySettings().as_vector()
    rng = np.random.default_rng(8)
    own = np.array([0.2, 0.0, 0.2, 0.0])
    skipped = 0
    for case in range(3000):
        carry = _random_carry(rng, s)
        if gated_due(carry[C.C_PT], carry[C.C_PH], carry[C.C_RUN], carry[C.C_REFOK]):
            continue
        skipped += 1
        state = np.zeros(layout.STATE_SIZE)
        state[:4] = qt.from_rotvec(rng.normal(0.0, 1.0, 3))
        g, a, m = _sample(rng, state[:4])
        state0, carry0 = state.copy(), carry.copy()
        changed = gated_update(state, carry, s, *g, *a, *m, rng.uniform(0.005, 0.03), own)
        assert not changed, f"case {case}"
        np.testing.assert_array_equal(state, state0, err_msg=f"case {case}")
        np.testing.assert_array_equal(carry, carry0, err_msg=f"case {case}")
    assert skipped > 500  # P closed in ~half the cases, references set in 70 %: most of those are off the stride


@pytest.mark.parametrize("run", range(0, 13))
def test_the_references_are_taken_at_the_first_usable_sample_wherever_it_falls_in_a_run(run):
    """Until the references of |acc|, |mag| and the dip are set (a start without a usable mag row, say), the first
    sample with both rows usable sets them, not the next one on the learning stride."""
    s = RecoverySettings().as_vector()
    rng = np.random.default_rng(run)
    carry = np.zeros(C.CARRY_SIZE)
    carry[C.C_RUN] = float(run)
    state = np.zeros(layout.STATE_SIZE)
    state[:4] = qt.from_rotvec(rng.normal(0.0, 1.0, 3))
    g, a, m = _sample(rng, state[:4])
    a, m = np.nan_to_num(a, nan=1.0), np.nan_to_num(m, nan=20.0)
    assert gated_due(carry[C.C_PT], carry[C.C_PH], carry[C.C_RUN], carry[C.C_REFOK])
    gated_update(state, carry, s, *g, *a, *m, 0.01, np.zeros(4))
    assert carry[C.C_REFOK] != 0.0
    assert carry[C.C_GREF] == pytest.approx(np.linalg.norm(a), rel=1e-14)
    assert carry[C.C_MREF] == pytest.approx(np.linalg.norm(m), rel=1e-14)
    dip = np.arcsin(-(a @ m) / (np.linalg.norm(a) * np.linalg.norm(m)))  # the field below the horizon: positive
    assert carry[C.C_DREF] == pytest.approx(dip, rel=1e-12)


@pytest.mark.parametrize("dip_deg", [60.0, 79.0, 85.0, 89.0])
def test_the_kept_tangent_of_the_dip_reference_is_capped_at_5_for_steep_fields(dip_deg):
    """The heading's tilt term uses min(5, |tan δ_ref|) (carry C_TREF, kept beside the dip reference C_DREF): a
    near-vertical field (high latitudes) must not make it explode."""
    s = RecoverySettings().as_vector()
    dip = np.radians(dip_deg)
    carry = np.zeros(C.CARRY_SIZE)
    state = np.zeros(layout.STATE_SIZE)
    state[0] = 1.0
    a = np.array([0.0, 0.0, 9.81])
    m = 48.0 * np.array([0.0, np.cos(dip), -np.sin(dip)])
    gated_update(state, carry, s, 0.0, 0.0, 0.0, *a, *m, 0.01, np.zeros(4))
    assert carry[C.C_REFOK] != 0.0 and carry[C.C_DREF] == pytest.approx(dip, rel=1e-12)
    assert carry[C.C_TREF] == pytest.approx(min(5.0, abs(np.tan(dip))), rel=1e-12)
