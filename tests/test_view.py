"""The live view's server, feed messages, layout and replay, without a browser (see test_view_browser.py)."""

from __future__ import annotations

import asyncio
import json
import math
import time
import tomllib
import urllib.error
import urllib.request
from importlib import resources
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from click.testing import CliRunner

from wsnmocap.cli import main
from wsnmocap.hybrid.bridged import FILL_PACKETS
from wsnmocap.io import RecordingWriter, read_recording
from wsnmocap.streaming import arm_body
from wsnmocap.view import LiveFeed, Replay, ViewServer, body_layout
from wsnmocap.view.layout import FALLBACK_LENGTH, make_layout
from wsnmocap.view.live import node_status, rows_message
from wsnmocap.view.server import STATIC_FILES, encode_messages, stamp_sent

ROOT = Path(__file__).resolve().parents[1]


# -- layout --------------------------------------------------------------------------
def test_layout_chains_segments_through_the_joints():
    lay = make_layout([(1, "thorax"), (2, "humerus"), (3, "forearm"), (4, "gizmo")],
                      [("shoulder", "thorax", "humerus"), ("elbow", "humerus", "forearm")],
                      rate=50, samples_per_packet=6, lengths={"forearm": 0.31})
    seg = {s["name"]: s for s in lay["segments"]}
    assert [seg[n]["parent"] for n in ("thorax", "humerus", "forearm", "gizmo")] == [None, "thorax", "humerus", None]
    assert (seg["humerus"]["length"], seg["forearm"]["length"], seg["gizmo"]["length"]) == (0.30, 0.31, FALLBACK_LENGTH)
    assert lay["packet_period_s"] == pytest.approx(0.12)
    assert body_layout(arm_body())["strategy"] == "slerp"


@pytest.mark.parametrize("joints, lengths, match", [
    ([("elbow", "humerus", "hand")], {}, "child 'hand' is no node's segment"),
    ([("a", "humerus", "forearm"), ("b", "forearm", "forearm2")], {}, "forearm2"),
    ([], {"humerus": -1.0}, r"lengths\['humerus'\]"),
])
def test_layout_errors_name_the_culprit(joints, lengths, match):
    with pytest.raises(ValueError, match=match):
        make_layout([(1, "humerus"), (2, "forearm")], joints, rate=50, samples_per_packet=6, lengths=lengths)


def test_two_parents_are_refused():
    with pytest.raises(ValueError, match="two parents"):
        make_layout([(1, "a"), (2, "b"), (3, "c")], [("j1", "a", "c"), ("j2", "b", "c")], rate=50, samples_per_packet=6)


# -- server ----------------------------------------------------------------------------
def _get(url, headers=None):
    req = urllib.request.Request(url, headers=headers or {})
    with urllib.request.urlopen(req, timeout=5) as r:
        return r.status, r.headers.get("Content-Type"), r.read()


def _unstamped(text: str, before: float, after: float) -> list:
    """The messages of one feed text, checking it ends with the ``sent`` stamp taken between ``before`` and ``after``."""
    msgs = json.loads(text)
    *rest, stamp = msgs
    assert stamp["type"] == "sent" and before <= stamp["wall"] <= after
    assert all(m.get("type") != "sent" for m in rest)
    return rest


async def _ws_messages(url, n, origin=None, send=None):
    from websockets.asyncio.client import connect

    out = []
    t0 = time.time()
    async with connect(url, origin=origin, open_timeout=5) as ws:
        if send is not None:
            await ws.send(send)
        while len(out) < n:
            text = await asyncio.wait_for(ws.recv(), 5)
            out.extend(_unstamped(text, t0, time.time()))
    return out


def test_server_serves_the_packaged_page_and_refuses_foreign_origins():
    with ViewServer(hello=lambda: {"type": "hello", "x": 1}) as srv:
        for path, (name, kind) in STATIC_FILES.items():
            status, ctype, body = _get(srv.url.rstrip("/") + path)
            assert (status, ctype) == (200, kind)
            assert body == resources.files("wsnmocap.view").joinpath("static", name).read_bytes()
        with pytest.raises(urllib.error.HTTPError) as exc:
            _get(srv.url + "secret.txt")
        assert exc.value.code == 404
        feed = f"ws://127.0.0.1:{srv.port}/feed"
        own = asyncio.run(_ws_messages(feed, 1, origin=f"http://127.0.0.1:{srv.port}"))
        assert own == [{"type": "hello", "x": 1}]
        from websockets.exceptions import InvalidStatus

        with pytest.raises(InvalidStatus):
            asyncio.run(_ws_messages(feed, 1, origin="http://evil.example"))
        assert srv.origins_refused == 1
    assert srv.host == "127.0.0.1"


def test_published_messages_reach_a_client_in_order_and_commands_reach_the_owner():
    got = []
    srv = ViewServer(hello=lambda: {"type": "hello"}, on_command=got.append).start()
    try:
        async def run():
            from websockets.asyncio.client import connect

            async with connect(f"ws://127.0.0.1:{srv.port}/feed") as ws:
                t0 = time.time()
                assert _unstamped(await ws.recv(), t0 - 5, time.time()) == [{"type": "hello"}]
                await ws.send(json.dumps({"cmd": "pause"}))
                await ws.send("not json")
                for k in range(200):
                    srv.publish([{"type": "n", "k": k}])
                texts, got_msgs = 0, []
                while len(got_msgs) < 200:
                    got_msgs += _unstamped(await asyncio.wait_for(ws.recv(), 5), t0, time.time())
                    texts += 1
                return texts, got_msgs

        texts, msgs = asyncio.run(run())
        assert msgs == [{"type": "n", "k": k} for k in range(200)]  # all, in order
        assert texts < 200  # published faster than the loop sends: coalesced
        assert got == [{"cmd": "pause"}] and srv.command_errors == 1
    finally:
        srv.close()
    srv.close()  # twice is fine


def test_sent_stamp_is_appended_to_the_encoded_array():
    text = encode_messages([{"type": "a", "x": [1.5, None]}])
    assert json.loads(stamp_sent(text, 1765859000.125)) == [{"type": "a", "x": [1.5, None]},
                                                            {"type": "sent", "wall": 1765859000.125}]
    for bad in ("[]", "{}", ""):
        with pytest.raises(ValueError, match="non-empty JSON array"):
            stamp_sent(bad, 1.0)


def test_server_arguments_are_checked():
    for kw, match in (({"port": 70000}, "port"), ({"host": ""}, "host"), ({"queue_size": 0}, "queue_size")):
        with pytest.raises(ValueError, match=match):
            ViewServer(hello=dict, **kw)


def test_package_data_ships_every_static_file():
    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())
    globs = cfg["tool"]["setuptools"]["package-data"]["wsnmocap.view"]
    static = ROOT / "src" / "wsnmocap" / "view" / "static"
    shipped = {p for g in globs for p in static.parent.glob(g)}
    assert {static / name for name, _ in STATIC_FILES.values()} <= shipped


# -- live messages -----------------------------------------------------------------------
def test_rows_message_is_strict_json_with_nulls_for_nan():
    q = np.array([[1.0, 0, 0, 0], [np.nan] * 4])
    m = rows_message("forearm", 2, [1.0, 1.02], q, [False, True], [50, 51], lam=1, arrival_wall=5.0)
    assert m["q"] == [[1.0, 0.0, 0.0, 0.0], [None] * 4]
    assert (m["in_gap"], m["index"], m["lam"]) == ([False, True], [50, 51], 1)
    json.dumps(m, allow_nan=False)


@pytest.mark.parametrize("since, in_gap, gap_s", [(0.05, False, 0.0), (0.18, False, 0.0), (0.181, True, 0.061), (None, True, None)])
def test_node_status_gap_is_a_missing_packet(since, in_gap, gap_s):
    counts = {"segment": "humerus", "received": 90, "lost": 10, "crc_errors": 3, "stale": 1, "restarts": 2, "resyncs": 1}
    row = node_status(counts, since_last_s=since, packets_per_s=8.3, packet_period_s=0.12, lam=6)
    assert (row["in_gap"], row["gap_s"]) == (in_gap, gap_s if gap_s is None else pytest.approx(gap_s))
    assert (row["loss_pct"], row["crc_errors"], row["conflicts"]) == (10.0, 3, 4)


class _Recorder:
    def __init__(self):
        self.batches = []

    def publish(self, msgs):
        self.batches.append(msgs)


def test_live_feed_sends_each_update_at_once_and_status_at_its_interval():
    clock = SimpleNamespace(t=100.0)
    srv = _Recorder()
    stats = {"datagrams": 7, "segment_updates": 3, "decode_errors": {"crc": 2}, "unknown_nodes": {},
             "nodes": {1: {"segment": "humerus", "received": 3, "lost": 1}, 2: {"segment": "forearm", "received": 0, "lost": 0}}}
    feed = LiveFeed(srv, body_layout(arm_body()), statistics=lambda: stats, clock=lambda: clock.t, wall=lambda: 1e9 + clock.t)
    u = SimpleNamespace(node_id=1, segment="humerus", t=np.array([99.9, 99.92]), q=np.tile([1.0, 0, 0, 0], (2, 1)),
                        in_gap=np.array([True, False]), sample_index=np.array([10, 11]), lam=1, arrival_time=99.95)
    feed.on_segment(u)
    seg, status = srv.batches[0]
    assert seg["type"] == "seg" and seg["arrival_wall"] == pytest.approx(1e9 + 99.95)
    assert seg["released_wall"] == pytest.approx(1e9 + 100.0)  # the feed got the rows at receiver time 100
    rows = {r["node_id"]: r for r in status["nodes"]}
    assert rows[1]["since_last_s"] == pytest.approx(0.05) and not rows[1]["in_gap"]
    assert rows[2]["in_gap"] and rows[2]["since_last_s"] is None
    assert status["session"]["decode_errors"] == 2
    clock.t = 100.2  # before the next status is due: the update goes alone
    feed.on_segment(u)
    assert [m["type"] for m in srv.batches[1]] == ["seg"]
    clock.t = 100.5
    stats["nodes"][1]["received"] = 6
    feed.on_segment(u)
    assert srv.batches[2][1]["nodes"][0]["packets_per_s"] == pytest.approx(6.0)  # 3 packets in 0.5 s
    feed.on_joint(SimpleNamespace(name="elbow", t=np.array([1.0]), angle_rad=np.array([np.nan]), in_gap=np.array([True])))
    assert srv.batches[3] == [{"type": "joint", "name": "elbow", "t": [1.0], "angle": [None], "in_gap": [True]}]


# -- replay ----------------------------------------------------------------------------------
def _recording(path):
    """Two nodes at 50 Hz, 6 samples a packet, 2 s; the forearm loses packets 5 and 6 (samples 30..41)."""
    body = arm_body()
    from wsnmocap.streaming.recorder import body_to_dict

    w = RecordingWriter(path, {"body": body_to_dict(body)})
    zeros = np.zeros((6, 3))
    for nid, seg in ((1, "humerus"), (2, "forearm")):
        w.add_node(str(nid), seg, {"rate": 50.0, "samples_per_packet": 6})
        for k in range(17):
            if nid == 2 and k in (5, 6):
                continue
            w.append_packet(str(nid), 10.0 + 0.12 * (k + 1), k, 6 * k, zeros, zeros, zeros)
        t = 10.02 + np.arange(102) / 50.0  # the recording's clock: packet k's last sample at its arrival
        ang = 0.01 * np.arange(102)
        q = np.stack([np.cos(ang / 2), np.zeros(102), np.sin(ang / 2), np.zeros(102)], axis=1)
        gap = np.zeros(102, bool)
        lam = np.zeros(102, np.int64)
        if nid == 2:
            gap[30:42] = True
            lam[42] = 12
        w.append_estimates(str(nid), t, q, gap, lam)
    w.append_joint("elbow", 10.02 + np.arange(102) / 50.0, np.zeros(102))
    w.close()
    return read_recording(path)


def test_replay_sends_the_rows_between_two_positions_and_counts_up_to_the_position(tmp_path):
    rep = Replay(_recording(tmp_path / "r.h5"))
    assert rep.hello()["mode"] == "replay" and rep.duration == pytest.approx(101 / 50)
    assert [s["name"] for s in rep.hello()["segments"]] == ["humerus", "forearm"]
    msgs = rep.rows_between(10.01, 10.11)  # samples 0..4 (t = 10.02 … 10.10)
    seg = {m["segment"]: m for m in msgs if m["type"] == "seg"}
    assert seg["forearm"]["index"] == [0, 1, 2, 3, 4]
    assert seg["humerus"]["q"][1] == pytest.approx([math.cos(0.005), 0, math.sin(0.005), 0])
    (joint,) = [m for m in msgs if m["type"] == "joint"]
    assert joint["in_gap"] == [False] * 5
    gap_joint = [m for m in rep.rows_between(10.61, 10.65) if m["type"] == "joint"][0]
    assert gap_joint["in_gap"] == [True, True]  # the forearm's lost samples 30, 31
    rep.position = 10.0 + 0.9  # inside the forearm's gap: its last packet (k=4) arrived at 10.60
    rows = {r["segment"]: r for r in rep.status()["nodes"]}
    assert rows["forearm"]["received"] == 5 and rows["forearm"]["in_gap"]
    assert rows["forearm"]["since_last_s"] == pytest.approx(0.30)
    assert rows["humerus"]["received"] == 7 and not rows["humerus"]["in_gap"]
    rep.position = 12.0
    rows = {r["segment"]: r for r in rep.status()["nodes"]}
    assert (rows["forearm"]["lost"], rows["forearm"]["received"]) == (2, 14)


def test_replay_sends_a_late_correction_when_the_post_gap_packet_arrived(tmp_path):
    rec = _recording(tmp_path / "r.h5")
    t = 10.02 + np.arange(30, 42) / 50.0  # the forearm's lost samples 30..41, rebuilt half a radian further
    ang = 0.01 * np.arange(30, 42) + 0.5
    q = np.stack([np.cos(ang / 2), 0 * ang, np.sin(ang / 2), 0 * ang], axis=1)
    cols = {"sample_index": np.arange(1030, 1042), "session": np.zeros(12, np.int64), "seq": np.full(12, 7),
            "t": t, "q": q}
    rep = Replay(rec, corrections={2: cols, 9: cols})  # node 9 is not in the recording: ignored
    assert len(rep.corrections) == 1
    # The fill reads the post-gap packet (k = 7) and FILL_PACKETS - 1 more: the last of them, k = 6 + FILL_PACKETS,
    # arrives at 10.0 + 0.12 (7 + FILL_PACKETS); the correction goes out then, after that slice's rows.
    out = 10.0 + 0.12 * (7 + FILL_PACKETS)
    assert not [m for m in rep.rows_between(10.5, out - 0.01) if m["type"] == "correction"]
    msgs = rep.rows_between(out - 0.01, out + 0.01)
    assert msgs[-1]["type"] == "correction" and all(m["type"] != "correction" for m in msgs[:-1])
    c = msgs[-1]
    assert c["segment"] == "forearm" and c["seq"] == 7 and c["index"] == list(range(30, 42))  # the replay's numbering
    assert np.allclose(c["q"], q) and np.allclose(c["t"], t)
    (elbow,) = c["joints"]  # humerus at 0.01 i, forearm rebuilt at 0.01 i + 0.5: the elbow is at 0.5 rad there
    assert elbow["name"] == "elbow" and np.allclose(elbow["t"], t) and np.allclose(elbow["angle"], 0.5)
    # A seek's refill has it once the replay is past the post-gap packet, not before (positions are 10.02 + s).
    rep.seek(out + 0.02 - 10.02)
    assert [m["type"] for m in rep.rows_between(rep.position - rep.window, rep.position)].count("correction") == 1
    rep.seek(out - 0.05 - 10.02)
    assert [m["type"] for m in rep.rows_between(rep.position - rep.window, rep.position)].count("correction") == 0
    assert Replay(rec).corrections == []


def test_replay_commands(tmp_path):
    rep = Replay(_recording(tmp_path / "r.h5"), window=0.5)
    rep.server = srv = _Recorder()
    rep.command({"cmd": "seek", "t": 1.0})
    reset = srv.batches[0]
    assert reset[0] == {"type": "reset"} and rep.position == pytest.approx(11.02)
    seg = [m for m in reset if m["type"] == "seg"][0]
    assert seg["t"][0] == pytest.approx(10.54) and seg["t"][-1] == pytest.approx(11.02)
    assert srv.batches[-1][-1] == {"type": "replay", "position": pytest.approx(1.0), "duration": pytest.approx(2.02),
                                   "speed": 1.0, "paused": False}
    rep.command({"cmd": "speed", "value": 4})
    rep.command({"cmd": "pause"})
    assert (rep.speed, rep.paused) == (4.0, True)
    rep.command({"cmd": "seek", "t": 99})
    assert rep.position == rep.t1
    for bad in ({"cmd": "speed", "value": 100}, {"cmd": "fly"}, {"cmd": "seek", "t": "nan"}):
        with pytest.raises(ValueError):
            rep.command(bad)


def test_replay_plays_in_time(tmp_path):
    rep = Replay(_recording(tmp_path / "r.h5"), speed=4.0, tick=0.01)
    rep.server = srv = _Recorder()

    async def run():
        t0 = time.monotonic()
        task = asyncio.ensure_future(rep.play())
        await asyncio.sleep(0.25)
        task.cancel()
        return time.monotonic() - t0

    elapsed = asyncio.run(run())
    sent = [i for b in srv.batches for m in b if m["type"] == "seg" and m["segment"] == "humerus" for i in m["index"]]
    assert sent == list(range(len(sent)))  # every row once, in order, from the first
    # never ahead of wall time × speed (row 0 is at the start); behind only by the loop's start-up
    assert 0.5 * 50 <= len(sent) - 1 <= elapsed * 4 * 50 + 1e-6


def test_view_command_errors(tmp_path):
    bad = tmp_path / "x.h5"
    bad.write_bytes(b"not hdf5")
    r = CliRunner().invoke(main, ["view", str(bad), "--port", "0", "--duration", "0.1"])
    assert r.exit_code == 2 and "RECORDING" in r.output
    r = CliRunner().invoke(main, ["view", "--help"])
    assert r.exit_code == 0 and "pause, seek and speed" in r.output
