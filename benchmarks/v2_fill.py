"""Where ``bridge+fill``'s excess error comes from, and what other fills of the same gaps give.

    nice -n 10 .venv/bin/python benchmarks/v2_fill.py [--trials all] [--seeds 5] [--filter madgwick|vqf] \
        [--spans 1,1,2,2,4] [--exp-bits 2] [--history-bits 76]

One process, the real v2 path (``evaluation.packet_v2``), BROAD at 50 Hz,
6-sample packets, ``ge:p=0.028,r=0.25``. For each trial and seed the filter
runs once with ``bridge`` (the fill never changes the filter's run: it only
overwrites the outputs of lost samples afterwards); each fill variant then
rewrites the in-gap outputs of that one run. Reported per BROAD group (mean of
per-trial RMSE, each the mean over seeds, movement mask, as ``eval``): total
RMSE over the same filter's lossless total, and the in-gap RMSE. Variants:

* ``ends-only`` — Hermite between the gap's two exact ends, no history;
* ``fillF`` — ``bridge+fill`` as built, combining the histories of ``F``
  received packets from the first after the gap (``fill_packets``);
* ``exactF`` — the same with every history entry exact (unrounded): what the
  spans' coverage alone gives;
* ``exact-ends`` — Hermite through the node's *exact* orientation at every
  lost packet's end (a perfect history at packet resolution);
* ``fill4-c2>X`` — the four-packet fill with the C2 spline's tangents in
  gaps whose mean speed exceeds X rad/s (built: :data:`wsnmocap.hybrid.bridged.C2_SPEED`),
  ``fill4-noc2`` never;
* ``c2-3``, ``bessel-3`` — the three-packet fill's knots (packet ends) with
  other tangents than the built Hermite's (mean of the neighbouring chord
  rates): a C2 cubic spline through all recovered knots (block-tridiagonal
  solve for the knot rates, each neighbour's rate carried into the knot's
  frame, clamped to the measured rates at the gap's ends), or Bessel
  tangents (chord rates weighted by the other side's length);
* ``true-node`` — the node's own orientation at every lost sample: no
  interpolation error at all, only the pre-gap estimate's error carried
  (what any history could at best give; the rest is lost within-packet motion);
* ``lossless`` — the lossless run's output at the lost samples (for scale).

``--history-bits N`` other than the wire's :data:`wsnmocap.node.HISTORY_BITS`
is a counterfactual: the history words are encoded and decoded at that width
without going through bytes (the packet has no room for them), to measure
what a share of bytes buys (docs/evaluation.md, "What each share of bytes buys").
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np

from wsnmocap import metrics
from wsnmocap import quaternion as qt
from wsnmocap.evaluation.methods import parse_method
from wsnmocap.evaluation.packet_v2 import v2_trial
from wsnmocap.evaluation.runner import loss_seed
from wsnmocap.evaluation.trials import load, resolve_trials
from wsnmocap.hybrid import run_bridged
from wsnmocap.hybrid.bridge import _hermite_segment, c2_knot_rates, fill_gap, packet_increment
from wsnmocap.hybrid.bridged import BridgeCounts, gap_ends, gap_fill
from wsnmocap.loss import inject
from wsnmocap.node import DEFAULT_EXP_BITS, DEFAULT_SPANS, HISTORY_BITS, node_stream
from wsnmocap.node.ranges import EVAL_FULL_SCALE

PROFILE = "ge:p=0.028,r=0.25"
P = 6


def counterfactual_history_bits(bits: int) -> None:
    """Make every v2 evaluation in this process use ``bits``-bit history words, bypassing the wire.

    Only for measuring what a wider (or narrower) history would buy; the
    samples, cumulative orientations (Q14) and decoding are otherwise those of
    the real path.
    """
    from wsnmocap.evaluation import packet_v2
    from wsnmocap.node import history as hm
    from wsnmocap.node.roundtrip import DecodedStream
    from wsnmocap.node.wire_v2 import history_increments

    hm.HISTORY_BITS, hm.PREDICT_BIT = int(bits), int(bits) - 1

    def decode_stream(ns, p, spans, exp_bits):
        spans = np.array([int(x) for x in spans])
        k, m = len(spans), ns.counts.shape[0] // p
        ends = hm.q14_to_quat(hm.quat_to_q14(ns.q[p - 1: m * p: p]))
        inc = history_increments(ends, spans)
        hist, step = np.empty((m, k, 3)), np.empty((m, k))
        for i in range(m):
            hist[i], _, step[i] = hm.decode_history(hm.encode_history(inc[i], k, exp_bits, spans, None), k, exp_bits, spans)
        fs = ns.full_scale
        samples = ns.counts[:m * p].astype(np.float64) * np.array(fs.gyr_lsb + fs.acc_lsb + fs.mag_lsb)
        return DecodedStream(samples, ends, hist, step, 0)

    packet_v2.decode_stream = decode_stream


@dataclasses.dataclass
class Gap:
    pre: int        # last received packet before the gap
    post: int       # first received packet after it
    q_pre: np.ndarray  # estimate at the last received sample


def _gaps(rec_pk, q):
    out, last = [], None
    for i in np.flatnonzero(rec_pk):
        if last is not None and i > last + 1 and np.all(np.isfinite(q[(last + 1) * P - 1])):
            out.append(Gap(int(last), int(i), q[(last + 1) * P - 1].copy()))
        last = i
    return out


def _node_last(ctx, g):
    pk, gyr, dt = ctx["packets"], ctx["gyr"], ctx["dt"]
    return qt.multiply(pk.q_end[g.post], qt.conjugate(packet_increment(gyr[g.post * P:(g.post + 1) * P], dt)))


def fill_library(ctx, g, fill_packets=1, packets=None, **kw):
    """What ``bridge+fill`` writes (:func:`wsnmocap.hybrid.bridged.gap_fill`; ``kw``: its ``c2_speed``), estimate level."""
    pk = ctx["packets"] if packets is None else packets
    return gap_fill(pk, ctx["gyr"], ctx["dt"], P, g.pre, g.post, g.q_pre, _node_last(ctx, g), BridgeCounts(),
                     np.zeros(3), fill_packets, **kw)


def _exact_packets(ctx):
    """The same packets with every history entry exact (no rounding): what coverage alone gives."""
    if "exact_pk" not in ctx:
        pk, nq = ctx["packets"], ctx["node_q"]
        offs = pk.span_offsets()
        ends = nq[P - 1::P][:pk.received.size]
        h = np.full(pk.history.shape, np.nan)
        for j in range(offs.size - 1):
            i = np.arange(1 + offs[j + 1], pk.received.size)
            h[i, j] = qt.as_rotvec(qt.multiply(qt.conjugate(ends[i - 1 - offs[j + 1]]), ends[i - 1 - offs[j]]))
        ctx["exact_pk"] = dataclasses.replace(pk, history=h, step=np.full(pk.step.shape, 1e-9),
                                              q_end=np.where(pk.received[:, None], ends, np.nan))
    return ctx["exact_pk"]


def _node_fill(fn):
    """A node-level fill ``(ctx, gap) -> (L·P, 4)`` turned into estimates (pre-gap estimate × node increment)."""
    def apply(ctx, g):
        node = fn(ctx, g)
        base = qt.multiply(g.q_pre, qt.conjugate(qt.normalize(ctx["packets"].q_end[g.pre])))
        return qt.normalize(qt.multiply(np.broadcast_to(base, node.shape), node))
    return apply


def fill_exact_ends(ctx, g):
    nq, gyr, dt = ctx["node_q"], ctx["gyr"], ctx["dt"]
    return fill_gap(nq[np.arange(g.pre, g.post) * P + P - 1], gyr[(g.pre + 1) * P - 1], gyr[g.post * P], P, dt)


def fill_ends_only(ctx, g):
    ends = np.full((g.post - g.pre, 4), np.nan)
    ends[0], ends[-1] = qt.normalize(ctx["packets"].q_end[g.pre]), _node_last(ctx, g)
    return fill_gap(ends, ctx["gyr"][(g.pre + 1) * P - 1], ctx["gyr"][g.post * P], P, ctx["dt"])


def _knots(ctx, g, fill_packets=3):
    """The packet ends ``bridge+fill`` recovers for gap ``g`` (rows 0..L, NaN unrecovered)."""
    return gap_ends(ctx["packets"], g.pre, g.post, _node_last(ctx, g), BridgeCounts(), fill_packets)


def fill_tangents(ctx, g, kind):
    """Node orientation in the gap through the three-packet knots with ``kind`` tangents (``c2``, ``bessel``)."""
    ends, dt = _knots(ctx, g), ctx["dt"]
    w0, w1 = ctx["gyr"][(g.pre + 1) * P - 1], ctx["gyr"][g.post * P]
    known = np.flatnonzero(np.all(np.isfinite(ends), axis=1))
    t = known * P * dt
    if kind == "c2":
        rates = c2_knot_rates(ends[known], t, w0, w1)
    else:
        rates = [w0]
        for a, i, b in zip(known[:-2], known[1:-1], known[2:]):
            h0, h1 = (i - a) * P * dt, (b - i) * P * dt
            back = qt.as_rotvec(qt.multiply(qt.conjugate(ends[a]), ends[i])) / h0
            fwd = qt.as_rotvec(qt.multiply(qt.conjugate(ends[i]), ends[b])) / h1
            rates.append((h1 * back + h0 * fwd) / (h0 + h1))
        rates.append(w1)
    out = np.empty(((ends.shape[0] - 1) * P, 4))
    for j, (a, b) in enumerate(zip(known[:-1], known[1:])):
        n = (b - a) * P
        out[a * P:b * P] = _hermite_segment(ends[a], ends[b], rates[j], rates[j + 1], n * dt, np.arange(1, n + 1) / n)
    return out


VARIANTS = {
    "ends-only": _node_fill(fill_ends_only),
    "fill1": lambda c, g: fill_library(c, g, 1),
    "fill2": lambda c, g: fill_library(c, g, 2),
    "fill3": lambda c, g: fill_library(c, g, 3),
    "fill4": lambda c, g: fill_library(c, g, 4),
    "fill5": lambda c, g: fill_library(c, g, 5),
    "fill6": lambda c, g: fill_library(c, g, 6),
    "exact1": lambda c, g: fill_library(c, g, 1, _exact_packets(c)),
    "exact3": lambda c, g: fill_library(c, g, 3, _exact_packets(c)),
    "exact-ends": _node_fill(fill_exact_ends),
    "c2-3": _node_fill(lambda c, g: fill_tangents(c, g, "c2")),
    "fill4-noc2": lambda c, g: fill_library(c, g, 4, c2_speed=None),
    **{f"fill4-c2>{v:g}": (lambda v: lambda c, g: fill_library(c, g, 4, c2_speed=v))(v) for v in (0.0, 1.0, 2.0, 4.0, 8.0)},
    "bessel-3": _node_fill(lambda c, g: fill_tangents(c, g, "bessel")),
    "true-node": _node_fill(lambda c, g: c["node_q"][(g.pre + 1) * P:g.post * P]),
}


def _apply(ctx, q_bridge, gaps, fn):
    q = q_bridge.copy()
    for g in gaps:
        q[(g.pre + 1) * P:g.post * P] = fn(ctx, g)
    return q


#: Variants whose fill reads no history: measured once per trial and seed, whatever the layouts.
LAYOUT_FREE = ("ends-only", "exact-ends", "true-node")


def parse_layouts(text: str) -> list:
    """``"1,1,3,4,4;1,1,3,4,4/2,4,6,8,8"`` → layouts, each a cycle of span tuples (``/``: by sequence number)."""
    return [tuple(tuple(int(x) for x in part.split(",")) for part in lay.split("/")) for lay in text.split(";")]


def layout_label(cycle) -> str:
    return "/".join(",".join(map(str, sp)) for sp in cycle)


def node_truth(src):
    """The node's own stream of trial ``src`` at 50 Hz (its cumulative orientation ``q`` is what a fill should give)."""
    native = src.read()
    full = load(src, 50.0)
    return node_stream(native.gyr, float(native.rate), float(full.rate), full.acc, full.mag, EVAL_FULL_SCALE)


def one_trial(src, method, seeds, layouts=(DEFAULT_SPANS,), exp_bits=DEFAULT_EXP_BITS):
    """Per variant (suffixed ``@layout`` when several layouts are measured) the mean over seeds of (total, in-gap) RMSE."""
    layouts = [tuple(x) if isinstance(x[0], tuple) else (tuple(x),) for x in layouts]
    per_layout = {layout_label(c): v2_trial(src, 50.0, P, c, exp_bits) for c in layouts}
    v2 = next(iter(per_layout.values()))
    tr = v2.trial
    ns = node_truth(src)
    n = len(tr.gyr)
    dt = 1.0 / float(tr.rate)
    mask = np.asarray(tr.movement, dtype=bool)
    q_ll = method.replace(strategy="hold").build().run(tr.gyr, tr.acc, tr.mag, dt=dt).q
    e_ll = metrics.orientation_error(q_ll, tr.quat_ref).total
    many = len(per_layout) > 1
    rows = []
    for seed in seeds:
        loss = inject(n, PROFILE, seed=loss_seed(seed, src.name, PROFILE), samples_per_packet=P)
        rec = loss.sample_received
        rec_pk = rec.reshape(-1, P).all(axis=1)
        pk = dataclasses.replace(v2.packets, received=rec_pk)
        res, _ = run_bridged(method.replace(strategy="hold").build(), tr.gyr, tr.acc, tr.mag, dt, pk, P, fill=False)
        gaps = _gaps(rec_pk, res.q)
        gap = ~rec
        r = {"lossless": (metrics.rmse_deg(e_ll, mask), metrics.rmse_deg(e_ll, mask & gap)),
             "ll_total": metrics.rmse_deg(e_ll, mask)}
        for lab, lv2 in per_layout.items():
            ctx = {"packets": dataclasses.replace(lv2.packets, received=rec_pk), "gyr": tr.gyr, "dt": dt,
                   "rec_pk": rec_pk, "node_q": ns.q[:n]}
            for name, fn in VARIANTS.items():
                if name in LAYOUT_FREE and lab != next(iter(per_layout)):
                    continue
                q = _apply(ctx, res.q, gaps, fn)
                e = metrics.orientation_error(q, tr.quat_ref).total
                key = name if not many or name in LAYOUT_FREE else f"{name}@{lab}"
                r[key] = (metrics.rmse_deg(e, mask), metrics.rmse_deg(e, mask & gap))
        rows.append(r)
    keys = [k for k in rows[0] if k != "ll_total"]
    return {k: np.nanmean([x[k] for x in rows], axis=0) for k in keys}, float(np.mean([x["ll_total"] for x in rows]))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--trials", default="all")
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--filter", default="madgwick")
    ap.add_argument("--beta", type=float, default=None)
    ap.add_argument("--spans", default=layout_label(DEFAULT_SPANS if isinstance(DEFAULT_SPANS[0], tuple) else (DEFAULT_SPANS,)),
                    help="history layouts, ';'-separated: packets per entry joined by ',', a cycle by sequence number "
                         "joined by '/' (e.g. 1,1,3,4,4/2,4,6,8,8)")
    ap.add_argument("--exp-bits", type=int, default=DEFAULT_EXP_BITS)
    ap.add_argument("--history-bits", type=int, default=HISTORY_BITS,
                    help="history word width; other than the wire's: a counterfactual that bypasses the bytes")
    ap.add_argument("--variants", default=None, help="comma-separated subset of the fill variants")
    a = ap.parse_args()
    if a.history_bits != HISTORY_BITS:
        counterfactual_history_bits(a.history_bits)
    if a.variants:
        for name in [v for v in VARIANTS if v not in a.variants.split(",")]:
            VARIANTS.pop(name)
    opts = {"madgwick": {"beta": a.beta}} if a.beta is not None else None
    method = parse_method(f"hold@{a.filter}", filter_options=opts)
    per = {}
    t0 = time.time()
    for src in resolve_trials(a.trials):
        r, ll = one_trial(src, method, range(a.seeds), parse_layouts(a.spans), a.exp_bits)
        per[src.name] = (src.groups, r, ll)
        print(f"{src.name:38s} ll {ll:5.2f} | " + " ".join(f"{k} {v[0]:5.2f}/{v[1]:5.2f}" for k, v in r.items()),
              flush=True)
    groups = []
    for gs, _, _ in per.values():
        groups += [g for g in gs if g not in groups]
    keys = list(next(iter(per.values()))[1])
    print(f"\n{a.filter}, spans {a.spans}, exp bits {a.exp_bits}, {a.history_bits}-bit history: group | lossless total° | " + " | ".join(f"{k} total× (gap°)" for k in keys[1:]))
    for grp in groups:
        mem = [v for v in per.values() if grp in v[0]]
        ll = np.mean([v[2] for v in mem])
        cells = []
        for k in keys[1:]:
            tot = np.mean([v[1][k][0] for v in mem])
            gp = np.mean([v[1][k][1] for v in mem])
            cells.append(f"{tot / ll:.3f} ({gp:.2f})")
        print(f"| {grp} | {ll:.2f} | " + " | ".join(cells) + " |")
    print(f"elapsed {time.time() - t0:.0f} s")


if __name__ == "__main__":
    main()
