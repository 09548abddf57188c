"""The paper's scenario over wire format v2: ``bridge`` and ``bridge+fill`` rows of ``wsnmocap demo``.

A simulated node runs what a v2 node's firmware runs (:mod:`wsnmocap.node`):
it integrates its own gyro in fixed point at the simulator's rate (the
simulator has no faster internal rate), quantises to the sensors' counts
(:data:`DEMO_FULL_SCALE`: the paper platform's ±250 dps, ±2 g, ±1.3 gauss;
12-bit acc/mag) and sends v2 packets with its Q14 orientation and the default
history (:data:`~wsnmocap.node.DEFAULT_SPANS`, :data:`~wsnmocap.node.DEFAULT_EXP_BITS`).
The bytes are decoded, the lost packets dropped, and
:func:`wsnmocap.hybrid.run_bridged` runs Madgwick over the decoded samples.
A trailing partial packet (the node sends whole packets only) is held from
the last sample. Quaternions are Hamilton, scalar first ``[w, x, y, z]``, sensor→ENU.
"""

from __future__ import annotations

import numpy as np

from ..hybrid import LossTolerantEstimator, NodePackets, run_bridged
from ..hybrid.strategy import FILL, parse_strategy
from ..node import DEFAULT_EXP_BITS, DEFAULT_SPANS, decode_stream, format_layout, node_stream
from ..node.ranges import FullScale

__all__ = ["DEMO_FULL_SCALE", "V2_LABEL", "run_v2_node"]

#: The paper platform's ranges (L3GD20 ±250 dps, LSM303DLHC ±2 g and ±1.3 gauss): the extension stays well inside them.
DEMO_FULL_SCALE = FullScale(gyro=250, acc=2, mag=1.3)

#: What the v2 rows' labels say about the wire path.
V2_LABEL = (f"wire v2: node integrates at the sample rate in fixed point, Q14 orientation, history spans "
            f"{format_layout(DEFAULT_SPANS)} packets, {DEFAULT_EXP_BITS} exponent bits; 12-bit acc/mag, "
            f"±{DEMO_FULL_SCALE.gyro:g} dps, ±{DEMO_FULL_SCALE.acc:g} g")


def _decoded(gyr, acc, mag, rate: float, p: int):
    """Samples ``(M·P, 9)`` (gyr rad/s | acc m/s² | mag µT) and :class:`NodePackets` of a node's v2 bytes, and the saturated count."""
    ns = node_stream(gyr, rate, rate, acc, mag, DEMO_FULL_SCALE)
    d = decode_stream(ns, p, DEFAULT_SPANS, DEFAULT_EXP_BITS)
    pk = NodePackets(np.ones(len(d.q_end), dtype=bool), d.q_end, d.history, d.step, d.spans)
    return d.samples, pk, int(np.count_nonzero(ns.saturated))


def run_v2_node(est: LossTolerantEstimator, strategy: str, gyr, acc, mag, dt: float, received, samples_per_packet: int):
    """Orientation ``(N, 4)`` (scalar first, sensor→ENU) of one node through the v2 path with ``bridge`` / ``bridge+fill``.

    ``est`` a fresh estimator whose strategy is ``hold`` (the bridge driver
    does the rest); ``gyr`` rad/s, ``acc`` m/s², ``mag`` µT ``(N, 3)`` at
    ``1/dt`` Hz; ``received`` ``(N,)`` bool, a packet is lost when any of its
    samples is. Returns the orientations and the saturated-sample count.
    """
    p = int(samples_per_packet)
    n = len(gyr)
    samples, pk, saturated = _decoded(np.asarray(gyr, float), np.asarray(acc, float), np.asarray(mag, float), 1.0 / dt, p)
    m = len(pk.received)
    rec_pk = np.asarray(received, dtype=bool)[: m * p].reshape(m, p).all(axis=1)
    pk = NodePackets(rec_pk, pk.q_end, pk.history, pk.step, pk.spans)
    fill = bool(parse_strategy(strategy) & FILL)
    res, _ = run_bridged(est, samples[:, 0:3], samples[:, 3:6], samples[:, 6:9], dt, pk, p, fill=fill)
    q = np.empty((n, 4))
    q[: m * p] = res.q
    q[m * p:] = res.q[-1]
    return q, saturated
