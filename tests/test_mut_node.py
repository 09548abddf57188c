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
