"""Live-view benchmark: packet arrival → frame drawn in headless Chromium, frame rate, responsiveness.

Not a test. ``.venv/bin/python benchmarks/view.py [--nodes 17,100] [--seconds 20]``.

Per node count N (50 Hz, 6 samples per packet, no loss: N · 8.33 packets/s):

* ``wsnmocap serve --view 0`` in its own process, body of N nodes (17: a full
  body tree — pelvis, thorax, head, scapulae, arms, hands, legs, feet; more:
  chains of 5 segments), default estimator;
* the emulator (:class:`wsnmocap.streaming.emulator.Emulator`, in a thread of
  this process) sending the simulated arm's data for every node (nodes spread
  over the packet period), each datagram's send time kept;
* the system Chromium (headless, SwiftShader WebGL, 1280×760) on the page.

After a warm-up, over ``--seconds``: the page's own latencies
(``window.__wsnmocap.latencies()``: the page's epoch clock at the end of the
animation frame that first drew a ``seg`` message minus the epoch time the
receiver stamped when the packet arrived) and where they go
(``latencyParts()``, split at the feed's stamps: receiver = arrival → the view
feed got the rows, server = → the text went to the socket, delivery = → the
page's message handler, page = → drawn); the offset between the page's clock
and ours (from the quickest of 40 ``page.evaluate`` round trips: the latencies
are only as good as it); send → drawn (the page's drawn rows joined with the
send times: this also counts the datagram's wait in ``serve``'s socket buffer,
which the receiver's arrival stamp, taken when it read the datagram, leaves
out); frames per second (``framesDrawn``, frames that redrew
the scene, over the window); CPU used (cores: our Chromium's processes by kind,
and ``serve``); how responsive the page stays: the round trip of a trivial
``page.evaluate`` and of a click on the canvas, and click dispatch → handler,
p50/p99; the 1-minute load average at the start and the end of the window (the
machine is shared: say it with every figure). Results go to
``benchmarks/results/view.json``. ``--query '?finish=1'`` stamps after
``gl.finish()`` (rasteriser done) instead of when the frame's commands were
issued.

Goals (issue 14): N = 17, p99 ≤ 50 ms and ≥ 30 frames/s; N = 100 responsive.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from bench_common import machine_info  # noqa: E402
from stall_trace import proc_stat_fields, process_cpu_s  # noqa: E402

CHROMIUM = "/usr/bin/chromium"
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
        "--disable-background-networking", "--disable-component-update", "--disable-sync"]
FULL_BODY = [  # (segment, parent)
    ("pelvis", None), ("thorax", "pelvis"), ("head", "thorax"),
    ("r_scapula", "thorax"), ("r_humerus", "r_scapula"), ("r_forearm", "r_humerus"), ("r_hand", "r_forearm"),
    ("l_scapula", "thorax"), ("l_humerus", "l_scapula"), ("l_forearm", "l_humerus"), ("l_hand", "l_forearm"),
    ("r_thigh", "pelvis"), ("r_shank", "r_thigh"), ("r_foot", "r_shank"),
    ("l_thigh", "pelvis"), ("l_shank", "l_thigh"), ("l_foot", "l_shank"),
]


def body_toml(n: int) -> str:
    if n == len(FULL_BODY):
        segs = FULL_BODY
    else:
        segs = [(f"s{i:03d}", None if i % 5 == 0 else f"s{i - 1:03d}") for i in range(n)]
    out = ['name = "bench"', "rate = 50.0", "samples_per_packet = 6"]
    for i, (s, _) in enumerate(segs):
        out += ["[[nodes]]", f"id = {i + 1}", f'segment = "{s}"']
    for s, p in segs:
        if p is not None:
            out += ["[[joints]]", f'name = "{p}-{s}"', f'parent = "{p}"', f'child = "{s}"']
    return "\n".join(out) + "\n"


def start_serve(body: Path):
    proc = subprocess.Popen([sys.executable, "-m", "wsnmocap.cli.realtime", "serve", "--body", str(body), "--udp", "0",
                             "--view", "0", "--no-status", "--duration", "600"],
                            stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True)
    found = {}
    while len(found) < 2:
        line = proc.stderr.readline()
        if not line:
            raise RuntimeError("serve ended before reporting its addresses")
        if m := re.search(r"udp://127\.0\.0\.1:(\d+)", line):
            found["udp"] = int(m.group(1))
        if m := re.search(r"3-D view on (http://\S+)", line):
            found["view"] = m.group(1)
    threading.Thread(target=proc.stderr.read, daemon=True).start()
    return proc, found["udp"], found["view"]


def _descendants(root: int) -> list[int]:
    """``root`` and every process under it (from /proc)."""
    children: dict[int, list[int]] = {}
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                ppid = int(proc_stat_fields(f"/proc/{d}/stat")[1])
            except (OSError, IndexError, ValueError):
                continue
            children.setdefault(ppid, []).append(int(d))
    out, todo = [], [root]
    while todo:
        p = todo.pop()
        out.append(p)
        todo += children.get(p, [])
    return out


def cpu_seconds(pids) -> float:
    """User + system CPU time (s) of ``pids`` (processes that ended count nothing)."""
    return float(np.nansum([process_cpu_s(p) for p in pids]))


def browser_processes() -> dict[int, str]:
    """Our Chromium's processes: pid → kind (``browser``, ``renderer``, ``gpu-process``, ``utility:network``, …)."""
    out = {}
    for p in _descendants(os.getpid()):
        try:
            cmd = Path(f"/proc/{p}/cmdline").read_bytes()
        except OSError:
            continue
        if b"chromium" in cmd:
            kind = re.search(rb"--type=([a-z-]+)", cmd)
            sub = re.search(rb"--utility-sub-type=(\w+)\.mojom\.(\w+)", cmd)
            out[p] = (kind.group(1).decode() if kind else "browser") + (f":{sub.group(1).decode()}" if sub else "")
    return out


def cpu_by_kind(procs: dict[int, str]) -> dict[str, float]:
    out: dict[str, float] = {}
    for p, kind in procs.items():
        out[kind] = out.get(kind, 0.0) + cpu_seconds([p])
    return out


def clock_offset(page, tries: int = 40) -> dict:
    """The page's epoch clock minus ours (s), from the ``page.evaluate`` round trip with the least delay.

    The latencies mix both clocks (arrival stamped here, drawing stamped in
    the page); ``uncertainty`` is half that round trip.
    """
    best = None
    for _ in range(tries):
        a = time.time()
        w = page.evaluate("() => __wsnmocap.wallNow()")
        b = time.time()
        if best is None or b - a < best[0]:
            best = (b - a, w - (a + b) / 2)
    return {"offset_ms": 1e3 * best[1], "uncertainty_ms": 1e3 * best[0] / 2}


def pct(x, q):
    return None if len(x) == 0 else float(np.percentile(np.asarray(x), q))


def spread_ms(x) -> dict:
    return {"n": len(x), "p50": 1e3 * pct(x, 50), "p90": 1e3 * pct(x, 90), "p99": 1e3 * pct(x, 99),
            "max": 1e3 * max(x)} if len(x) else {"n": 0}


PARTS = ("receiver", "server", "delivery", "page")


def probe(page, seconds: float) -> tuple[dict, float]:
    """Poke the page for ``seconds``: evaluate and click round trips, click → handler; returns figures and the time."""
    rtt, clicks = [], []
    page.evaluate("() => { window.__clicks = []; document.getElementById('scene').addEventListener('mousedown', (e) => __clicks.push(performance.now() - e.timeStamp)); }")
    t0 = time.monotonic()
    while time.monotonic() - t0 < seconds:
        a = time.perf_counter()
        page.evaluate("() => 1")
        rtt.append(time.perf_counter() - a)
        a = time.perf_counter()
        page.mouse.click(400, 300)
        clicks.append(time.perf_counter() - a)
        time.sleep(0.2)
    handler = np.asarray(page.evaluate("() => __clicks")) / 1e3
    return {"evaluate_round_trip_ms": spread_ms(rtt), "click_round_trip_ms": spread_ms(clicks),
            "click_dispatch_to_handler_ms": spread_ms(handler)}, time.monotonic() - t0


def measure_page(page, serve_pid: int, seconds: float, warmup: float) -> dict:
    page.wait_for_function("() => window.__wsnmocap && __wsnmocap.connected", timeout=30000)
    time.sleep(warmup)
    page.evaluate("() => __wsnmocap.clearLatencies()")
    procs = browser_processes()
    c0, s0, f0 = cpu_by_kind(procs), cpu_seconds([serve_pid]), page.evaluate("() => __wsnmocap.framesDrawn")
    load0 = os.getloadavg()[0]
    out, elapsed = probe(page, seconds)
    f1 = page.evaluate("() => __wsnmocap.framesDrawn")
    c1, s1 = cpu_by_kind(procs), cpu_seconds([serve_pid])
    lat = page.evaluate("() => __wsnmocap.latencies()")
    parts = np.asarray(page.evaluate("() => __wsnmocap.latencyParts()"), float).reshape(-1, len(PARTS))
    return {
        "load_average_1min": [load0, os.getloadavg()[0]], "seconds": round(elapsed, 2),
        "segments_drawn": page.evaluate("() => Object.values(__wsnmocap.segments()).filter(Boolean).length"),
        "frames_per_s": (f1 - f0) / elapsed, "latency_ms": spread_ms(lat),
        "latency_parts_ms": {k: spread_ms(parts[:, i]) for i, k in enumerate(PARTS)},
        "clock": clock_offset(page),
        "cpu_cores": {"browser": (sum(c1.values()) - sum(c0.values())) / elapsed,
                      "serve": (s1 - s0) / elapsed,
                      "browser_by_process": {k: round((c1[k] - c0.get(k, 0.0)) / elapsed, 3) for k in c1}}, **out,
    }


def start_emulator(body_path: Path, port: int, duration: float, sends: list):
    """The emulated nodes in a thread of this process, each datagram's send time (epoch s) kept in ``sends``.

    Packet arrival is stamped by ``serve`` when it reads the datagram; these
    send times also count the wait in the socket buffer before that read.
    """
    from wsnmocap.streaming import UdpSender
    from wsnmocap.streaming.body import load_body
    from wsnmocap.streaming.emulator import Emulator, load_source

    body = load_body(body_path)
    emu = Emulator(body, load_source("sim", body, duration=duration))
    udp, stop = UdpSender("127.0.0.1", port), threading.Event()

    def on_send(node_id: int, packet_index: int, _deadline: float) -> None:  # right after the datagram left
        sends[(node_id, packet_index)] = time.time()

    thread = threading.Thread(target=emu.run, args=(udp.send,), kwargs={"stop": stop, "on_send": on_send}, daemon=True)
    thread.start()

    def close() -> None:
        stop.set()
        thread.join(5.0)
        udp.close()

    return close


def sent_to_drawn(drawn_rows, sends: dict, samples_per_packet: int) -> dict:
    """Join the page's drawn rows with the send times: socket wait (send → serve read it) and send → drawn."""
    wait, total = [], []
    for node_id, index, arrival, drawn in drawn_rows:
        w = sends.get((int(node_id), (int(index) + 1) // samples_per_packet - 1))
        if w is not None:
            wait.append(arrival - w)
            total.append(drawn - w)
    return {"matched": len(total), "of": len(drawn_rows), "socket_wait_ms": spread_ms(wait), "send_to_drawn_ms": spread_ms(total)}


def measure(n: int, seconds: float, warmup: float, shot: Path | None, query: str = "") -> dict:
    from playwright.sync_api import sync_playwright

    with tempfile.TemporaryDirectory() as tmp:
        body = Path(tmp) / "body.toml"
        body.write_text(body_toml(n))
        serve, udp, url = start_serve(body)
        sends: dict = {}
        stop_emulator = start_emulator(body, udp, warmup + seconds + 60, sends)
        try:
            with sync_playwright() as pw:
                ctx = pw.chromium.launch_persistent_context(str(Path(tmp) / "profile"), executable_path=CHROMIUM,
                                                            args=ARGS, headless=True, viewport={"width": 1280, "height": 760})
                page = ctx.new_page()
                page.goto(url + query)
                r = measure_page(page, serve.pid, seconds, warmup)
                r["sent"] = sent_to_drawn(page.evaluate("() => __wsnmocap.drawnRows()"), sends, 6)
                if shot is not None:
                    page.screenshot(path=str(shot))
                ctx.close()
        finally:
            stop_emulator()
            serve.terminate()
            serve.wait(30)
    return {"nodes": n, "packets_per_s": n * 50 / 6, "page_query": query, **r}


def summary(r: dict) -> str:
    lat, parts = r["latency_ms"], r["latency_parts_ms"]
    where = ", ".join(f"{k} {v.get('p50', float('nan')):.1f}/{v.get('p99', float('nan')):.1f}" for k, v in parts.items())
    return (f"{r['nodes']} nodes{' ' + r['page_query'] if r['page_query'] else ''}: {r['frames_per_s']:.1f} frames/s, "
            f"arrival → drawn p50 {lat['p50']:.1f} ms p99 {lat['p99']:.1f} ms (p50/p99 ms: {where}); "
            f"click → handler p99 {r['click_dispatch_to_handler_ms']['p99']:.1f} ms; clock offset "
            f"{r['clock']['offset_ms']:+.1f} ± {r['clock']['uncertainty_ms']:.1f} ms; socket wait p50/p99 "
            f"{r['sent']['socket_wait_ms'].get('p50', float('nan')):.1f}/{r['sent']['socket_wait_ms'].get('p99', float('nan')):.1f} ms, "
            f"send → drawn {r['sent']['send_to_drawn_ms'].get('p50', float('nan')):.1f}/"
            f"{r['sent']['send_to_drawn_ms'].get('p99', float('nan')):.1f} ms ({r['sent']['matched']} of {r['sent']['of']}); CPU cores browser "
            f"{r['cpu_cores']['browser']:.2f} {r['cpu_cores']['browser_by_process']} serve {r['cpu_cores']['serve']:.2f}; load {r['load_average_1min'][0]:.1f} → "
            f"{r['load_average_1min'][1]:.1f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--nodes", default="17,100")
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--warmup", type=float, default=5.0)
    ap.add_argument("--out", type=Path, default=HERE / "results" / "view.json")
    ap.add_argument("--screenshots", type=Path, default=None, help="Folder for one screenshot per node count.")
    ap.add_argument("--query", default="", help="Page options, e.g. '?finish=1' or '?antialias=1' (docs/view.md).")
    a = ap.parse_args()
    runs = [{"load_average_1min_before": os.getloadavg()[0]}]
    for n in (int(x) for x in a.nodes.split(",")):
        shot = None if a.screenshots is None else a.screenshots / f"view-{n}-nodes.png"
        r = measure(n, a.seconds, a.warmup, shot, a.query)
        print(summary(r), flush=True)
        runs.append(r)
    out = {"command": " ".join(["benchmarks/view.py", *sys.argv[1:]]), "machine": machine_info(),
           "goals": {"17 nodes": "latency p99 <= 50 ms and >= 30 frames/s", "100 nodes": "responsive"}, "runs": runs}
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
