"""Mutation review (session 11) of :func:`wsnmocap.io.write_recording`: every node's estimates stay that node's.

The batch writer puts each node's rows under its own node index. The round-trip test gives estimates to the
first node only, so labelling every estimate with node 0 (the first node's index) kept the suite green: a
recording written back (``wsnmocap`` tools re-write read recordings) would have given all estimates to the
first node. Here two nodes of three carry different estimates, the first none.
"""

import numpy as np

from wsnmocap.io import read_recording, write_recording
from wsnmocap.io.recording import Estimates, NodeData, Recording

RATE = 50.0


def _node(nid: str, segment: str, n: int, est: Estimates | None) -> NodeData:
    rng = np.random.default_rng(len(nid) + n)
    g, a, m = (rng.normal(size=(n, 3)) for _ in range(3))
    return NodeData.from_samples(nid, segment, RATE, g, a, m, t0=0.0, estimates=est)


def _estimates(m: int, w: float) -> Estimates:
    q = np.tile([w, np.sqrt(1.0 - w * w), 0.0, 0.0], (m, 1))
    return Estimates(t=np.arange(m) / RATE, q=q, in_gap=np.arange(m) % 3 == 0, lam=np.arange(m) % 4)


def test_each_nodes_estimates_are_read_back_as_that_nodes(tmp_path):
    est = {"b": _estimates(7, 0.6), "c": _estimates(11, 0.8)}
    rec = Recording(metadata={}, nodes={"a": _node("a", "pelvis", 12, None), "b": _node("b", "humerus", 18, est["b"]),
                                        "c": _node("c", "forearm", 24, est["c"])})
    path = tmp_path / "r.h5"
    write_recording(path, rec)
    back = read_recording(path, require_complete=True)
    assert len(back.nodes["a"].estimates) == 0
    for nid, e in est.items():
        got = back.nodes[nid].estimates
        for name in ("t", "q", "in_gap", "lam"):
            np.testing.assert_array_equal(getattr(got, name), getattr(e, name), err_msg=f"{nid} {name}")
    # Written back from what was read: the same again.
    write_recording(tmp_path / "again.h5", back)
    again = read_recording(tmp_path / "again.h5")
    for nid in rec.nodes:
        np.testing.assert_array_equal(again.nodes[nid].estimates.q, back.nodes[nid].estimates.q)
