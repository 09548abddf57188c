"""The serve status table shows the wire-v2 counters (bridged/gaps, fills, histories refused) of bridge nodes."""

from __future__ import annotations

import io
import re

from rich.console import Console
from test_v2_live import receive, v2_body

from wsnmocap.streaming import SegmentBatch
from wsnmocap.streaming.emulator import Emulator, load_source
from wsnmocap.streaming.status import StatusBoard, statistics_table


def _text(renderable) -> str:
    buf = io.StringIO()
    Console(file=buf, width=260).print(renderable)
    return buf.getvalue()


def _cells(text: str, first: str) -> list[str]:
    """The cells of the table row starting with ``first``."""
    line = next(ln for ln in text.splitlines() if re.match(rf"[\s┃│]*{re.escape(first)}\s*[│┃]", ln))
    return [c.strip() for c in re.split("[│┃]", line)]


def test_v2_counters_are_columns_of_the_live_and_the_final_table():
    body = v2_body("bridge+fill")
    sig = load_source("sim", body, duration=16.0, seed=4)
    plans = Emulator(body, sig, packet_format="v2", loss="ge:p=0.08,r=0.3", seed=6).plans
    rx, _ = receive(body, plans)
    stats = rx.statistics()
    live, final = _text(StatusBoard(rx).render()), _text(statistics_table(stats))
    for text in (live, final):
        assert "bridged" in text and "fills" in text and "refused" in text
        head = _cells(text, "node")
        for nid in (1, 2):
            v2 = stats["nodes"][nid]["v2"]
            assert v2["gaps"] >= 2 and v2["corrections"] > 0
            row = dict(zip(head, _cells(text, str(nid))))
            assert row["bridged"] == f"{v2['bridged']}/{v2['gaps']}"
            assert row["fills"] == str(v2["corrections"]) and row["refused"] == str(v2["history_inconsistent"])
    # The final table's totals row sums the v2 counters too (the live board has one only beyond max_rows).
    total = dict(zip(_cells(final, "node"), _cells(final, "all")))
    v2 = [stats["nodes"][nid]["v2"] for nid in (1, 2)]
    assert total["bridged"] == f"{v2[0]['bridged'] + v2[1]['bridged']}/{v2[0]['gaps'] + v2[1]['gaps']}"
    assert total["fills"] == str(v2[0]["corrections"] + v2[1]["corrections"])


def test_a_v1_body_keeps_the_narrow_table_and_the_board_takes_batches():
    body = v2_body("hold", wire="v1")
    sig = load_source("sim", body, duration=4.0, seed=4)
    plans = Emulator(body, sig, loss="ge:p=0.08,r=0.3", seed=6).plans
    rx, col = receive(body, plans)
    text = _text(StatusBoard(rx).render())
    assert "humerus" in text and "bridged" not in text and "refused" not in text
    board = StatusBoard(rx)
    # Up to the first packet after a gap: that node's λ now is that packet's, the other node's its latest.
    cut = next(i for i, u in enumerate(col.segments) if u.lam > 0) + 1
    board.on_segment_batch(SegmentBatch.from_updates(col.segments[:cut]))
    last = {u.node_id: u.lam for u in col.segments[:cut]}
    assert board.lam_now == last and last[col.segments[cut - 1].node_id] > 0


def test_each_v2_column_shows_its_own_counter():
    """Distinct values per counter (a real run bridges every gap and refuses none): no column shows another's."""
    base = {"received": 90, "lost": 9, "duplicates": 0, "reordered": 0, "late": 0, "crc_errors": 0}
    nodes = {1: {**base, "segment": "a", "v2": {"gaps": 9, "bridged": 7, "corrections": 5, "history_inconsistent": 3}},
             2: {**base, "segment": "b", "v2": {"gaps": 4, "bridged": 2, "corrections": 1, "history_inconsistent": 0}},
             3: {**base, "segment": "c"}}
    text = _text(statistics_table({"nodes": nodes}))
    head = _cells(text, "node")
    rows = {k: dict(zip(head, _cells(text, k))) for k in ("1", "2", "3", "all")}
    assert [rows["1"][c] for c in ("bridged", "fills", "refused")] == ["7/9", "5", "3"]
    assert [rows["3"][c] for c in ("bridged", "fills", "refused")] == ["–", "–", "–"]  # a v1 node in the same body
    assert [rows["all"][c] for c in ("bridged", "fills", "refused")] == ["9/13", "6", "3"]
