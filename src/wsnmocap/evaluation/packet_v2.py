"""``--packet-format v2``: an evaluation cell through the real v2 path.

Node integration at the trial's native rate (fixed point,
:mod:`wsnmocap.node`) → v2 packets → bytes → loss of whole packets → decode →
estimator (``hold``/any receiver-side strategy on the decoded samples, or
``bridge`` / ``bridge+fill`` with the node's values). The node's full-scale
settings are :data:`wsnmocap.node.ranges.EVAL_FULL_SCALE` (they fit every
BROAD trial); saturated samples are counted in each cell's record.
Quaternions are Hamilton, scalar first, sensor→ENU.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from ..hybrid import NodePackets, run_bridged
from ..hybrid.strategy import BRIDGE, FILL, parse_strategy
from ..node import DEFAULT_EXP_BITS, DEFAULT_SPANS, decode_stream, node_stream
from ..node.history import layout_cycle
from ..node.ranges import EVAL_FULL_SCALE, FullScale
from .trials import load, rate_key

__all__ = ["PACKET_FORMATS", "V2Samples", "decode_v2_samples", "V2Trial", "v2_trial", "run_v2"]

#: ``v1``: the trial's float samples as before (the paper's raw format carries them losslessly
#: enough that the evaluation never quantised them); ``v2``: the real v2 path.
PACKET_FORMATS = ("v1", "v2")


@dataclass(frozen=True, eq=False)
class V2Trial:
    """A trial as a receiver decodes it from v2 packets (samples of whole packets only)."""

    trial: object
    packets: NodePackets
    n_saturated: int
    native_saturated: int
    n_bytes: int


@dataclass(frozen=True, eq=False)
class V2Samples:
    """What a receiver decodes from a node's v2 packets: ``samples`` (M·P, 9) gyr rad/s | acc m/s² | mag µT
    (sensor frame), the packets' node-side orientations (scalar first, sensor → ENU) and history, the
    node's saturation flags per output sample and count at the native rate, and the bytes sent."""

    samples: np.ndarray
    packets: NodePackets
    saturated: np.ndarray
    native_saturated: int
    n_bytes: int


def decode_v2_samples(gyr_native, native_rate: float, rate: float, acc, mag, samples_per_packet: int,
                      spans=DEFAULT_SPANS, exp_bits: int = DEFAULT_EXP_BITS,
                      full_scale: FullScale = EVAL_FULL_SCALE) -> V2Samples:
    """Arrays through node integration → v2 packets → bytes → decode (every packet marked received).

    ``gyr_native`` (rad/s) at ``native_rate`` Hz is integrated on the node;
    ``acc`` (m/s²) and ``mag`` (µT) are at the output ``rate`` Hz; ``spans``
    and ``exp_bits`` the history layout (:mod:`wsnmocap.node.history`; ``spans`` one layout or a cycle
    of layouts by sequence number, :func:`~wsnmocap.node.history.layout_cycle`).
    """
    spans = layout_cycle(spans)
    ns = node_stream(gyr_native, float(native_rate), float(rate), acc, mag, full_scale)
    d = decode_stream(ns, samples_per_packet, spans, exp_bits)
    pk = NodePackets(np.ones(len(d.q_end), dtype=bool), d.q_end, d.history, d.step, d.spans)
    return V2Samples(d.samples, pk, ns.saturated, ns.native_saturated, d.n_bytes)


_CACHE: dict = {}
_CACHE_MAX = 4


def v2_trial(source, rate, samples_per_packet: int, spans=DEFAULT_SPANS, exp_bits: int = DEFAULT_EXP_BITS,
             full_scale: FullScale = EVAL_FULL_SCALE) -> V2Trial:
    """The trial of ``source`` at ``rate`` Hz through node → encode → decode (cached per process).

    ``spans`` and ``exp_bits``: the history layout (:mod:`wsnmocap.node.history`).
    """
    spans = layout_cycle(spans)
    key = (source.identity, rate_key(rate), int(samples_per_packet), spans, int(exp_bits), full_scale)
    hit = _CACHE.get(key)
    if hit is not None:
        return hit
    native = source.read()
    trial = load(source, rate)
    dec = decode_v2_samples(native.gyr, float(native.rate), float(trial.rate), trial.acc, trial.mag,
                            samples_per_packet, spans, exp_bits, full_scale)
    si, pk, p, m = dec.samples, dec.packets, int(samples_per_packet), len(dec.packets.received)
    n = m * p
    cut = {"gyr": si[:, 0:3], "acc": si[:, 3:6], "mag": si[:, 6:9], "quat_ref": trial.quat_ref[:n], "movement": trial.movement[:n]}
    names = {f.name for f in dataclasses.fields(trial)}
    for extra in ("pos", "t"):
        if extra in names and getattr(trial, extra) is not None:
            cut[extra] = getattr(trial, extra)[:n]
    out = V2Trial(dataclasses.replace(trial, **cut), pk, int(np.count_nonzero(dec.saturated[:n])), dec.native_saturated,
                  dec.n_bytes)
    if len(_CACHE) >= _CACHE_MAX:
        _CACHE.pop(next(iter(_CACHE)))
    _CACHE[key] = out
    return out


def run_v2(method, v2: V2Trial, received_samples, samples_per_packet: int):
    """Run ``method`` on the decoded v2 samples of the received packets; ``(RecoveryResult, counts dict)``."""
    p = int(samples_per_packet)
    rec = np.asarray(received_samples, dtype=bool)
    rec_pk = rec.reshape(-1, p).all(axis=1)
    flags = parse_strategy(method.strategy)
    t = v2.trial
    dt = 1.0 / float(t.rate)
    if not flags & BRIDGE:
        res = method.build().run(t.gyr, t.acc, t.mag, dt=dt, received=np.repeat(rec_pk, p))
        return res, {}
    pk = dataclasses.replace(v2.packets, received=rec_pk)
    base = method.replace(strategy="hold", settings=method.settings)
    res, counts = run_bridged(base.build(), t.gyr, t.acc, t.mag, dt, pk, p, fill=bool(flags & FILL))
    return res, counts.to_dict()
