"""Late corrections on the view feed: the rows they replace and the joint angles they change (no browser)."""

from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from wsnmocap.streaming import arm_body
from wsnmocap.view import LiveFeed, body_layout
from wsnmocap.view.corrections import RecentRows, corrected_joint_rows


def about_z(angle):
    """Hamilton, scalar-first quaternions of rotations by ``angle`` (rad) about z."""
    a = np.asarray(angle, float)
    return np.stack([np.cos(a / 2), 0 * a, 0 * a, np.sin(a / 2)], axis=-1)


def test_recent_rows_keep_about_the_asked_number_and_forget_an_old_session():
    r = RecentRows(keep=10)
    for k in range(8):
        r.append(0, np.arange(3) + 3 * k, about_z(np.zeros(3)), np.arange(3) + 3 * k)
    t, q, index = r.view()
    assert 10 <= len(t) < 13 and index[-1] == 23 and np.all(np.diff(index) == 1)
    r.append(1, [0.0], about_z([0.0]), [0])  # restart: sample counters start again
    assert r.view()[2].tolist() == [0]
    assert len(r.apply(0, [0], about_z([1.0]))) == 0  # a correction of the old session changes nothing
    with pytest.raises(ValueError, match="keep"):
        RecentRows(0)


def test_apply_replaces_only_the_rows_it_names():
    r = RecentRows(keep=100)
    r.append(0, np.arange(6) * 0.02, about_z(np.zeros(6)), np.arange(10, 16))
    pos = r.apply(0, [12, 13, 99], about_z([0.5, 0.6, 0.7]))  # 99 is not kept: skipped
    assert pos.tolist() == [2, 3]
    q = r.view()[1]
    assert np.allclose(q[[2, 3]], about_z([0.5, 0.6])) and np.allclose(q[[0, 1, 4, 5]], about_z(np.zeros(4)))


def _pair(n_parent, n_child, parent_t0=0.0):
    parent, child = RecentRows(1000), RecentRows(1000)
    tp = parent_t0 + np.arange(n_parent) * 0.02
    tc = 0.005 + np.arange(n_child) * 0.02
    parent.append(0, tp, about_z(0.1 * np.arange(n_parent)), np.arange(n_parent))
    child.append(0, tc, about_z(0.3 * np.arange(n_child)), np.arange(n_child))
    return parent, child


def _brute_force(parent, child, rows):
    """Joint angles at child rows ``rows`` with the parent held, written out with a loop."""
    tp, qp, _ = parent.view()
    tc, qc, _ = child.view()
    out = []
    for i in rows:
        k = max(j for j in range(len(tp)) if tp[j] <= tc[i])
        a = qp[k]
        conj = np.array([a[0], -a[1], -a[2], -a[3]])
        w = conj[0] * qc[i][0] - conj[1:] @ qc[i][1:]  # scalar part of q_p* ⊗ q_c
        out.append(2 * np.arccos(min(1.0, abs(w))))
    return np.array(out)


def test_a_child_correction_changes_the_joint_at_the_corrected_rows_only():
    parent, child = _pair(20, 20)
    changed = child.apply(0, [5, 6, 7], about_z([2.0, 2.1, 2.2]))
    t, angle = corrected_joint_rows(parent, child, child_changed=changed)
    assert np.allclose(t, child.view()[0][[5, 6, 7]])
    assert np.allclose(angle, _brute_force(parent, child, [5, 6, 7]))
    assert np.allclose(angle, np.abs(np.array([2.0, 2.1, 2.2]) - 0.1 * np.array([5, 6, 7])))  # both about z


def test_a_parent_correction_changes_the_child_rows_that_held_it():
    parent, child = _pair(20, 20)
    changed = parent.apply(0, [5, 6], about_z([1.0, 1.5]))
    t, angle = corrected_joint_rows(parent, child, parent_changed=changed)
    # child row i (t = 0.005 + 0.02 i) holds parent row i: rows 5 and 6 change
    assert np.allclose(t, [0.105, 0.125]) and np.allclose(angle, _brute_force(parent, child, [5, 6]))


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 15), st.integers(1, 4), st.floats(-0.05, 0.05), st.booleans())
def test_corrected_joint_rows_match_a_brute_force_recomputation(first, n, offset, of_parent):
    parent, child = _pair(20, 20, parent_t0=offset)
    idx = list(range(first, min(first + n, 20)))
    target = parent if of_parent else child
    changed = target.apply(0, idx, about_z(np.linspace(1.0, 2.0, len(idx))))
    kw = {"parent_changed": changed} if of_parent else {"child_changed": changed}
    t, angle = corrected_joint_rows(parent, child, **kw)
    tp, tc = parent.view()[0], child.view()[0]
    held = np.searchsorted(tp, tc, side="right") - 1
    expect = [i for i in range(20) if held[i] >= 0 and ((held[i] in changed) if of_parent else (i in changed))]
    assert np.allclose(t, tc[expect])
    assert np.allclose(angle, _brute_force(parent, child, expect))


class _Recorder:
    def __init__(self):
        self.batches = []

    def publish(self, msgs):
        self.batches.append(msgs)


def _update(node_id, segment, index, angle, session=0):
    index = np.asarray(index)
    return SimpleNamespace(node_id=node_id, segment=segment, seq=int(index[-1]) // 6, session=session,
                           sample_index=index, t=10.0 + index / 50.0, q=about_z(angle),
                           in_gap=np.zeros(len(index), bool), lam=0, arrival_time=10.0 + index[-1] / 50.0)


def test_live_feed_publishes_a_correction_with_the_elbow_rows_it_changes():
    srv = _Recorder()
    feed = LiveFeed(srv, body_layout(arm_body()), clock=lambda: 20.0, wall=lambda: 1e9)
    idx = np.arange(24)
    feed.on_segment(_update(1, "humerus", idx, np.zeros(24)))
    feed.on_segment(_update(2, "forearm", idx, np.full(24, 0.2)))  # samples 6..17 were held at 0.2 rad
    corr = _update(2, "forearm", np.arange(6, 18), np.linspace(0.3, 1.4, 12))
    feed.on_correction(corr)
    (msg,) = srv.batches[-1]
    json.dumps(msg, allow_nan=False)
    assert msg["type"] == "correction" and msg["segment"] == "forearm" and msg["index"] == list(range(6, 18))
    assert msg["released_wall"] == 1e9 and msg["seq"] == corr.seq and msg["session"] == 0
    (elbow,) = msg["joints"]
    assert elbow["name"] == "elbow"
    assert np.allclose(elbow["t"], corr.t) and np.allclose(elbow["angle"], np.linspace(0.3, 1.4, 12))
    # a correction of a node whose segment is in no joint, or unknown, still goes out, without joints
    feed.on_correction(_update(9, "nowhere", [1], [0.0]))
    assert srv.batches[-1][0]["joints"] == []


def test_a_correction_never_writes_into_the_arrays_it_was_given():
    q = about_z(np.zeros(6))
    q.flags.writeable = True
    r = RecentRows(keep=100)
    r.append(0, np.arange(6) * 0.02, q, np.arange(6))
    r.apply(0, [2], about_z([1.0]))
    assert np.array_equal(q, about_z(np.zeros(6)))  # the update's own rows (shared with other listeners) are intact
    assert np.allclose(r.view()[1][2], about_z([1.0])[0])
