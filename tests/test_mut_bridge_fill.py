"""Mutation review (session 6) of bridge+fill's defaults (wsnmocap.hybrid.bridged: FILL_PACKETS, C2_SPEED).

The suite derived every expectation from the constants or passed them explicitly, so the defaults themselves
could change (FILL_PACKETS 4 → 3, C2_SPEED 4 → 40, gap_fill's C2 switch off) with every test green. What the
defaults buy is tested here from first principles:

* the default layouts (by sequence number: even packets 1, 1, 2, 4, 4, odd ones 2, 2, 4, 6, 8; session 5: one
  layout 1, 1, 3, 4, 4) measure only the ends at their span boundaries, each later packet the ones shifted by one
  more. Which lost ends the histories of the first ``F`` received packets tie to a received end is a
  connectivity question, answered here by a union-find over the spans alone; with the documented six packets
  (docs/wire-format.md) every end of a burst up to 14 packets is tied when the first packet after it is even
  (13 when odd), with five only up to 9;
* above 4 rad/s the fill's tangents are a C2 spline's, which rebuilds a cubic rotation angle about a fixed axis
  exactly (the mean of the chord rates does not).

Quaternions Hamilton, scalar first, rotating node-frame vectors into the node's power-on frame; rad/s, s.
"""

import numpy as np
import pytest

from wsnmocap import quaternion as qt
from wsnmocap.hybrid import LossTolerantEstimator, NodePackets, run_bridged
from wsnmocap.hybrid.bridged import BridgeCounts, gap_fill
from wsnmocap.node.history import DEFAULT_SPANS, packet_spans

from rotation_scenes import tilted_rotation  # tests/rotation_scenes.py, shared with test_bridge

DT, P = 0.02, 6
SESSION5_SPANS = (1, 1, 3, 4, 4)  # one layout for every packet: what the C2 test's gap needs, whatever the default
M, POST = 40, 30  # packets in the scene; the first received packet after the burst


def _spans(spans, i: int) -> np.ndarray:
    """The spans packet ``i`` (sequence number ``i``) carries under ``spans`` (one layout or a cycle)."""
    return packet_spans(spans, i)


def _offsets(spans, i: int) -> np.ndarray:
    return np.concatenate([[0], np.cumsum(_spans(spans, i))])


def _tied_ends(spans, lost: int, fill: int) -> int:
    """Lost packet ends tied to a received end by the first ``fill`` post-burst packets' histories (union-find).

    Packet ``i``'s entry ``j`` links the ends ``i − 1 − o_{j+1}`` and ``i − 1 − o_j`` (``o`` the cumulative
    spans of packet ``i``'s layout); the end of packet ``POST − 1`` is known from the first received packet
    itself (its value and gyro).
    """
    parent = list(range(M))

    def root(a):
        while parent[a] != a:
            a = parent[a]
        return a

    lost_ends = set(range(POST - lost, POST - 1))  # the end of POST − 1 is the first packet's own start
    for i in range(POST, POST + fill):
        offs = _offsets(spans, i)
        for j in range(offs.size - 1):
            a, b = i - 1 - offs[j + 1], i - 1 - offs[j]
            if a >= 0:
                parent[root(a)] = root(b)
    known = {root(e) for e in range(M) if e not in lost_ends}
    return 1 + sum(root(e) in known for e in lost_ends)


@pytest.mark.parametrize("spans, fill, reach", [(DEFAULT_SPANS, 5, 9), (DEFAULT_SPANS, 6, 14), (DEFAULT_SPANS, 8, 14),
                                                 ((1, 1, 3, 4, 4), 3, 6), ((1, 1, 3, 4, 4), 4, 14)])
def test_the_union_find_reference_itself(spans, fill, reach):
    """The reference: F packets tie every end of bursts up to ``reach`` (POST even: the cycle's first layout)."""
    assert all(_tied_ends(spans, L, fill) == L for L in range(1, reach + 1))
    assert _tied_ends(spans, reach + 1, fill) < reach + 1


def _scene():
    """A node turning about a tilted, slowly wandering axis: exact histories of the default layout."""
    w, acc, mag, q = tilted_rotation(M * P, DT)
    ends = q[P - 1::P]
    hist = np.full((M, len(_spans(DEFAULT_SPANS, 0)), 3), np.nan)
    for i in range(M):
        offs = _offsets(DEFAULT_SPANS, i)
        for j in range(offs.size - 1):
            if i - 1 - offs[j + 1] >= 0:
                hist[i, j] = qt.as_rotvec(qt.multiply(qt.conjugate(ends[i - 1 - offs[j + 1]]), ends[i - 1 - offs[j]]))
    return w, acc, mag, ends, hist


@pytest.mark.parametrize("lost", [5, 7, 10, 14, 15])
def test_the_default_fill_rebuilds_every_end_the_histories_tie(lost):
    """run_bridged with its defaults recovers exactly the ends the reference ties with six packets: all of a
    burst up to 14 packets. Mutation killed: FILL_PACKETS 6 → 5 (bursts of 10 and more keep unrecovered ends)."""
    gyr, acc, mag, ends, hist = _scene()
    rec = np.ones(M, bool)
    rec[POST - lost:POST] = False
    pk = NodePackets(rec, np.where(rec[:, None], ends, np.nan), hist, np.full(hist.shape[:2], 1e-9),
                     np.array([_spans(DEFAULT_SPANS, i) for i in range(M)]))
    _, counts = run_bridged(LossTolerantEstimator("madgwick", "hold"), gyr, acc, mag, DT, pk, P, fill=True)
    assert counts.gaps == 1 and counts.history_inconsistent == 0
    assert counts.ends_recovered == _tied_ends(DEFAULT_SPANS, lost, 6) == min(lost, 14)
    assert counts.ends_recovered + counts.ends_lost == lost


def _cubic_axis_motion(t, c):
    """Angle ``c·(2t³ − 3t² + 4t)`` about a fixed axis (rate ``c·(6t² − 6t + 4)``): a C2 spline is exact."""
    axis = np.array([0.36, -0.48, 0.8])
    theta = c * (2.0 * t**3 - 3.0 * t**2 + 4.0 * t)
    rate = c * (6.0 * t**2 - 6.0 * t + 4.0)
    return qt.from_rotvec(theta[:, None] * axis), rate[:, None] * axis


@pytest.mark.parametrize("c, c2", [(1.25, True), (0.75, False)])
def test_gap_fill_takes_c2_tangents_in_gaps_faster_than_4_rad_s(c, c2):
    """A burst of 10 packets (1.2 s; mean speed 4c rad/s: 5 and 3) whose first packet after it gives the ends of
    its span boundaries in session 5's layout 1, 1, 3, 4, 4 (the ends 10, 9, 8, 5 and 1 packets into the gap; 2–4, 6 and 7 are left to the fill). gap_fill with its
    defaults rebuilds the fast gap exactly (C2 tangents) and the slow one with the chord-mean tangents, off by more
    than 0.1°. Mutations killed: C2_SPEED 4 → 40, gap_fill's default c2_speed None, gap_fill not passing it on."""
    lost, pre = 10, 4
    post, m = pre + lost + 1, pre + lost + 2
    t = (np.arange(m * P) - ((pre + 1) * P - 1)) * DT  # 0 at the pre-gap packet's last sample
    q, rate = _cubic_axis_motion(t, c)
    ends = q[P - 1::P]
    offs = np.concatenate([[0], np.cumsum(SESSION5_SPANS)])
    hist = np.full((m, len(SESSION5_SPANS), 3), np.nan)
    for j in range(len(SESSION5_SPANS)):
        a, b = post - 1 - offs[j + 1], post - 1 - offs[j]
        hist[post, j] = qt.as_rotvec(qt.multiply(qt.conjugate(ends[a]), ends[b]))
    assert np.linalg.norm(hist[post], axis=1).max() < 3.0  # no span turns by π or more
    rec = np.ones(m, bool)
    rec[pre + 1:post] = False
    pk = NodePackets(rec, np.where(rec[:, None], ends, np.nan), hist, np.full(hist.shape[:2], 1e-9),
                     np.array(SESSION5_SPANS))
    # The fill takes the end rates from the last gyro sample before the gap and the first after it; here that one
    # is the rate at the gap's last packet end (one sample earlier), so the spline's ends are exact.
    gyr = rate.copy()
    gyr[post * P] = rate[post * P - 1]
    counts = BridgeCounts()
    fill = gap_fill(pk, gyr, DT, P, pre, post, ends[pre], ends[post - 1], counts, np.zeros(3), 1)
    assert counts.ends_recovered == 5 and counts.history_inconsistent == 0  # 4 span ends + the last lost one
    err = np.degrees(qt.angle_between(fill, q[(pre + 1) * P:post * P])).max()
    assert (err < 1e-6) if c2 else (err > 0.1)
