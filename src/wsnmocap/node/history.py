"""What a v2 packet says about the node's orientation: the cumulative value and a short history.

Quaternions are Hamilton, scalar first ``[w, x, y, z]``; the node's cumulative
``Q`` rotates sensor vectors into its power-on frame (see
:mod:`wsnmocap.node.integrator`).

Cumulative value
    ``Q`` at the packet's last sample, four 15-bit components in Q14
    (1.0 = 16384): ``w ≥ 0`` unsigned (0 … 32767), ``x, y, z`` two's
    complement (−16384 … 16383; +1.0, a half turn about an axis, is sent as
    16383): resolution 6.1e-5 per component, about 0.007° of rotation.
    All four are sent (not three and a sign) so that a receiver can check
    ``|Q| = 1``.
History
    ``K`` rotation vectors (rad, body frame) packed into :data:`HISTORY_BITS`
    (76) bits. Entry ``j``
    is the node's rotation over the ``spans[j]`` packets that precede entry
    ``j − 1``, starting from the previous packet's end: with ``E_c`` the end of
    the packet ``c`` packets before this one's predecessor and ``o_j`` the sum
    of the first ``j`` spans, ``h_j = log(Q(E_{o_{j+1}})⁻¹ ⊗ Q(E_{o_j}))``.
    Bits 0–3 hold a base exponent ``e0``; then, per entry, ``exp_bits`` bits
    of exponent offset ``d_j`` and three two's complement mantissas of
    ``m = ⌊(71 − K·exp_bits) / 3K⌋`` bits (x, y, z); the value is
    ``mantissa · 2**(e0 + d_j − 14)`` rad. The mantissa ``−2**(m−1)`` means
    "unknown" (not that many packets since power-on). Bit 75 (kept free by
    every layout; the default uses bits 0–73) set: entry ``j > 0`` is that value
    plus the decoded entry ``j − 1`` times ``spans[j] / spans[j − 1]`` (the
    same rate over its own span), so smooth motion leaves small differences
    and finer steps; the node encodes both ways and keeps the one whose
    chain ends ``Σ_{i≤j} h_i`` read back closer. The packet's own
    rotation is not in the history: the receiver gets it from the packet's
    gyro samples, which the node makes the mean rate of its integrated
    increment (``log(ΔQ) / T``).
Layouts by sequence number
    The spans may alternate by sequence number (:func:`layout_cycle`): the
    packet with sequence number ``seq`` carries layout ``seq mod n``. The
    receiver reads several packets after a gap, so consecutive packets with
    different spans measure different lost ends and, together, reach further
    back than one layout in the same 76 bits. Default :data:`DEFAULT_SPANS`,
    :data:`DEFAULT_EXP_BITS`: even packets 1, 1, 2, 4, 4 (the 12 packets
    before this one's predecessor), odd packets 2, 2, 4, 6, 8 (22).
"""

from __future__ import annotations

import numpy as np

from ..arrays import check_int

__all__ = [
    "Q14",
    "Q14_MAX",
    "HISTORY_BITS",
    "EXPONENT_BITS",
    "mantissa_bits",
    "quat_to_q14",
    "q14_to_quat",
    "encode_history",
    "decode_history",
    "history_step",
    "check_spans",
    "layout_cycle",
    "packet_spans",
    "history_entries",
    "format_layout",
    "DEFAULT_SPANS",
    "DEFAULT_EXP_BITS",
]

#: The v2 history layout, a cycle by sequence number (:func:`layout_cycle`): packets with an even
#: sequence number carry five entries spanning 1, 1, 2, 4 and 4 packets (the 12 packets before the
#: previous one's end), odd ones 2, 2, 4, 6 and 8 (22 packets); each entry a 2-bit exponent offset and three
#: 4-bit mantissas: 4 + 5·(2 + 12) = 74 of the 76 bits. Chosen by leave-one-group-out CV among 22 layouts
#: (one layout for every packet until session 5: 1, 1, 3, 4, 4; benchmarks/v2_fill.py, v2_layout_cv.py;
#: docs/evaluation.md "Wire format v2").
DEFAULT_SPANS = ((1, 1, 2, 4, 4), (2, 2, 4, 6, 8))
DEFAULT_EXP_BITS = 2

Q14 = 1 << 14
#: Largest Q14 ``x, y, z`` component on the wire: 15-bit two's complement (+1.0 is sent as 16383).
#: ``w ≥ 0`` is sent unsigned and reaches 1.0 (16384) exactly.
Q14_MAX = Q14 - 1
#: The history word: 64 bits until the counter went to 24 bits and the orientation to 15 bits per
#: component (8 + 4 bits freed), which buys a fourth mantissa bit per component (docs/evaluation.md).
HISTORY_BITS = 76
EXPONENT_BITS = 4
_EXP_OFFSET = 14


def mantissa_bits(k: int, exp_bits: int = 0) -> int:
    """Bits per component for ``k`` increments in the history word with ``exp_bits`` per-entry exponent bits.

    ``⌊(HISTORY_BITS − 1 − 4 − k·exp_bits) / 3k⌋`` (``⌊(71 − k·exp_bits) / 3k⌋``: the last bit is
    always left for the prediction flag); ValueError when that leaves fewer than 2.
    """
    k = check_int(k, "history length k", lo=1, hi=10)
    exp_bits = check_int(exp_bits, "history exp_bits", lo=0, hi=3)
    m = (HISTORY_BITS - 1 - EXPONENT_BITS - k * exp_bits) // (3 * k)
    if m < 2:
        raise ValueError(f"a history of K = {k} with {exp_bits} exponent bits per entry leaves {m} bits per component")
    return m


def check_spans(spans, k: int) -> np.ndarray:
    """``(k,)`` int64 packet spans of the history entries (``None``: one packet each); ValueError otherwise."""
    if spans is None:
        return np.ones(int(k), dtype=np.int64)
    sp = np.asarray(spans)
    if sp.shape != (int(k),) or not np.issubdtype(sp.dtype, np.integer) or np.any(sp < 1):
        raise ValueError(f"history spans must be {k} positive integers (packets per entry), got {spans!r}")
    return sp.astype(np.int64)


def layout_cycle(spans) -> tuple[tuple[int, ...], ...]:
    """The history layout as a cycle: one tuple of packet spans per sequence number modulo the cycle's length.

    ``spans`` a flat sequence of positive ints is one layout every packet
    carries; a sequence of such sequences alternates by sequence number
    (packet ``seq`` carries layout ``seq mod n``). Every layout of a cycle has
    the same number of entries, and ``n`` divides 2**16 (1, 2, 4, ...), so the
    cycle survives the 16-bit sequence number's wrap. ValueError otherwise.
    """
    items = tuple(spans)
    nested = bool(items) and all(isinstance(x, (tuple, list, np.ndarray)) for x in items)
    cycle = tuple(tuple(int(v) for v in x) for x in items) if nested else (tuple(int(v) for v in items),)
    n = len(cycle)
    if not cycle or not cycle[0] or any(len(c) != len(cycle[0]) for c in cycle) or n & (n - 1):
        raise ValueError(f"history spans must be one layout or a cycle of 1, 2, 4, ... layouts with the same "
                         f"number of entries, got {spans!r}")
    for c in cycle:
        check_spans(c, len(c))
    return cycle


def history_entries(spans) -> int:
    """Entries ``K`` per history of a layout or cycle of layouts (:func:`layout_cycle`)."""
    return len(layout_cycle(spans)[0])


def format_layout(spans) -> str:
    """``1,1,3,4,4`` for one layout, ``1,1,2,4,4 | 1,2,3,6,8 (by sequence number)`` for a cycle."""
    cycle = layout_cycle(spans)
    text = " | ".join(",".join(map(str, sp)) for sp in cycle)
    return text if len(cycle) == 1 else f"{text} (by sequence number)"


def packet_spans(spans, seq: int) -> np.ndarray:
    """``(K,)`` int64 spans the packet with sequence number ``seq`` carries under layout (cycle) ``spans``."""
    cycle = layout_cycle(spans)
    return np.array(cycle[int(seq) % len(cycle)], dtype=np.int64)


def quat_to_q14(q) -> np.ndarray:
    """Unit quaternion(s) ``[w, x, y, z]`` → Q14 int16: ``0 <= w <= 16384``, ``x, y, z`` within −16384 … 16383."""
    a = np.asarray(q, dtype=np.float64)
    a = np.where((a[..., :1] < 0), -a, a)
    out = np.clip(np.rint(a * Q14), -Q14, Q14_MAX)
    out[..., 0] = np.clip(np.rint(a[..., 0] * Q14), 0, Q14)
    return out.astype(np.int16)


def q14_to_quat(v) -> np.ndarray:
    """int16 Q14 components → float64 ``[w, x, y, z]`` (not renormalised, so ``|q|`` can be checked)."""
    return np.asarray(v, dtype=np.float64) / Q14


def history_step(exponent: int) -> float:
    """Quantisation step (rad) of exponent ``e``: ``2**(e − 14)``."""
    return 2.0 ** (int(exponent) - _EXP_OFFSET)


def _needed_exponent(x: float, top: int) -> int:
    e = 0
    while e < 15 and x / history_step(e) > top + 0.5 - 1e-9:
        e += 1
    return e


#: Bit 75 (the word's last) of the word: 0 — every entry is its own value; 1 — entry ``j > 0`` is the difference from
#: the decoded entry ``j − 1`` scaled by ``spans[j] / spans[j − 1]`` (smooth motion: smaller numbers,
#: finer steps). Only when the layout leaves it free (:func:`predict_bit_free`).
PREDICT_BIT = HISTORY_BITS - 1


def predict_bit_free(k: int, exp_bits: int = 0) -> bool:
    """True when the layout's exponents and mantissas leave bit 75 unused (every layout :func:`mantissa_bits` accepts)."""
    return EXPONENT_BITS + int(k) * (int(exp_bits) + 3 * mantissa_bits(k, exp_bits)) <= PREDICT_BIT


def _prediction(prev: np.ndarray, spans, j: int) -> np.ndarray:
    """What entry ``j`` is predicted to be from the decoded entry ``j − 1`` (same rate, its own span)."""
    sp = check_spans(spans, len(spans)) if spans is not None else None
    scale = 1.0 if sp is None else float(sp[j]) / float(sp[j - 1])
    return prev * scale


def _encode_entries(h: np.ndarray, k: int, exp_bits: int, spans, predict: bool) -> tuple[int, np.ndarray]:
    """The word and what a decoder reads back from it (``(k, 3)``, NaN unknown)."""
    m = mantissa_bits(k, exp_bits)
    known = np.all(np.isfinite(h), axis=1)
    top = (1 << (m - 1)) - 1
    # Exponents from open-loop residuals (the decoded values are not known before the exponents are).
    res = h.copy()
    if predict:
        # An entry after an unknown one is sent as its own value (its prediction is 0): its residual is itself.
        res[1:] = h[1:] - np.array([_prediction(h[j - 1], spans, j) if known[j - 1] else np.zeros(3)
                                    for j in range(1, k)]).reshape(-1, 3)
    need = np.array([_needed_exponent(float(np.max(np.abs(r))) if ok and np.all(np.isfinite(r)) else 0.0, top)
                     for r, ok in zip(res, known)])
    span = (1 << exp_bits) - 1
    base = int(max(need[known])) if known.any() else 0
    if exp_bits:
        base = max(int(min(need[known])) if known.any() else 0, base - span)
    offs = np.clip(need - base, 0, span)
    word = base | ((1 << PREDICT_BIT) if predict else 0)
    pos = EXPONENT_BITS
    back = np.full((k, 3), np.nan)
    for j in range(k):
        pred = _prediction(back[j - 1], spans, j) if predict and j > 0 and known[j - 1] else 0.0
        if predict and known[j] and exp_bits:
            # Closed loop: the exponent of what is really left after the decoded prediction.
            offs[j] = min(max(_needed_exponent(float(np.max(np.abs(h[j] - pred))), top) - base, 0), span)
        word |= int(offs[j]) << pos
        pos += exp_bits
        step = history_step(base + int(offs[j]))
        if known[j]:
            mant = np.clip(np.rint((h[j] - pred) / step), -top, top).astype(np.int64)
            back[j] = pred + mant * step
        else:
            mant = [-(1 << (m - 1))] * 3
        for v in mant:
            word |= (int(v) & ((1 << m) - 1)) << pos
            pos += m
    return word, back


def encode_history(increments, k: int, exp_bits: int = 0, spans=None, predict: bool | None = False) -> int:
    """``(k, 3)`` rotation vectors (rad; NaN rows unknown) → the 76-bit history word.

    Bits 0–3: the base exponent ``e0``; then per entry ``exp_bits`` bits of
    exponent offset ``o_j`` (none when 0: one shared exponent) and three
    ``m``-bit mantissas (:func:`mantissa_bits`). Entry ``j`` is
    ``mantissa · 2**(e0 + o_j − 14)`` rad, plus, when bit 75 is set
    (:data:`PREDICT_BIT`), the decoded entry ``j − 1`` times
    ``spans[j] / spans[j − 1]``. Each exponent is the smallest that
    represents the entry's (or, shared, every) known component, rounded to
    nearest; larger values are clipped (over 8 rad per entry: no human motion).
    ``predict``: False — plain entries; True — predicted; None — whichever
    reads back closer to the chain ends ``Σ_{i≤j} h_i`` (what the node would
    do: encode both, keep the better; needs a free bit 75).
    """
    h = np.asarray(increments, dtype=np.float64)
    if h.shape != (k, 3):
        raise ValueError(f"increments must have shape ({k}, 3), got {h.shape}")
    if predict is not False and not predict_bit_free(k, exp_bits):
        raise ValueError(f"a history of K = {k} with {exp_bits} exponent bits per entry leaves no bit for prediction")
    if predict is not None:
        return _encode_entries(h, k, exp_bits, spans, bool(predict))[0]
    known = np.all(np.isfinite(h), axis=1)
    best = None
    for mode in (False, True):
        word, back = _encode_entries(h, k, exp_bits, spans, mode)
        err = float(np.sum((np.cumsum(back[known] - h[known], axis=0)) ** 2)) if known.any() else 0.0
        if best is None or err < best[0]:
            best = (err, word)
    return best[1]


def decode_history(word: int, k: int, exp_bits: int = 0, spans=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The 76-bit history word → ``(k, 3)`` increments (rad; NaN unknown), ``(k,)`` known mask, ``(k,)`` steps (rad)."""
    m = mantissa_bits(k, exp_bits)
    w = check_int(word, "history word", lo=0, hi=(1 << HISTORY_BITS) - 1)
    predict = bool((w >> PREDICT_BIT) & 1) and predict_bit_free(k, exp_bits)
    base = w & ((1 << EXPONENT_BITS) - 1)
    pos = EXPONENT_BITS
    out = np.empty((k, 3))
    known = np.ones(k, dtype=bool)
    steps = np.empty(k)
    for j in range(k):
        off = (w >> pos) & ((1 << exp_bits) - 1)
        pos += exp_bits
        steps[j] = history_step(base + off)
        for a in range(3):
            u = (w >> pos) & ((1 << m) - 1)
            pos += m
            v = u - (1 << m) if u >= (1 << (m - 1)) else u
            known[j] &= v != -(1 << (m - 1))
            out[j, a] = v * steps[j]
        if known[j] and predict and j > 0 and known[j - 1]:
            out[j] += _prediction(out[j - 1], spans, j)
    out[~known] = np.nan
    return out, known, steps
