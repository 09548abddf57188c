"""Mutation review (session 9) of ``gated``'s session-8 step (hybrid/gated_kernel.py: cf83da6, e4763c1).

tests/test_gated_step_reference.py checks the compiled step against a plain NumPy statement from random states.
Its fields are never close to vertical, so the field's horizontal-norm test (session 8: on squares,
``|e_xy|² > 1e-18·|m|²`` for ``|e_xy| > 1e-9·|m|``) was never near its threshold: squaring only one side
(``1e-9·|m|²``, a threshold of 3e-5·|m|) left the suite green. Here the field is steep, its horizontal part
from 1e-10 to 1e-3 of it, and the step must still be the statement's.

The spread of the measured up direction is trusted only after 3 samples of a run, so the tilt waits for them;
but only when the spread counts (``gate_disp`` > 0). The reference test runs the defaults (gate_disp > 0), so
waiting regardless of gate_disp left the suite green; here gate_disp is 0 and the first samples correct.
"""

from __future__ import annotations

import numpy as np

from wsnmocap import quaternion as qt
from wsnmocap.hybrid import RecoverySettings

from test_gated_step_reference import (TOL, UP, assert_kernel_matches_reference, kernel_update, random_case, random_own,
                                      reference_update)


def _steep_field_case(rng):
    """Tilt closed (P_t = 0), heading open, a field whose horizontal part in the earth frame is ``eps``·|m|
    (eps log-uniform 1e-10 … 1e-3) a small angle off north."""
    q = qt.from_rotvec(rng.normal(0.0, 1.5, 3))
    eps = 10.0 ** rng.uniform(-10.0, -3.0)
    psi = rng.uniform(-0.2, 0.2)
    mref = 48.0
    e = mref * np.array([eps * np.sin(psi), eps * np.cos(psi), -np.sqrt(1.0 - eps * eps)])
    m = qt.to_matrix(q).T @ e
    a = qt.to_matrix(q).T @ (9.81 * UP)
    dip = np.arcsin(np.clip(-(a @ m) / (np.linalg.norm(a) * np.linalg.norm(m)), -1.0, 1.0))
    c = {"cnt": 5.0, "avar": 0.0, "pt": 0.0, "ph": rng.uniform(0.05, 0.5) ** 2, "gref": 9.81, "mref": mref,
         "dref": dip, "abar": UP.copy(), "run": 1.0}
    return q, c, np.zeros(3), a, m, 0.02, eps


def test_a_steep_fields_heading_is_corrected_down_to_a_horizontal_part_of_1e_9_of_it():
    # gate_mag 0: the heading noise does not read the dip, whose arcsine near ±90° carries rounding over eps.
    s = RecoverySettings(gate_mag=0.0).as_vector()
    rng = np.random.default_rng(9)
    turned = {"below": 0, "above": 0}
    for case in range(400):
        q, c, g, a, m, dt, eps = _steep_field_case(rng)
        c_ref = dict(c)
        q_ref, changed_ref = reference_update(q.copy(), c_ref, g, a, m, dt, s)
        q_k, c_k, changed = kernel_update(q, c, g, a, m, dt, s)
        assert changed == changed_ref, (case, eps)
        # The heading angle of a horizontal part eps·|m| carries the rotation's rounding (~1e-16·|m|) over eps·|m|.
        np.testing.assert_allclose(q_k, q_ref, rtol=0, atol=TOL + 1e-15 / eps, err_msg=f"q, case {case}")
        np.testing.assert_allclose(c_k["ph"], c_ref["ph"], rtol=TOL, atol=TOL * 1e-3, err_msg=f"ph, case {case}")
        if eps < 1e-9:
            assert not changed, (case, eps)  # no horizontal part to speak of: no heading turn
        turned["below" if eps < 3e-5 else "above"] += changed
    # Fields with a horizontal part between 1e-9 and 3e-5 of them are turned too, not only the flatter ones.
    assert turned["below"] > 100 and turned["above"] > 50, turned


def test_without_gate_disp_the_first_samples_of_a_run_correct_the_tilt_too():
    s = RecoverySettings(gate_disp=0.0).as_vector()
    rng = np.random.default_rng(21)
    early_tilts = 0
    for case in range(600):
        q, c, g, a, m, dt = random_case(rng)
        c["cnt"] = float(rng.integers(0, 3))  # before the spread is trusted
        own = random_own(rng)
        c_k, _ = assert_kernel_matches_reference(q, c, g, a, m, dt, s, own, case)
        early_tilts += c["pt"] > 0.0 and c_k["pt"] < c["pt"]
    assert early_tilts > 200, early_tilts  # P_t shrinks: the tilt was corrected, not kept waiting
