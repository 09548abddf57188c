"""The live 3-D view in a real browser: `serve --view` fed by an emulated arm, read back from the page.

Chromium from the Debian packages, driven by Playwright (its own browser
download is never used: ``executable_path`` points at the system Chromium).
The page's ``window.__wsnmocap`` hook returns, per segment, the model matrix
the last animation frame drew with and the time / sample index of the row it
shows. The test checks the drawn rotation against the session's own estimate
of that same sample (read from the session's recording) and against the
simulator's true orientation, that a forced gap of the forearm node turns it
grey while the humerus stays live, and saves a screenshot under
``test-artifacts/`` (ignored by git; the README figure is one of these).

Skips with a message when Chromium or Playwright is missing (``make test``
installs both).
"""

from __future__ import annotations

import dataclasses
import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from wsnmocap.io import read_recording
from wsnmocap.simulation import ElbowFlexion, simulate_arm
from wsnmocap.streaming import UdpSender, arm_body
from wsnmocap.streaming.emulator import Emulator, load_source

CHROMIUM = os.environ.get("WSNMOCAP_CHROMIUM", "/usr/bin/chromium")
ARTIFACTS = Path(__file__).resolve().parents[1] / "test-artifacts"
#: Flags that keep headless Chromium off the network and quiet.
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]
DURATION = 8.0  # s of emulated arm
GAP_AT, GAP_PACKETS = 30, 20  # the forearm loses packets 30..49: samples 180..299, 3.6 s .. 6.0 s
WAIT = 90.0


def _require_browser():
    if not Path(CHROMIUM).exists():
        pytest.skip(f"no Chromium at {CHROMIUM} (make test installs it: apt-get install -y chromium)")
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        pytest.skip("playwright is not installed (pip install -e '.[test]')")


def launch_browser(pw, tmp_path):
    """Headless system Chromium with a fresh profile (also used by benchmarks/view.py)."""
    return pw.chromium.launch_persistent_context(
        str(tmp_path / "chromium-profile"), executable_path=CHROMIUM, args=CHROMIUM_ARGS,
        headless=True, viewport={"width": 1280, "height": 760})


def open_page(browser, url):
    """A new page on ``url``, connected and with its layout; returns it and the list its script errors go to."""
    page = browser.new_page()
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(url)
    page.wait_for_function("() => window.__wsnmocap && __wsnmocap.connected && __wsnmocap.layout", timeout=20000)
    return page, errors


def start_serve(record: Path):
    cmd = [sys.executable, "-m", "wsnmocap.cli.realtime", "serve", "--udp", "0", "--view", "0", "--no-status",
           "--record", str(record), "--duration", "60"]
    proc = subprocess.Popen(cmd, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True)
    found: dict = {}
    lines: list[str] = []
    deadline = time.monotonic() + WAIT
    while ("udp" not in found or "view" not in found) and time.monotonic() < deadline:
        line = proc.stderr.readline()
        if not line:
            break
        lines.append(line)
        if m := re.search(r"udp://127\.0\.0\.1:(\d+)", line):
            found["udp"] = int(m.group(1))
        if m := re.search(r"3-D view on (http://\S+)", line):
            found["view"] = m.group(1)
    if "udp" not in found or "view" not in found:
        proc.kill()
        raise AssertionError("serve did not report its addresses:\n" + "".join(lines))
    threading.Thread(target=proc.stderr.read, daemon=True).start()  # keep the pipe drained
    return proc, found["udp"], found["view"]


def rotation_from_model(model, scale) -> np.ndarray:
    """The 3×3 rotation inside a column-major ``T · R · S`` matrix."""
    m = np.asarray(model, float).reshape(4, 4).T
    return m[:3, :3] / np.asarray(scale, float)[None, :]


def rotation_of(q) -> np.ndarray:
    """Rotation matrix of a Hamilton, scalar-first quaternion (sensor → ENU), written out independently."""
    w, x, y, z = np.asarray(q, float) / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def angle_deg(R1, R2) -> float:
    c = (np.trace(R1.T @ R2) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def test_live_view_draws_the_estimates_and_greys_a_node_in_a_gap(tmp_path):
    _require_browser()
    from playwright.sync_api import sync_playwright

    body = arm_body()
    signals = load_source("sim:elbow", body, duration=DURATION)
    truth = simulate_arm(ElbowFlexion(), duration=DURATION, rate=body.rate, seed=0)
    record = tmp_path / "live.h5"
    proc, udp_port, url = start_serve(record)
    snapshots: list = []
    try:
        with sync_playwright() as pw:
            browser = launch_browser(pw, tmp_path)
            page, errors = open_page(browser, url)
            emu = Emulator(body, signals, loss={2: f"burst:at={GAP_AT * body.samples_per_packet},packets={GAP_PACKETS}"})
            sender = UdpSender("127.0.0.1", udp_port)
            t_start = time.monotonic()
            # Playwright's sync API belongs to this thread: poll here, emulate in a thread.
            emu_thread = threading.Thread(target=emu.run, args=(sender.send,), daemon=True)
            emu_thread.start()
            while emu_thread.is_alive() and time.monotonic() - t_start < WAIT:
                snap = page.evaluate("() => ({segments: __wsnmocap.segments(), status: __wsnmocap.status})")
                snapshots.append((time.monotonic() - t_start, snap))
                if abs(time.monotonic() - t_start - 4.6) < 0.06:
                    ARTIFACTS.mkdir(exist_ok=True)
                    page.screenshot(path=str(ARTIFACTS / "view-live-gap.png"))
                time.sleep(0.05)
            emu_thread.join(5.0)
            sender.close()
            time.sleep(0.5)
            joints = page.evaluate("() => __wsnmocap.joints()")
            ARTIFACTS.mkdir(exist_ok=True)
            page.screenshot(path=str(ARTIFACTS / "view-live.png"))
            page.screenshot(path=str(tmp_path / "view-live.png"))
            browser.close()
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(10)
    assert errors == []
    rec = read_recording(record)
    est = {n.segment: n.estimates for n in rec.nodes.values()}

    # 1. What the page drew is the session's estimate of the sample it says it shows (≤ 1°),
    #    and close to the simulated truth of that sample (the filter's own error included).
    matched = {"humerus": [], "forearm": []}
    for _, snap in snapshots:
        for seg, drawn in snap["segments"].items():
            if drawn is None:
                continue
            e = est[seg]
            i = int(np.argmin(np.abs(e.t - drawn["t"])))
            assert abs(e.t[i] - drawn["t"]) < 1e-6, f"{seg}: the page shows t={drawn['t']}, which the session never estimated"
            R_page = rotation_from_model(drawn["model"], drawn["scale"])
            assert np.allclose(R_page @ R_page.T, np.eye(3), atol=1e-4)
            to_est = angle_deg(R_page, rotation_of(e.q[i]))
            to_truth = angle_deg(R_page, rotation_of(truth.nodes[seg].q[drawn["index"]]))
            matched[seg].append((to_est, to_truth))
    for seg, rows in matched.items():
        rows = np.array(rows)
        assert len(rows) >= 20, f"{seg}: only {len(rows)} snapshots"
        assert rows[:, 0].max() <= 1.0, f"{seg}: drawn vs estimated, max {rows[:, 0].max():.3f}°"
        assert rows[:, 1].max() <= 10.0, f"{seg}: drawn vs simulated truth, max {rows[:, 1].max():.2f}°"
    assert np.median(np.array(matched["humerus"])[:, 1]) <= 1.0

    # 2. The forced gap. The emulation's clock is the humerus sample the page shows (wall time since the
    #    start drifts when the machine is loaded): while the humerus shows packets GAP_AT + 3 … the end of
    #    the gap, the forearm has been silent for at least 3.5 packet periods.
    P = body.samples_per_packet
    drawn = [s["segments"] for _, s in snapshots if s["segments"]["humerus"] and s["segments"]["forearm"]]
    status = {id(s["segments"]): s["status"] for _, s in snapshots}
    in_gap = [d for d in drawn if GAP_AT + 3 <= d["humerus"]["index"] // P < GAP_AT + GAP_PACKETS]
    assert len(in_gap) >= 3
    for d in in_gap:
        assert d["forearm"]["grey"] is True
        assert d["forearm"]["index"] == GAP_AT * P - 1  # frozen at the last sample before the gap
    assert any(r["in_gap"] for d in in_gap if status[id(d)] for r in status[id(d)]["nodes"] if r["segment"] == "forearm")
    # A live node is drawn grey only when its data is late by 1.5 packet periods + 0.1 s; on a loaded
    # machine (the suite runs beside others) a delivery can be that late, so ask for most polls, not all.
    assert np.mean([d["humerus"]["grey"] is False for d in in_gap]) >= 0.8
    # ... and the forearm comes back after the gap.
    late = [d for d in drawn if d["humerus"]["index"] // P >= GAP_AT + GAP_PACKETS + 2]
    assert late and np.mean([d["forearm"]["grey"] is False for d in late]) >= 0.8
    # The strip chart holds the gap rows the receiver filled in for the lost samples.
    assert joints["elbow"]["gaps"] > 0
    assert (ARTIFACTS / "view-live.png").stat().st_size > 10_000


def _about_z(angle):
    a = np.asarray(angle, float)
    return np.stack([np.cos(a / 2), 0 * a, 0 * a, np.sin(a / 2)], axis=-1)


def _rows(node_id, segment, first, n, angle, lam=0):
    """A receiver-like segment update: samples first … first+n-1 at 50 Hz, the first ``lam`` of them held."""
    from types import SimpleNamespace

    index = np.arange(first, first + n)
    return SimpleNamespace(node_id=node_id, segment=segment, seq=(first + n) // 6 - 1, session=0,
                           sample_index=index, t=100.0 + index / 50.0, q=_about_z(angle),
                           in_gap=np.arange(n) < lam, lam=lam, arrival_time=time.monotonic())


def test_a_late_correction_redraws_the_gap_as_rebuilt(tmp_path):
    """Wire v2: a correction after the post-gap packet turns the chart's held gap (red) into rebuilt rows (blue)
    with the recomputed elbow angle; the forearm is grey while silent and not once the data is back."""
    _require_browser()
    from types import SimpleNamespace

    from playwright.sync_api import sync_playwright

    from wsnmocap.cli.view import start_live_view

    true_angle = lambda i: 0.9 + 0.6 * np.sin(np.asarray(i) / 15.0)  # noqa: E731  elbow angle (rad) of sample i, in (0, π)
    server, feed = start_live_view(arm_body(), 0)
    try:
        with sync_playwright() as pw:
            browser = launch_browser(pw, tmp_path)
            page, errors = open_page(browser, server.url)

            def joint(first, n, angle, gap):
                feed.on_joint(SimpleNamespace(name="elbow", t=100.0 + np.arange(first, first + n) / 50.0,
                                              angle_rad=np.asarray(angle, float), in_gap=np.asarray(gap)))

            feed.on_segment(_rows(1, "humerus", 0, 120, np.zeros(120)))
            feed.on_segment(_rows(2, "forearm", 0, 48, true_angle(range(48))))
            joint(0, 48, true_angle(range(48)), np.zeros(48, bool))
            page.wait_for_function("() => __wsnmocap.segments().forearm && __wsnmocap.segments().forearm.grey", timeout=10000)
            # The post-gap packet: 24 lost samples (48..71) held at sample 47's value, then 6 fresh ones.
            held = np.r_[np.full(24, true_angle(47)), true_angle(range(72, 78))]
            feed.on_segment(_rows(2, "forearm", 48, 30, held, lam=24))
            joint(48, 30, held, np.arange(30) < 24)
            gap_t = 100.0 + 60 / 50.0
            page.wait_for_function("() => !__wsnmocap.segments().forearm.grey && __wsnmocap.jointRows('elbow').t.length === 78",
                                   timeout=10000)
            page.wait_for_function(f"() => {{ const c = __wsnmocap.chartColour('elbow', {gap_t}); return c && c[0] > c[2] + 20; }}",
                                   timeout=10000)  # held: red
            before = page.evaluate("() => __wsnmocap.jointRows('elbow')")
            feed.on_correction(SimpleNamespace(node_id=2, segment="forearm", seq=12, session=0,
                                               sample_index=np.arange(48, 72), t=100.0 + np.arange(48, 72) / 50.0,
                                               q=_about_z(true_angle(range(48, 72))), published_time=time.monotonic()))
            page.wait_for_function(f"() => {{ const c = __wsnmocap.chartColour('elbow', {gap_t}); return c && c[2] > c[0] + 20; }}",
                                   timeout=10000)  # rebuilt: blue
            after = page.evaluate("() => __wsnmocap.jointRows('elbow')")
            rebuilt = page.evaluate("() => __wsnmocap.rebuiltRows()")
            page.wait_for_timeout(300)  # the link panel is refreshed every 200 ms
            ARTIFACTS.mkdir(exist_ok=True)
            page.screenshot(path=str(ARTIFACTS / "view-correction.png"))
            browser.close()
    finally:
        server.close()
    assert errors == []
    gap = np.arange(78) >= 48
    gap[72:] = False
    assert before["gap"] == gap.tolist() and not any(before["rebuilt"])
    assert np.allclose(before["angle"][48:72], true_angle(47))
    assert after["rebuilt"] == gap.tolist() and after["gap"] == gap.tolist()  # still lost samples, now rebuilt
    assert np.allclose(after["angle"], true_angle(range(78)), atol=1e-9)  # the recomputed elbow angle everywhere
    assert rebuilt == {"humerus": 0, "forearm": 24}


def test_a_v2_session_shows_its_late_corrections(tmp_path):
    """End to end, wire v2: emulated arm (v2 packets, the forearm loses 4 packets) → UDP → the session with
    ``bridge+fill`` → the view feed → the page. The gap is drawn rebuilt (blue) with the elbow angle of the
    session's corrected rows (its recording with the corrections applied)."""
    _require_browser()
    from playwright.sync_api import sync_playwright
    from test_realtime_e2e import start_session, stop_session, wait_for

    from wsnmocap import joints
    from wsnmocap.cli.view import start_live_view
    from wsnmocap.streaming import ReceiverSettings
    from wsnmocap.streaming.corrections import apply_corrections, read_corrections
    from wsnmocap.streaming.session import ServeConfig, warm_up, with_strategy

    body = with_strategy(dataclasses.replace(arm_body(receiver=ReceiverSettings(jump_tolerance=None)), wire_format="v2"),
                         "bridge+fill")
    P, first_lost, n_lost = body.samples_per_packet, 25, 4
    record = tmp_path / "v2.h5"
    warm_up(body)  # compile the bridge+fill kernels here: a cold cache on a busy machine outlasts the session's start-up wait
    server, feed = start_live_view(body, 0)
    session, th, out = start_session(ServeConfig(body=body, udp_ports=(0,), record=record, status=False), listeners=[feed])
    feed.statistics = session.receiver.statistics
    try:
        with sync_playwright() as pw:
            browser = launch_browser(pw, tmp_path)
            page, errors = open_page(browser, server.url)
            emu = Emulator(body, load_source("sim:elbow", body, duration=5.0),
                           loss={2: f"burst:at={first_lost * P},packets={n_lost}"}, packet_format="v2")
            with UdpSender("127.0.0.1", session.udp_addresses[0][1]) as udp:
                sent = emu.run(udp.send)
            wait_for(lambda: session.receiver.stats.datagrams >= sum(c.sent for c in sent.nodes.values()), what="datagrams")
            page.wait_for_function("() => __wsnmocap.corrections >= 1", timeout=20000)
            gap_t = page.evaluate(f"() => {{ const J = __wsnmocap.jointRows('elbow'); return J.t[J.rebuilt.indexOf(true) + {n_lost * P // 2}]; }}")
            page.wait_for_function(f"() => {{ const c = __wsnmocap.chartColour('elbow', {gap_t}); return c && c[2] > c[0] + 20; }}",
                                   timeout=10000)
            rows = page.evaluate("() => __wsnmocap.jointRows('elbow')")
            rebuilt = page.evaluate("() => __wsnmocap.rebuiltRows()")
            ARTIFACTS.mkdir(exist_ok=True)
            page.screenshot(path=str(ARTIFACTS / "view-v2-correction.png"))
            browser.close()
    finally:
        result = stop_session(session, th, out)
        server.close()
    assert errors == [] and result.errors == []
    assert rebuilt == {"humerus": 0, "forearm": n_lost * P}
    t, angle, gap, marked = (np.asarray(rows[k]) for k in ("t", "angle", "gap", "rebuilt"))
    assert marked.sum() == n_lost * P and np.all(gap[marked])  # the lost samples, now rebuilt, still gap rows
    # The session's own rows with its corrections applied give the same elbow angles.
    rec = read_recording(record)
    hum, fore = rec.nodes["1"].estimates, rec.nodes["2"].estimates
    idx = np.rint((fore.t - rec.nodes["2"].t0) * body.rate).astype(np.int64)
    corr = read_corrections(record)[2]
    q_fore = apply_corrections(idx + corr["sample_index"][0] - idx[np.argmin(np.abs(fore.t - corr["t"][0]))], 0,
                               fore.q, corr)
    k = np.searchsorted(fore.t, t[marked] - 1e-6)
    held = np.searchsorted(hum.t, t[marked], side="right") - 1
    expect = joints.relative_rotation_angle(hum.q[held], q_fore[k])
    assert np.allclose(angle[marked], expect, atol=1e-9)
    assert not np.allclose(angle[marked], joints.relative_rotation_angle(hum.q[held], fore.q[k]), atol=1e-3)  # not held
