"""Bridging and filling gaps with the node's own integrated orientation (wire format v2).

Quaternions are Hamilton, scalar first ``[w, x, y, z]``. ``q`` (an estimate)
rotates sensor vectors into the earth frame; ``Q`` (the node's cumulative
gyro integral) into the node's power-on frame. Both move by the same body-frame
increments, so across a gap ``q_after = q_before ⊗ Q_before⁻¹ ⊗ Q_after``: only
the node's *increment* over the gap is used, whatever its start frame and
however far its uncorrected bias has drifted since power-on (the bias costs
``b·T`` for a gap of ``T`` s, not ``b·t`` since power-on).

Everything here is independent of the fusion filter: :func:`bridge_orientation`
takes the pre-gap orientation and the node's values; :func:`recover_ends` and
:func:`fill_gap` rebuild the node's orientation inside a gap from the history
(:mod:`wsnmocap.node.history`), corrected by the exact cumulative value at both
ends. The estimator-level driver is :func:`wsnmocap.hybrid.bridged.run_bridged`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import quaternion as qt

__all__ = ["bridge_orientation", "packet_increment", "EndRecovery", "recover_ends", "fill_gap", "closure_tolerance",
           "solve_ends", "c2_knot_rates"]


def bridge_orientation(q_before, node_before, node_after, bias=None, duration: float = 0.0) -> np.ndarray:
    """``q_before ⊗ node_before⁻¹ ⊗ node_after ⊗ exp(−bias·duration)``: the estimate carried across a gap.

    ``q_before`` the estimate at the last sample before the gap (any earth
    frame), ``node_before`` / ``node_after`` the node's cumulative orientation
    at that sample and at the target sample, all ``(4,)`` scalar first. The
    node integrates uncorrected gyro; ``bias`` (rad/s, sensor frame), the
    receiver filter's own gyro-bias estimate if it has one, removes
    ``bias·duration`` (s) from the increment (exact for a constant bias when
    the motion's axis is fixed, first order otherwise).
    """
    inc = qt.multiply(qt.conjugate(qt.normalize(node_before)), qt.normalize(node_after))
    if bias is not None and duration and np.any(bias):
        inc = qt.multiply(inc, qt.from_rotvec(-np.asarray(bias, dtype=np.float64) * float(duration)))
    return qt.normalize(qt.multiply(q_before, inc))


def packet_increment(gyr, dt: float) -> np.ndarray:
    """The rotation ``(4,)`` a packet's gyro samples ``(P, 3)`` rad/s integrate to over ``dt`` s each."""
    q = np.array([1.0, 0.0, 0.0, 0.0])
    for d in qt.from_rotvec(np.asarray(gyr, dtype=np.float64) * dt):
        q = qt.multiply(q, d)
    return qt.normalize(q)


def closure_tolerance(steps) -> float:
    """Largest plausible closure error (rad) of a chain of history increments with these quantisation steps (rad).

    Each component is rounded to ``step/2``, so one increment is off by at most
    ``step·√3/2``; 2e-3 rad covers the two Q14 cumulative values and the
    packet's own gyro counts.
    """
    return 2e-3 + float(np.sum(steps)) * 0.8660254037844386 * 1.05


@dataclass(frozen=True)
class EndRecovery:
    """The node's orientation at the end of each packet of a gap.

    ends : (L + 1, 4)
        Node orientation at the end of the last packet before the gap (row 0,
        exact) and of each lost packet; NaN rows were not recovered.
    recovered : int
        Lost packet ends the history gave (``min(L, K + 1)``), 0 when ignored.
    closed : bool
        The chain reached the pre-gap cumulative value (``L ≤ K``) and was corrected to it.
    inconsistent : bool
        The chain contradicted the pre-gap value by more than
        :func:`closure_tolerance`: the history was ignored (counted by the caller).
    """

    ends: np.ndarray
    recovered: int
    closed: bool
    inconsistent: bool


def recover_ends(node_before, node_last, history, known, step, lost: int, spans=None, older=None) -> EndRecovery:
    """Node orientation at every lost packet's end, from the first packet after the gap.

    ``node_before`` the cumulative value at the end of the last packet before
    the gap; ``node_last`` the orientation at the end of the last lost packet
    (the post-gap packet's cumulative value times the inverse of its own gyro
    increment); ``history`` ``(K, 3)`` rotation vectors (rad), entry ``j``
    the rotation over the ``spans[j]`` packets before the previous entries
    (all spans 1 by default), ``known`` ``(K,)``; ``lost`` packets ``L >= 1``;
    ``older`` ``(C + 1, 4)`` the cumulative values of received packets further
    back (row ``c``: the end ``c`` packets before the last lost one; NaN
    unknown), for a span that reaches past the gap's start. When the chain
    reaches a known end it is checked against it and its residual is spread
    over the chain (the exact value at both ends corrects the rounding); a
    residual beyond :func:`closure_tolerance` means a corrupt or reset
    history: it is ignored.
    """
    h = np.asarray(history, dtype=np.float64)
    k = h.shape[0]
    sp = np.ones(k, dtype=np.int64) if spans is None else np.asarray(spans, dtype=np.int64)
    ends = np.full((lost + 1, 4), np.nan)
    ends[0] = qt.normalize(node_before)
    ends[lost] = qt.normalize(node_last)
    chain = [(0, ends[lost])]  # (offset back from the last lost end, orientation)
    target = None
    for j in range(k):
        if not known[j]:
            break
        c = chain[-1][0] + int(sp[j])
        q = qt.multiply(chain[-1][1], qt.conjugate(qt.from_rotvec(h[j])))
        if c < lost:
            chain.append((c, q))
            continue
        ref = ends[0] if c == lost else (older[c] if older is not None and c < len(older) else None)
        if ref is not None and np.all(np.isfinite(ref)):
            target = (c, q, qt.normalize(ref), j + 1)
        break
    if target is not None:
        c_end, q_end, ref, used = target
        resid = qt.as_rotvec(qt.multiply(qt.conjugate(q_end), ref))
        if np.linalg.norm(resid) > closure_tolerance(np.broadcast_to(np.asarray(step, dtype=np.float64), (k,))[:used]):
            return EndRecovery(ends, 0, False, True)
        for c, q in chain[1:]:
            ends[lost - c] = qt.normalize(qt.multiply(q, qt.from_rotvec(resid * (c / c_end))))
        return EndRecovery(ends, len(chain), True, False)
    for c, q in chain[1:]:
        ends[lost - c] = qt.normalize(q)
    return EndRecovery(ends, len(chain), False, False)


def _inv_right_jacobian(r: np.ndarray) -> np.ndarray:
    """``J_r⁻¹(r)``: body rate → derivative of the rotation vector ``r`` of ``exp(r)``."""
    th = float(np.linalg.norm(r))
    s = np.array([[0.0, -r[2], r[1]], [r[2], 0.0, -r[0]], [-r[1], r[0], 0.0]])
    if th < 1e-6:
        return np.eye(3) + 0.5 * s + s @ s / 12.0
    c = 1.0 / th**2 - (1.0 + np.cos(th)) / (2.0 * th * np.sin(th))
    return np.eye(3) + 0.5 * s + c * (s @ s)


def _hermite_segment(qa, qb, wa, wb, period: float, frac: np.ndarray) -> np.ndarray:
    """SO(3) cubic Hermite from ``qa`` to ``qb`` (body rates ``wa``, ``wb`` rad/s) at fractions ``frac``."""
    r = qt.as_rotvec(qt.multiply(qt.conjugate(qa), qb))
    da = wa * period
    db = _inv_right_jacobian(r) @ (wb * period)
    s = frac[:, None]
    h10 = s**3 - 2 * s**2 + s
    h01 = -2 * s**3 + 3 * s**2
    h11 = s**3 - s**2
    phi = h10 * da + h01 * r + h11 * db
    return qt.normalize(qt.multiply(np.broadcast_to(qa, (frac.size, 4)), qt.from_rotvec(phi)))


def fill_gap(ends, rate_before, rate_after, samples_per_packet: int, dt: float,
             c2_speed: float | None = None) -> np.ndarray:
    """Node orientation at each lost sample of a gap, ``(L·P, 4)`` (sample 0 follows ``ends[0]``).

    ``ends`` from :func:`recover_ends` (rows at packet ends, NaN unknown);
    ``rate_before`` the body rate (rad/s) at the last received sample,
    ``rate_after`` at the first received one. Between known ends: SO(3) cubic
    Hermite with the rates at both ends; inside the gap the rate at a known
    end is the mean of its neighbouring increments, or, when the gap's mean
    angular speed over its known ends exceeds ``c2_speed`` (rad/s; None:
    never), the rates of a C2 cubic spline through all of them
    (:func:`c2_knot_rates`). Over unknown ends a segment spans from one known
    end to the next.
    """
    p = int(samples_per_packet)
    lost = ends.shape[0] - 1
    known = np.flatnonzero(np.all(np.isfinite(ends), axis=1))
    t_pk = p * dt
    w0, w1 = np.asarray(rate_before, dtype=np.float64), np.asarray(rate_after, dtype=np.float64)
    chords = [qt.as_rotvec(qt.multiply(qt.conjugate(ends[a]), ends[b])) for a, b in zip(known[:-1], known[1:])]
    speed = sum(float(np.linalg.norm(c)) for c in chords) / (lost * t_pk)
    if c2_speed is not None and known.size > 2 and speed > c2_speed:
        rates = dict(zip(known.tolist(), c2_knot_rates(ends[known], known * t_pk, w0, w1)))
    else:
        rates = {0: w0, lost: w1}
        for j, i in enumerate(known[1:-1]):
            rates[int(i)] = 0.5 * (chords[j] / ((i - known[j]) * t_pk) + chords[j + 1] / ((known[j + 2] - i) * t_pk))
    out = np.empty((lost * p, 4))
    for a, b in zip(known[:-1], known[1:]):
        n = (b - a) * p
        frac = np.arange(1, n + 1) / n
        out[a * p:b * p] = _hermite_segment(ends[a], ends[b], rates[int(a)], rates[int(b)], n * dt, frac)
    return out


def c2_knot_rates(knots, t, rate_first, rate_last) -> list:
    """Body rates (rad/s) at ``knots`` ``(n + 1, 4)`` (scalar first) at times ``t`` (s) of a C2 cubic spline.

    The Euclidean spline's continuity of the second derivative at each inner
    knot, ``m_{i−1}/h_{i−1} + 2(1/h_{i−1} + 1/h_i)·m_i + m_{i+1}/h_i =
    3(d_{i−1}/h_{i−1} + d_i/h_i)`` with chord rates ``d_i = log(E_i⁻¹E_{i+1})/h_i``,
    each neighbour's rate carried into the knot's body frame; the end rates
    are clamped to ``rate_first`` and ``rate_last``.
    """
    n = len(knots) - 1
    if n < 2:
        return [rate_first, rate_last]
    h = np.diff(np.asarray(t, dtype=np.float64))
    d = [qt.as_rotvec(qt.multiply(qt.conjugate(knots[i]), knots[i + 1])) / h[i] for i in range(n)]
    rot = qt.to_matrix(np.asarray(knots, dtype=np.float64))
    a, b = np.zeros((3 * (n - 1), 3 * (n - 1))), np.zeros(3 * (n - 1))
    for k in range(n - 1):
        i, r = k + 1, slice(3 * k, 3 * k + 3)
        left, right = rot[i].T @ rot[i - 1], rot[i].T @ rot[i + 1]  # neighbour's body frame → knot i's
        a[r, r] = 2 * (1 / h[i - 1] + 1 / h[i]) * np.eye(3)
        b[r] = 3 * (d[i - 1] / h[i - 1] + d[i] / h[i])
        if i == 1:
            b[r] -= left @ rate_first / h[0]
        else:
            a[r, 3 * k - 3:3 * k] = left / h[i - 1]
        if i == n - 1:
            b[r] -= right @ rate_last / h[i]
        else:
            a[r, 3 * k + 3:3 * k + 6] = right / h[i]
    return [rate_first, *np.linalg.solve(a, b).reshape(-1, 3), rate_last]


def _link_residuals(ends, links):
    """Residuals ``log(exp(h)⁻¹ ⊗ E_a⁻¹E_b)`` (rad) and their Jacobian blocks for links ``(a, b, h, step)``.

    The residual is the rotation between what the link measures and what the
    ends give, not the difference of rotation vectors: a span that turns by
    about π has two rotation vectors for nearly the same rotation (the wire's
    rounding can put ``h`` past π), and their difference would call two
    agreeing values 2π apart.
    """
    a = np.array([l[0] for l in links])
    b = np.array([l[1] for l in links])
    h = np.array([l[2] for l in links])
    rel = qt.multiply(qt.conjugate(ends[a]), ends[b])
    e = qt.as_rotvec(qt.multiply(qt.conjugate(qt.from_rotvec(h)), rel))
    jb = np.array([_inv_right_jacobian(x) for x in e])
    ja = -np.einsum("nij,nkj->nik", jb, qt.to_matrix(rel))  # −J_r⁻¹(e)·R(E_a⁻¹E_b)ᵀ
    return e, ja, jb


def solve_ends(ends, fixed, links, iterations: int = 3) -> np.ndarray:
    """Orientations at packet ends ``(E, 4)`` that best agree with relative measurements.

    ``ends`` ``(E, 4)`` scalar first: the exact values where ``fixed``
    ``(E,)`` is True, first guesses elsewhere (finite for every end a link
    touches; rows no link touches are returned as given). ``links``:
    ``(a, b, h, step)`` — ``h`` (3,) rad measures ``log(E_a⁻¹ ⊗ E_b)``,
    rounded with quantisation ``step`` (rad, its weight ``1/step``).
    Gauss–Newton in the tangent spaces of the free ends (``E ← E ⊗ exp(δ)``),
    weighted least squares; with exact measurements the exact ends come back.
    """
    out = np.array(ends, dtype=np.float64)
    fx = np.asarray(fixed, dtype=bool)
    free = sorted({int(i) for l in links for i in l[:2]} - set(np.flatnonzero(fx).tolist()))
    if free and not np.all(np.isfinite(out[free])):
        raise ValueError("solve_ends needs a finite first guess for every free end a link touches")
    return out if not free else _gauss_newton(out, links, free, iterations)


def _gauss_newton(out, links, free, iterations):
    col = {i: k for k, i in enumerate(free)}
    w = np.array([1.0 / max(float(l[3]), 1e-9) for l in links])
    for _ in range(iterations):
        e, ja, jb = _link_residuals(out, links)
        jac = np.zeros((len(links) * 3, len(free) * 3))
        for n, (a, b, _, _) in enumerate(links):
            if a in col:
                jac[3 * n:3 * n + 3, 3 * col[a]:3 * col[a] + 3] = ja[n] * w[n]
            if b in col:
                jac[3 * n:3 * n + 3, 3 * col[b]:3 * col[b] + 3] = jb[n] * w[n]
        rhs = -(e * w[:, None]).ravel()
        delta = np.linalg.lstsq(jac, rhs, rcond=None)[0].reshape(-1, 3)
        for i, k in col.items():
            out[i] = qt.normalize(qt.multiply(out[i], qt.from_rotvec(delta[k])))
        if np.max(np.abs(delta)) < 1e-9:
            break
    return out
