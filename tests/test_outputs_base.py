"""BodyFrame validation, the Sink life cycle and FanOut's failure isolation (no network)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from wsnmocap.outputs import BodyFrame, FanOut, Sink, SinkListener

Q0 = np.array([1.0, 0.0, 0.0, 0.0])


class Recorder(Sink):
    """Keeps what it is sent; fails on demand."""

    def __init__(self, *, fail_open=False, fail_close=False):
        super().__init__()
        self.fail_open = fail_open
        self.fail_close = fail_close
        self.fail_next = 0  # how many coming sends raise
        self.received: list[BodyFrame] = []
        self.opened_with = None
        self.closed = 0

    def _open_transport(self, segment_names, joint_names):
        if self.fail_open:
            raise OSError("cannot open")
        self.opened_with = (segment_names, joint_names)

    def _send(self, frame):
        if self.fail_next:
            self.fail_next -= 1
            raise ConnectionError("send failed")
        self.received.append(frame)

    def _close_transport(self):
        self.closed += 1
        if self.fail_close:
            raise OSError("cannot close")


def frame(t=1.0, **kw):
    return BodyFrame(t, kw.pop("segments", {"humerus": Q0}), **kw)


# -- BodyFrame -----------------------------------------------------------------


def test_body_frame_copies_and_freezes_its_contents():
    q = np.array([0.5, 0.5, 0.5, 0.5], dtype=np.float32)
    segs = {"humerus": q}
    f = BodyFrame(2.5, segs, {"elbow": np.float32(0.25)}, {"humerus": np.bool_(True)})
    q[0] = 9.0
    segs["forearm"] = Q0
    assert f.segments.keys() == {"humerus"}
    assert f.segments["humerus"].dtype == np.float64
    np.testing.assert_array_equal(f.segments["humerus"], [0.5, 0.5, 0.5, 0.5])
    with pytest.raises(ValueError):
        f.segments["humerus"][0] = 2.0  # read-only
    assert type(f.joints["elbow"]) is float and f.joints["elbow"] == 0.25
    assert f.in_gap == {"humerus": True} and type(f.in_gap["humerus"]) is bool
    with pytest.raises(AttributeError):
        f.t = 3.0  # frozen


def test_body_frame_defaults_are_empty_and_nan_is_allowed():
    f = BodyFrame(1.0)
    assert f.segments == {} and f.joints == {} and f.in_gap == {}
    g = BodyFrame(1.0, {"a": [np.nan] * 4}, {"j": math.nan})
    assert np.isnan(g.segments["a"]).all() and math.isnan(g.joints["j"])


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"t": 0.0}, "BodyFrame.t"),
        ({"t": -1.0}, "BodyFrame.t"),
        ({"t": math.nan}, "BodyFrame.t"),
        ({"t": math.inf}, "BodyFrame.t"),
        ({"t": True}, "BodyFrame.t"),
        ({"t": "1.0"}, "BodyFrame.t"),
        ({"segments": {"a": [1.0, 0.0, 0.0]}}, r"segments\['a'\].*shape"),
        ({"segments": {"a": [[1.0, 0.0, 0.0, 0.0]]}}, r"segments\['a'\].*shape"),
        ({"segments": {"a": ["w", "x", "y", "z"]}}, r"segments\['a'\]"),
        ({"segments": {"": Q0}}, "segments names"),
        ({"segments": {3: Q0}}, "segments names"),
        ({"segments": [Q0]}, "BodyFrame.segments"),
        ({"joints": {"elbow": "90"}}, r"joints\['elbow'\]"),
        ({"joints": {"elbow": True}}, r"joints\['elbow'\]"),
        ({"in_gap": {"a": 1}}, r"in_gap\['a'\]"),
        ({"joints": {"el\nbow": 0.0}}, "control characters"),
    ],
)
def test_body_frame_rejects_bad_fields(kwargs, match):
    args = {"t": 1.0, "segments": {}, "joints": {}, "in_gap": {}} | kwargs
    with pytest.raises(ValueError, match=match):
        BodyFrame(**args)


# -- Sink life cycle -----------------------------------------------------------


def test_sink_life_cycle_and_counters():
    s = Recorder()
    with pytest.raises(RuntimeError, match="not open"):
        s.publish(frame())
    assert s.open(["humerus", "forearm"], ["elbow"]) is s
    assert s.is_open and s.segment_names == ("humerus", "forearm") and s.joint_names == ("elbow",)
    with pytest.raises(RuntimeError, match="already open"):
        s.open(["humerus"], [])
    s.publish(frame())
    s.publish_many([frame(2.0), frame(3.0, joints={"elbow": 1.0})])
    s.publish_many([])
    assert [f.t for f in s.received] == [1.0, 2.0, 3.0]
    assert (s.frames_sent, s.errors) == (3, 0)
    s.close()
    s.close()  # idempotent
    assert not s.is_open and s.closed == 1 and s.segment_names == ()
    s.open(["pelvis"])  # reopen with another layout
    assert s.segment_names == ("pelvis",) and s.joint_names == ()


def test_sink_context_manager_closes_on_error():
    s = Recorder()
    with pytest.raises(KeyError):
        with s.open(["humerus"], []):
            raise KeyError("boom")
    assert not s.is_open and s.closed == 1


@pytest.mark.parametrize(
    ("segments", "joints", "match"),
    [
        (["humerus", "humerus"], [], "unique"),
        ("humerus", [], "list of names"),
        (["humerus", ""], [], "segment_names"),
        (["humerus"], [None], "joint_names"),
    ],
)
def test_sink_rejects_bad_layouts(segments, joints, match):
    s = Recorder()
    with pytest.raises(ValueError, match=match):
        s.open(segments, joints)
    assert not s.is_open and s.errors == 0


def test_frames_outside_the_layout_raise_before_sending_and_are_not_errors():
    s = Recorder().open(["humerus"], ["elbow"])
    for bad, match in [
        (frame(segments={"femur": Q0}), "frame.segments.*femur"),
        (frame(joints={"knee": 0.1}), "frame.joints.*knee"),
        (frame(in_gap={"forearm": True}), "frame.in_gap.*forearm"),
    ]:
        with pytest.raises(ValueError, match=match):
            s.publish(bad)
    with pytest.raises(ValueError, match="BodyFrame"):
        s.publish({"t": 1.0})
    # publish_many checks every frame first: nothing from the batch goes out
    with pytest.raises(ValueError):
        s.publish_many([frame(1.0), frame(2.0, segments={"femur": Q0})])
    assert s.received == [] and s.errors == 0 and s.frames_sent == 0
    s.publish(frame(segments={}))  # partial (even empty) frames are fine
    assert s.frames_sent == 1


def test_transport_failures_are_counted_and_reraised():
    s = Recorder().open(["humerus"], [])
    s.fail_next = 1
    with pytest.raises(ConnectionError):
        s.publish(frame())
    assert s.errors == 1 and isinstance(s.last_error, ConnectionError) and s.frames_sent == 0
    bad = Recorder(fail_open=True)
    with pytest.raises(OSError):
        bad.open(["humerus"], [])
    assert bad.errors == 1 and not bad.is_open
    closing = Recorder(fail_close=True).open(["humerus"], [])
    with pytest.raises(OSError):
        closing.close()
    assert closing.errors == 1 and not closing.is_open


# -- FanOut --------------------------------------------------------------------


def test_fanout_sends_to_every_sink():
    a, b = Recorder(), Recorder()
    with FanOut([a, b]) as out:
        out.open(["humerus"], ["elbow"])
        assert a.opened_with == b.opened_with == (("humerus",), ("elbow",))
        out.publish(frame(1.0))
        out.publish_many([frame(2.0), frame(3.0)])
        assert [f.t for f in a.received] == [f.t for f in b.received] == [1.0, 2.0, 3.0]
        assert out.frames_sent == 3 and out.errors == 0
    assert not a.is_open and not b.is_open and not out.is_open


def test_fanout_disables_a_sink_after_consecutive_failures_only():
    good, flaky = Recorder(), Recorder()
    out = FanOut([good, flaky], max_errors=3).open(["humerus"], [])
    flaky.fail_next = 2  # two failures, then a success resets the run
    for k in range(3):
        out.publish(frame(1.0 + k))
    assert flaky in out.active_sinks and len(flaky.received) == 1
    flaky.fail_next = 10**6
    for k in range(3):
        out.publish(frame(10.0 + k))
    assert out.active_sinks == (good,)
    (sink, reason), = out.disabled_sinks
    assert sink is flaky and "3 consecutive" in reason and "send failed" in reason
    assert not flaky.is_open  # disabled sinks are closed
    out.publish(frame(20.0))
    assert len(good.received) == 7
    assert flaky.errors == 5 and out.errors == 5  # the disabled sink is no longer called
    out.close()


def test_fanout_isolates_open_and_close_failures():
    good, cannot_open, cannot_close = Recorder(), Recorder(fail_open=True), Recorder(fail_close=True)
    out = FanOut([cannot_open, good, cannot_close]).open(["humerus"], [])
    assert out.active_sinks == (good, cannot_close)
    assert "open failed" in out.disabled_sinks[0][1]
    out.publish(frame())
    out.close()  # the close failure is logged and counted, not raised
    assert out.errors == 2 and not out.is_open and good.closed == 1


def test_fanout_raises_for_bad_frames_before_any_sink_sees_them():
    a = Recorder()
    out = FanOut([a]).open(["humerus"], [])
    with pytest.raises(ValueError, match="femur"):
        out.publish(frame(segments={"femur": Q0}))
    assert a.received == [] and a.errors == 0 and out.active_sinks == (a,)


def test_fanout_of_nothing_and_bad_arguments():
    FanOut([]).open(["humerus"], []).publish(frame())
    a = Recorder()
    with pytest.raises(ValueError, match="twice"):
        FanOut([a, a])
    with pytest.raises(ValueError, match="Sink"):
        FanOut([object()])
    for bad in (0, -1, 1.5, True):
        with pytest.raises(ValueError, match="max_errors"):
            FanOut([], max_errors=bad)


@settings(max_examples=60, deadline=None)
@given(
    pattern=st.lists(st.booleans(), min_size=1, max_size=40),
    max_errors=st.integers(1, 4),
)
def test_fanout_disables_exactly_at_the_first_run_of_max_errors(pattern, max_errors):
    """pattern[k] says whether the flaky sink fails on frame k."""

    class Scripted(Recorder):
        def _send(self, f):
            if pattern[int(f.t) - 1]:
                raise ConnectionError("scripted")
            self.received.append(f)

    good, flaky = Recorder(), Scripted()
    out = FanOut([good, flaky], max_errors=max_errors).open(["humerus"], [])
    for k in range(len(pattern)):
        out.publish(frame(float(k + 1)))
    run, disabled_at = 0, None
    for k, fails in enumerate(pattern):
        run = run + 1 if fails else 0
        if run >= max_errors:
            disabled_at = k
            break
    assert len(good.received) == len(pattern)
    if disabled_at is None:
        assert flaky in out.active_sinks
        assert len(flaky.received) == pattern.count(False)
    else:
        assert out.active_sinks == (good,)
        assert len(flaky.received) == pattern[: disabled_at + 1].count(False)
        assert flaky.errors == pattern[: disabled_at + 1].count(True)


# -- SinkListener ----------------------------------------------------------------


def _segment_update(segment, t, q, in_gap):
    from types import SimpleNamespace

    return SimpleNamespace(segment=segment, t=np.asarray(t), q=np.asarray(q), in_gap=np.asarray(in_gap))


def test_sink_listener_turns_update_rows_into_frames():
    from types import SimpleNamespace

    rec = Recorder().open(["humerus", "forearm"], ["elbow"])
    listener = SinkListener(rec, clock_offset=10.0)
    q = np.array([[1.0, 0, 0, 0], [0, 1.0, 0, 0], [np.nan] * 4])
    listener.on_segment(_segment_update("forearm", [1.0, 1.02, 1.04], q, [True, False, False]))
    listener.on_joint(SimpleNamespace(name="elbow", t=np.array([1.02, 1.04]), angle_rad=np.array([0.5, 0.25])))
    listener.on_segment(_segment_update("humerus", np.empty(0), np.empty((0, 4)), np.empty(0, bool)))
    assert [f.t for f in rec.received] == [11.0, 11.02, 11.04, 11.02, 11.04]
    np.testing.assert_array_equal(rec.received[1].segments["forearm"], [0, 1, 0, 0])
    assert np.isnan(rec.received[2].segments["forearm"]).all()
    assert [f.in_gap for f in rec.received[:3]] == [{"forearm": True}, {"forearm": False}, {"forearm": False}]
    assert [f.joints for f in rec.received[3:]] == [{"elbow": 0.5}, {"elbow": 0.25}]
    assert rec.frames_sent == 5
    with pytest.raises(ValueError, match="do not match"):
        listener.on_segment(_segment_update("forearm", [1.0, 2.0], q, [False, False]))
    with pytest.raises(ValueError, match="Sink"):
        SinkListener(object())
    with pytest.raises(ValueError, match="clock_offset"):
        SinkListener(rec, clock_offset=math.nan)


def test_sink_listener_accepts_the_receivers_update_types():
    updates = pytest.importorskip("wsnmocap.streaming.updates", reason="the streaming package is absent")
    rec = Recorder().open(["forearm"], ["elbow"])
    listener = SinkListener(rec)
    seg = updates.SegmentUpdate(
        node_id=2, segment="forearm", seq=7, session=0, sample_index=np.arange(2),
        t=np.array([5.0, 5.02]), q=np.array([[1.0, 0, 0, 0], [0, 0, 1.0, 0]]),
        in_gap=np.array([True, False]), lam=1, saturated=np.zeros(2, bool),
        arrival_time=5.1, published_time=5.1,
    )
    joint = updates.JointUpdate(
        name="elbow", parent="humerus", child="forearm", t=np.array([5.02]),
        angle_rad=np.array([0.3]), pitch_difference_rad=np.array([0.2]),
        in_gap=np.array([False]), published_time=5.1,
    )
    listener.on_segment(seg)
    listener.on_joint(joint)
    assert [(f.t, f.in_gap, f.joints) for f in rec.received] == [
        (5.0, {"forearm": True}, {}),
        (5.02, {"forearm": False}, {}),
        (5.02, {}, {"elbow": 0.3}),
    ]
