"""warm_up: after it, a session's traffic compiles nothing (every numba dispatcher already has the signature it needs).

Each check runs in a fresh interpreter (numba's dispatchers are per process and
other tests compile them too); the numba cache folder is the suite's, so a
signature is loaded rather than compiled.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from wsnmocap.streaming import arm_body
from wsnmocap.streaming.warmup import warm_up, warm_up_traffic

TESTS = Path(__file__).resolve().parent

# In a fresh process: warm up a body of three arms with different filters and strategies, then feed it the
# batched receiver tests' impaired traffic (an independent generator: loss, jitter, duplicates, corruption,
# junk, unknown nodes, restarts, v2 packets, all-zero and saturated samples), in batches and one by one.
_CHILD = r"""
import dataclasses, json, sys
import numpy as np
sys.path.insert(0, TESTS)
from numba.core.registry import CPUDispatcher
from test_receiver_batch import arms_body, stream
from wsnmocap.streaming import Receiver, VirtualClock
from wsnmocap.streaming.transports import Datagram
from wsnmocap.streaming.warmup import warm_up

def signatures():
    out = {}
    for name, mod in list(sys.modules.items()):
        if name.startswith("wsnmocap"):
            for k, v in list(vars(mod).items()):
                if isinstance(v, CPUDispatcher):
                    out[f"{v.__module__}.{v.__qualname__}"] = len(v.signatures)
    return out

body = arms_body(3)
recipes = [("madgwick", "slerp"), ("mahony", "interp+gated"), ("ekf", "hold")]
nodes = [dataclasses.replace(n, estimator=dataclasses.replace(n.estimator, filter=recipes[i // 2][0], filter_options={},
                                                              strategy=recipes[i // 2][1]))
         for i, n in enumerate(body.nodes)]
body = dataclasses.replace(body, nodes=tuple(nodes))
if WARM:
    warm_up(body)
before = signatures()
items = stream(body, 5, seconds=8.0, loss=0.1, jitter=0.05, dup=0.05, corrupt=0.05, junk=40, unknown=10, restart=True,
               v2=0.1, zeros=True, wild=True)
clock = VirtualClock()
rx = Receiver(body, clock=clock)
if GROUP:  # the shared receive loop's path: the receiver fed as one member of a group of two
    from wsnmocap.streaming.receiver_group import ReceiverGroup
    group = ReceiverGroup([rx, Receiver(body, clock=clock)])
    rx.feed_batch = lambda chunk: group.feed([chunk, chunk])
rng = np.random.default_rng(1)
k = 0
while k < len(items):
    n = int(rng.integers(1, 40))
    chunk = [Datagram(b, t, s) for t, b, s in items[k:k + n]]
    k += n
    clock.advance_to(chunk[-1].arrival_time)
    if n % 5 == 0:
        for d in chunk:
            rx.feed_datagram(d)
    else:
        rx.feed_batch(chunk)
    rx.poll()
rx.flush()
rx.statistics()
after = signatures()
new = {k: [before.get(k, 0), v] for k, v in after.items() if v > before.get(k, 0)}
print(json.dumps({"new": new, "warmed": sum(v > 0 for v in before.values()), "warmed_names": sorted(k for k, v in before.items() if v), "packets": rx.stats.segment_updates}))
"""


def _run(warm: bool, group: bool = False) -> dict:
    code = f"TESTS = {str(TESTS)!r}\nWARM = {warm}\nGROUP = {group}\n" + _CHILD
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(TESTS.parent / "src"), env.get("PYTHONPATH", "")])
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=900)
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_after_warm_up_impaired_traffic_compiles_no_new_signature():
    got = _run(warm=True)
    assert got["packets"] > 300  # the traffic went through the estimators
    # Counts depend on numba's cache (a cached kernel loads without registering its callees), names do not.
    assert {"wsnmocap.hybrid.bank._bank_loop", "wsnmocap.streaming.joint_batch._update"} <= set(got["warmed_names"])
    assert got["new"] == {}, f"compiled after the warm-up: {got['new']}"


def test_after_warm_up_the_shared_receive_loops_path_compiles_no_new_signature():
    # A SharedReceiveLoop feeds the receiver as a ReceiverGroup member (one decode, bank and joint call for all):
    # the same kernels on the same types, so the body's warm-up covers it (a new kernel there would show here).
    got = _run(warm=True, group=True)
    assert got["packets"] > 300
    assert got["new"] == {}, f"compiled after the warm-up: {got['new']}"


def test_without_warm_up_the_same_traffic_compiles_kernels():
    # The check above can fail: the same traffic without the warm-up compiles the receive path's kernels.
    got = _run(warm=False)
    assert got["warmed"] == 0 and len(got["new"]) >= 5
    assert {"wsnmocap.hybrid.bank._bank_loop", "wsnmocap.streaming.joint_batch._update"} <= set(got["new"])


def test_warm_up_traffic_covers_every_node_and_each_impairment():
    body = arm_body()
    batches = warm_up_traffic(body, packets=24)
    grams = [d for b in batches for d in b]
    assert all(b1[-1].arrival_time <= b2[0].arrival_time for b1, b2 in zip(batches, batches[1:]))  # arrival order
    ids = [d.data[1] for d in grams]
    assert {n.node_id for n in body.nodes} <= set(ids) and any(i not in (1, 2) for i in ids)  # plus an unknown node
    per_node = len(grams) - 1
    assert per_node == 2 * (24 - 1 + 2)  # one lost, one duplicate, one corrupt copy
    assert sum(len(b) == 1 for b in batches) >= 4 and max(map(len, batches)) >= 2  # both feed paths
    assert sorted({d.data[0] for d in grams}) == [1, 2]  # v1 and v2 packets


def test_warm_up_rejects_a_non_body():
    with pytest.raises(ValueError, match="body"):
        warm_up("arm")
