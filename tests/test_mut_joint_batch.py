"""JointBank against an independent zero-order-hold reference (mutation review).

tests/test_joint_batch.py compares the bank with the receiver, which now uses the same bank
(``JointBank.evaluate``): a mistake in how ``_evaluate`` pairs rows is then on both sides. Mutations
that left it green: the parent row of each ISB row taken strictly before the child's time (``searchsorted``
side "left"), and the child rows taken from the start of the span instead of its last ``k`` rows (they
differ when child rows older than the parent's first are skipped). Here the expected rows are computed
with NumPy: each child row after the joint's last time and up to both tracks' newest time, paired with
the parent's newest row at or before it. Quaternions: Hamilton, scalar first, segment→ENU; angles rad.
"""

from pathlib import Path

import numpy as np

from wsnmocap import joints as jt
from wsnmocap.calibration.bodyfile import live_convention_of
from wsnmocap.streaming import load_body
from wsnmocap.streaming.joint_batch import JointBank

DOCS = Path(__file__).resolve().parents[1] / "docs"


def _reference(packets, conv):
    """Rows of joint parent(0)→child(1) after each packet, by zero-order hold; one dict of arrays."""
    seen = {0: [], 1: []}
    last = -np.inf
    rows = {k: [] for k in ("t", "angle", "pitch", "gap", "isb")}
    for seg, t, q, gap in packets:
        seen[seg].append((t, q, gap))
        if not seen[0] or not seen[1]:
            continue
        tp, qp, gp = (np.concatenate(x) for x in zip(*seen[0]))
        tc, qc, gc = (np.concatenate(x) for x in zip(*seen[1]))
        bound = min(tp[-1], tc[-1])
        for k in np.flatnonzero((tc > last) & (tc <= bound)):
            ip = np.flatnonzero(tp <= tc[k])
            if ip.size == 0:
                continue
            i = ip[-1]
            pp, pc = np.empty(1), np.empty(1)
            jt.pitch_rows(qp[i:i + 1], pp)
            jt.pitch_rows(qc[k:k + 1], pc)
            rows["t"].append(tc[k])
            rows["angle"].append(jt.relative_rotation_angle(qp[i], qc[k]))
            rows["pitch"].append(pc[0] - pp[0])
            rows["gap"].append(gc[k] or gp[i])
            rows["isb"].append(conv.rows(qp[i:i + 1], qc[k:k + 1])[0])
        if np.any((tc > last) & (tc <= bound)):
            last = tc[(tc <= bound)][-1]
    return {k: np.array(v) for k, v in rows.items()}


def test_joint_rows_pair_each_child_row_with_the_parents_newest_row_at_or_before_it():
    body = load_body(DOCS / "body-arm-model.toml")
    joint = next(j for j in body.joints if (j.parent, j.child) == ("humerus", "forearm"))
    conv = live_convention_of(body.biomechanics, joint)
    assert conv is not None
    rng = np.random.default_rng(6)
    P = 4
    # The child starts first (its first rows have no parent yet); many rows share a time with a parent row.
    starts = [(1, 0.0), (0, 2.0), (1, 4.0), (0, 6.0), (0, 10.0), (1, 8.0), (1, 12.0), (0, 14.0), (1, 16.5), (0, 18.0)]
    packets = []
    for seg, t0 in starts:
        q = rng.normal(size=(P, 4))
        q /= np.linalg.norm(q, axis=1, keepdims=True)
        packets.append((seg, t0 + np.arange(P, dtype=float), q, rng.random(P) < 0.2))
    bank = JointBank(["humerus", "forearm"], [joint], 1000, conventions={joint.name: conv})
    n = np.array([0] + [P] * len(packets)).cumsum()
    got = bank.update([s for s, *_ in packets], [0] * len(packets), n, np.concatenate([p[1] for p in packets]),
                      np.concatenate([p[2] for p in packets]), np.concatenate([p[3] for p in packets]), 1.0)
    (u,) = got.updates()
    ref = _reference(packets, conv)
    assert len(ref["t"]) == 18 and len(u) == len(ref["t"])  # child rows 0, 1 have no parent row before them
    np.testing.assert_array_equal(u.t, ref["t"])
    np.testing.assert_array_equal(u.in_gap, ref["gap"])
    np.testing.assert_allclose(u.angle_rad, ref["angle"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(u.pitch_difference_rad, ref["pitch"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(u.isb_rad, ref["isb"], rtol=0, atol=1e-12)
