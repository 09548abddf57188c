"""Batch listeners against their per-packet calls where mutation testing found a gap (the page's LiveFeed).

Mutation: ``LiveFeed.on_segment_batch`` did not keep each node's λ, so the page's status went on showing
the λ of the last packet that came one by one. The existing test sends one status, before any loss.
"""

from test_outputs_batch import Server, _batches, stream  # noqa: F401  (stream: the module fixture)
from wsnmocap.view.layout import body_layout
from wsnmocap.view.live import LiveFeed


def test_the_status_after_a_batch_shows_each_nodes_lambda_as_per_packet_calls_do(stream):  # noqa: F811
    body, segments = stream
    cut = max(i for i, u in enumerate(segments) if u.lam > 0)  # the last packet released after a loss
    part = segments[:cut + 1]
    stats = {"nodes": {n.node_id: {"received": 1} for n in body.nodes}, "decode_errors": {}, "unknown_nodes": {}}

    def feed():
        return LiveFeed(Server(), body_layout(body), statistics=lambda: stats, clock=lambda: 500.0, wall=lambda: 1e9)

    one, many = feed(), feed()
    for u in part:
        one.on_segment(u)
    for b in _batches(part, 25):
        many.on_segment_batch(b)
    assert one.status(600.0) == many.status(600.0)
    assert one._lam[part[-1].node_id] == part[-1].lam > 0
