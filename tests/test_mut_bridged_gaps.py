"""Mutation review (session 10) of the bridged driver (hybrid/bridged.py): the three gaps session 9 left (B28, B32, B36).

* B28, B32: the refinement over later packets drops a packet whose links disagree with the solution by more
  than their rounding bound, judged by its worst link. Every corrupt-history test corrupted by 0.4 rad, far
  beyond any threshold: a threshold of twice the bound, or a packet judged by its mean link residual, kept the
  suite green. Here one entry of a later packet is off by 1.5x its bound (counted and left out: the fill is
  exact again) and by 0.7x (within the bound: used, and its rounding shows in the fill).
* B36: the bridge over a gap starts from the estimate at the last received sample whose estimate is finite; a
  received run ending in a non-finite estimate (a filter that lost its state) must not seed the next bridge.
  The built-in filters refuse implausible input, so a wrapper makes one run's last estimate NaN.
"""

from __future__ import annotations

import numpy as np
import pytest

from wsnmocap import quaternion as qt
from wsnmocap.hybrid import LossTolerantEstimator, NodePackets, run_bridged
from wsnmocap.hybrid import bridged
from wsnmocap.hybrid.bridge import closure_tolerance
from wsnmocap.hybrid.bridged import BridgeCounts, gap_fill
from wsnmocap.node.wire_v2 import history_increments

from rotation_scenes import tilted_rotation  # tests/rotation_scenes.py

DT, P = 0.02, 6
SPANS = np.array([1, 1, 2, 2, 4])
M, POST, LOST = 30, 20, 4  # 30 packets, a burst of 4 lost ending at packet 20
STEP = 1e-9  # the histories' rounding step (rad): exact histories, so the bound is closure_tolerance's floor


def _node_ends():
    """The node's orientation at each packet's end, for a smooth motion (scalar first, node frame)."""
    rv = np.array([[0.25 * np.sin(0.7 * i), -0.15, 0.1 * np.cos(0.4 * i)] for i in range(M)])
    ends = np.empty((M, 4))
    ends[0] = [1.0, 0.0, 0.0, 0.0]
    for i in range(1, M):
        ends[i] = qt.multiply(ends[i - 1], qt.from_rotvec(rv[i]))
    return ends


def _fill_with_one_entry_off(packet, entry, by, fill_packets=3):
    """gap_fill over three packets with entry ``entry`` of ``packet``'s history off by ``by`` rad (about y):
    (the estimate at each lost packet's end, the true ends, the counts)."""
    ends = _node_ends()
    hist = history_increments(ends, SPANS)
    hist[packet, entry, 1] += by
    rec = np.ones(M, bool)
    rec[POST - LOST:POST] = False
    pk = NodePackets(rec, np.where(rec[:, None], ends, np.nan), hist, np.full(hist.shape[:2], STEP), SPANS)
    pre = POST - LOST - 1
    counts = BridgeCounts()
    q = gap_fill(pk, np.zeros((M * P, 3)), DT, P, pre, POST, ends[pre], ends[POST - 1], counts, np.zeros(3), fill_packets)
    return q[P - 1::P], ends[pre + 1:POST], counts


def _bound():
    """The rounding bound of one packet's five links (rad), as the refinement computes it."""
    return closure_tolerance([STEP] * SPANS.size)


def test_exact_histories_fill_the_gap_exactly():
    got, true, counts = _fill_with_one_entry_off(22, 2, 0.0)
    assert counts.history_inconsistent == 0
    assert np.degrees(qt.angle_between(got, true)).max() < 1e-9


def test_a_later_packet_off_by_one_and_a_half_times_its_bound_is_counted_and_left_out(monkeypatch):
    """Packet 22's third entry (a 2-packet span over the gap) off by 2x the bound: after the least squares its
    worst link is ~1.5x the bound (its mean ~0.5x): counted, dropped, and the other packets give every end."""
    by = 2.0 * _bound()
    excess = []
    real = bridged._excess

    def spy(sol, links):
        excess.append(real(sol, links))
        return excess[-1]

    monkeypatch.setattr(bridged, "_excess", spy)
    got, true, counts = _fill_with_one_entry_off(22, 2, by)
    # The first solve: packets 20, 21, 22 in that order; packet 22's worst link lies between 1x and 2x its bound.
    assert 1.2 < excess[2] < 1.8
    assert counts.history_inconsistent == 1
    assert np.degrees(qt.angle_between(got, true)).max() < 1e-9


def test_a_later_packet_within_its_bound_is_used():
    """The same entry off by 0.9x the bound (worst link ~0.7x after the solve): the packet is kept, so its error
    shows in the fill (a packet within its rounding is never dropped)."""
    got, true, counts = _fill_with_one_entry_off(22, 2, 0.9 * _bound())
    assert counts.history_inconsistent == 0
    err = np.degrees(qt.angle_between(got, true))
    assert err.max() > 0.01  # ~0.03 deg: the entry's error, shared by the ends it spans
    assert err.max() < np.degrees(0.9 * _bound())


class _LosesItsStateOnce:
    """A LossTolerantEstimator whose ``run`` call number ``bad`` ends in a NaN estimate (a filter that diverged)."""

    def __init__(self, est, bad):
        self._est, self.filter, self._bad, self._calls = est, est.filter, bad, 0

    def run(self, *args, **kwargs):
        res = self._est.run(*args, **kwargs)
        if self._calls == self._bad:
            res.q[-1] = np.nan
        self._calls += 1
        return res


@pytest.mark.parametrize("fill", [False, True])
def test_a_received_run_ending_in_a_non_finite_estimate_does_not_seed_the_next_bridge(fill):
    """Packets 20-23 and 30-33 lost; the run 24-29 ends in NaN. The second gap is bridged from packet 19's
    estimate over packets 20-33, exactly as if 24-29 had been lost too (Madgwick's state is its quaternion)."""
    m = 60
    gyr, acc, mag, q_true = tilted_rotation(m * P, DT)
    node = qt.multiply(np.tile(qt.conjugate(q_true[0]), (m, 1)), q_true[P - 1::P])
    hist = np.full((m, 1, 3), np.nan)
    rec = np.ones(m, bool)
    rec[20:24] = rec[30:34] = False
    pk = NodePackets(rec, node, hist, np.full((m, 1), 1e-4))
    # Runs: 0-19 (call 0), 20-23 (1), 24-29 (2), 30-33 (3), 34-59 (4).
    est = _LosesItsStateOnce(LossTolerantEstimator("madgwick", "hold"), bad=2)
    res, counts = run_bridged(est, gyr, acc, mag, DT, pk, P, fill=fill)
    assert counts.gaps == counts.bridged == 2
    rec_wide = rec.copy()
    rec_wide[24:30] = False
    want, _ = run_bridged(LossTolerantEstimator("madgwick", "hold"), gyr, acc, mag, DT,
                          NodePackets(rec_wide, node, hist, np.full((m, 1), 1e-4)), P)
    after = slice(34 * P, m * P)
    assert np.all(np.isfinite(res.q[after]))
    np.testing.assert_array_equal(res.q[after], want.q[after])
