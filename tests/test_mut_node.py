"""node.decode_stream against its inputs (mutation review): the decoded samples are the counts times each
sensor's own LSB. Mutation: the LSB vector was built in another sensor order (the gyro scaled by the acc's
LSB, ...), which the existing tests, comparing only the packets' orientations, did not notice.
Quaternions: Hamilton, scalar first, sensor→the node's power-on frame.
"""

import numpy as np

from wsnmocap import quaternion as qt
from wsnmocap.node import DEFAULT_EXP_BITS, DEFAULT_SPANS, decode_stream, node_stream
from wsnmocap.node.ranges import EVAL_FULL_SCALE
from wsnmocap.resample import new_sample_times

NATIVE, RATE, P = 300.0, 50.0, 5


def _stream(seconds=3.0, seed=2):
    rng = np.random.default_rng(seed)
    t = np.arange(int(seconds * NATIVE)) / NATIVE
    gyr = np.c_[2.0 * np.sin(3 * t), -1.5 * np.cos(2 * t), 0.7 + 0.0 * t]
    m = new_sample_times(t, RATE).size
    acc = np.array([0.5, -0.3, 9.81]) + rng.normal(0.0, 2.0, (m, 3))
    mag = np.array([20.0, 5.0, -40.0]) + rng.normal(0.0, 5.0, (m, 3))
    return node_stream(gyr, NATIVE, RATE, acc, mag, EVAL_FULL_SCALE)


def test_decoded_samples_are_the_counts_times_each_sensors_lsb():
    ns = _stream()
    d = decode_stream(ns, P, DEFAULT_SPANS, DEFAULT_EXP_BITS)
    fs = EVAL_FULL_SCALE
    n = d.samples.shape[0]
    assert n == (len(ns.counts) // P) * P and d.q_end.shape == (n // P, 4)
    lsb = np.concatenate([fs.gyr_lsb, fs.acc_lsb, fs.mag_lsb])
    assert len(set(np.round(np.log10(lsb), 6))) >= 2  # the sensors' LSBs differ: an order mix-up shows
    np.testing.assert_array_equal(d.samples, ns.counts[:n].astype(np.float64) * lsb)
    # Each packet's orientation is the node's at its last sample, to the wire's Q14 rounding.
    assert np.degrees(qt.angle_between(d.q_end, ns.q[P - 1:n:P])).max() < 0.02


def test_decoded_history_is_the_nodes_rotation_over_each_span_within_its_step():
    """Entry ``j`` of packet ``i``'s history is ``log(Q(E_{o_{j+1}})⁻¹ ⊗ Q(E_{o_j}))`` (node/history.py), with
    ``E_c`` the end of packet ``i − 1 − c`` and ``o_j`` the sum of the first ``j`` spans; decoded, it is within
    its quantisation step of that (NaN while the node has not sent that many packets). Mutation: the history
    was decoded with the spans in reverse order (the differential entries scaled by the wrong span ratios)."""
    ns = _stream(seconds=4.0, seed=3)
    d = decode_stream(ns, P, DEFAULT_SPANS, DEFAULT_EXP_BITS)
    checked = 0
    for i in range(d.history.shape[0]):
        o = np.concatenate([[0], np.cumsum(d.spans[i])])  # the packet's own layout (a cycle alternates them)
        for j in range(d.spans.shape[1]):
            far = i - o[j + 1]  # the packet whose end starts the span
            if far < 1:
                continue
            q_from, q_to = ns.q[far * P - 1], ns.q[(i - o[j]) * P - 1]
            truth = qt.as_rotvec(qt.multiply(qt.conjugate(q_from), q_to))
            assert np.all(np.abs(d.history[i, j] - truth) <= d.step[i, j] + 1e-9), (i, j)
            checked += 1
    assert checked > 150
