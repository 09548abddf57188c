"""Throughput of wsnmocap's filters and single-frame estimators against ahrs, imufusion and vqf.

Run by ``make bench`` (``.venv/bin/python benchmarks/run.py``). Everything is
measured in this one process on one seeded synthetic 9-axis sequence
(100,000 samples at 100 Hz: gyro rad/s, accelerometer m/s², magnetometer µT).

* numba: the first call of each of our methods (compilation) is timed apart
  and not counted in throughput. This process compiles into a fresh temporary
  ``NUMBA_CACHE_DIR``, so "first call" is a real compile whatever the state of
  the repository's ``__pycache__``.
* Throughput: best of several ``time.perf_counter`` repeats (GC paused), each
  call doing the whole job on fresh objects (filter construction included).
  Each call's CPU time of this thread (``time.thread_time``) is recorded too,
  and every ratio is also given in CPU time: it leaves out the time other
  processes held the core, so on a shared machine it moves less between runs
  (the goal's status is judged on the wall-time ratio).
  The compiled batches and their peer vqf are timed in interleaved rounds, so a
  burst of load from another process cannot favour one side of a ratio.
* Pipeline rows: ``LossTolerantEstimator.run`` (the product's job: filter +
  loss recovery) for every default strategy of ``wsnmocap eval`` on the same
  sequence with 10 % Gilbert–Elliott loss (``PIPELINE_LOSS``, seed fixed),
  timed in the same interleaved rounds as ``BasicVQF`` (which sees no loss).
  To add a row, append to the list ``pipeline_specs`` returns.
  The slow pure-Python peer (ahrs) is timed on the first 10,000 samples and
  reported per sample.
* Cold start: two fresh interpreters run ``Madgwick().run`` on 200 samples
  against an initially empty numba cache: the first compiles and writes the
  cache, the second loads it.

Results go to ``benchmarks/results/bench.json``. Quaternions (for the sanity
error column) are Hamilton, scalar first, sensor→ENU.
"""

from __future__ import annotations

import atexit
import os
import shutil
import sys
import tempfile

# Must precede every numba import (numba reads its configuration once).
_NUMBA_CACHE = tempfile.mkdtemp(prefix="wsnmocap-bench-numba-")
os.environ["NUMBA_CACHE_DIR"] = _NUMBA_CACHE
atexit.register(shutil.rmtree, _NUMBA_CACHE, ignore_errors=True)

import argparse  # noqa: E402
import datetime as _dt  # noqa: E402
import json  # noqa: E402
import subprocess  # noqa: E402
import textwrap  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from bench_common import DIP, SEED, machine_info, make_sequence, time_calls, time_round_robin  # noqa: E402

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results" / "bench.json"
PEER_SUBSET = 10_000  # samples for the pure-Python ahrs peers
SETTLE_S = 10.0  # s skipped before the sanity error (filter start-up)
REPEAT_FAST = 11  # interleaved rounds: the machine is shared, best-of needs enough draws
REPEAT_SLOW = 3
# 10 % stationary loss in bursts of mean 1/r = 5 samples (one sample per packet).
PIPELINE_LOSS = "ge:p=0.022222222222222223,r=0.2"
PIPELINE_LOSS_SEED = 7
PIPELINE_GOAL = 2.0  # x BasicVQF for every default strategy

GOALS = [
    # (our method, peer, goal ratio)
    ("wsnmocap Madgwick", "ahrs Madgwick", 400.0),
    ("wsnmocap Madgwick", "imufusion Ahrs", 5.0),
    ("wsnmocap Madgwick", "vqf BasicVQF", 3.0),
    ("wsnmocap TRIAD", "ahrs TRIAD", 500.0),
    # The VQF backend's gap-aware loop (hybrid/vqf_loop.py) against vqf's own batch on the same samples.
    ("wsnmocap VQF slerp, 10 % loss", "vqf VQF", 0.8),
]
VQF_LOSS = "ge:p=0.028,r=0.25"  # 10 % of packets, mean burst 4 packets
INFO_RATIOS = [("wsnmocap Madgwick", "vqf VQF"), ("wsnmocap QUEST", "ahrs TRIAD")]


def log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def median_error_deg(q, q_true, dt, settle_s=SETTLE_S) -> float:
    """Median angle (deg) between estimate and truth after ``settle_s`` (a check that each peer was fed correctly)."""
    from wsnmocap import quaternion as qt

    k0 = min(int(round(settle_s / dt)), len(q) // 2)
    err = qt.angle_between(np.asarray(q[k0:], dtype=np.float64), q_true[k0 : len(q)])
    return float(np.degrees(np.nanmedian(err)))


# ----------------------------------------------------------------------------- our methods
def first_calls(seq) -> dict:
    """Wall time of each method's first call on 100 samples (compilation; kernels shared with earlier calls are already built)."""
    from wsnmocap.estimators import estimate
    from wsnmocap.filters import EKF, Madgwick, Mahony

    g, a, m, dt = seq.gyr[:100], seq.acc[:100], seq.mag[:100], seq.dt
    calls = [
        ("wsnmocap Madgwick", lambda: Madgwick(0.1).run(g, a, m, dt=dt)),
        ("wsnmocap Mahony", lambda: Mahony().run(g, a, m, dt=dt)),
        ("wsnmocap EKF", lambda: EKF().run(g, a, m, dt=dt)),
        ("wsnmocap TRIAD", lambda: estimate(a, m, method="triad")),
        ("wsnmocap QUEST", lambda: estimate(a, m, method="quest")),
    ]
    out = {}
    t_all = time.perf_counter()
    for name, fn in calls:
        t0 = time.perf_counter()
        fn()
        first = time.perf_counter() - t0
        t0 = time.perf_counter()
        fn()
        second = time.perf_counter() - t0
        out[name] = {"first_call_s": first, "second_call_s": second, "compile_s": max(first - second, 0.0)}
    out["total_s"] = time.perf_counter() - t_all
    out["note"] = (
        "first calls in this order on 100 samples into an empty numba cache; Madgwick's first run compiles "
        "dispatch.run_batch, which contains all three filter kernels, and the TRIAD kernel (initialisation), "
        "so later first calls that share them are cheap"
    )
    return out


def bench_batch(seq) -> dict:
    """Our compiled batches and vqf's C++ batches, timed in interleaved rounds; the EKF (slow) on its own."""
    import vqf

    from wsnmocap.estimators import estimate
    from wsnmocap.filters import EKF, Madgwick, Mahony
    from wsnmocap.hybrid import LossTolerantEstimator
    from wsnmocap.loss import inject

    g, a, m, dt, n = seq.gyr, seq.acc, seq.mag, seq.dt, len(seq)
    rec = inject(n, VQF_LOSS, SEED, samples_per_packet=6).sample_received
    for cls in (vqf.BasicVQF, vqf.VQF):
        cls(dt).updateBatch(g[:100], a[:100], m[:100])  # warm-up
    specs = {
        "wsnmocap Madgwick": ("wsnmocap", "Madgwick(0.1).run(gyr, acc, mag, dt) — compiled batch, MARG", lambda: Madgwick(0.1).run(g, a, m, dt=dt).q),
        "wsnmocap Mahony": ("wsnmocap", "Mahony().run(gyr, acc, mag, dt) — compiled batch, MARG", lambda: Mahony().run(g, a, m, dt=dt).q),
        "wsnmocap TRIAD": ("wsnmocap", "estimate(acc, mag, method='triad') — vectorised", lambda: estimate(a, m, method="triad")),
        "wsnmocap QUEST": ("wsnmocap", "estimate(acc, mag, method='quest') — vectorised", lambda: estimate(a, m, method="quest")),
        "vqf BasicVQF": ("vqf", "BasicVQF(dt).updateBatch(gyr, acc, mag)['quat9D'] — C++ batch, contiguous float64", lambda: vqf.BasicVQF(dt).updateBatch(g, a, m)["quat9D"]),
        "vqf VQF": ("vqf", "VQF(dt).updateBatch(gyr, acc, mag)['quat9D'] — C++ batch, contiguous float64", lambda: vqf.VQF(dt).updateBatch(g, a, m)["quat9D"]),
        "wsnmocap VQF slerp, 10 % loss": (
            "wsnmocap",
            f"LossTolerantEstimator('vqf', 'slerp').run(gyr, acc, mag, dt, received) — {VQF_LOSS}, 6-sample packets; "
            "updateBatch per received run, Python at each gap (error includes the loss)",
            lambda: LossTolerantEstimator("vqf", "slerp").run(g, a, m, dt=dt, received=rec).q,
        ),
    }
    pipeline = pipeline_specs(seq)
    for _, _, fn in pipeline.values():
        fn()  # warm-up: compile every strategy's kernel before timing
    specs.update(pipeline)
    log(f"  {', '.join(specs)}: {n} samples, {REPEAT_FAST} interleaved rounds")
    timings = time_round_robin({k: v[2] for k, v in specs.items()}, n, REPEAT_FAST)
    out = {}
    for name, (lib, call, _) in specs.items():
        t = timings[name]
        out[name] = _entry(lib, call, t, REPEAT_FAST, median_error_deg(t.result, seq.q_true, dt), "timed in interleaved rounds with the other batch methods")
    log(f"  wsnmocap EKF ({n} samples x {REPEAT_SLOW})")
    t = time_calls(lambda: EKF().run(g, a, m, dt=dt).q, n, REPEAT_SLOW)
    out["wsnmocap EKF"] = _entry("wsnmocap", "EKF().run(gyr, acc, mag, dt) — compiled batch, MARG", t, REPEAT_SLOW, median_error_deg(t.result, seq.q_true, dt))
    return out


def pipeline_loss_mask(n: int) -> np.ndarray:
    """Received flags (n,) bool of :data:`PIPELINE_LOSS` (seeded)."""
    from wsnmocap.loss import parse_profile

    return parse_profile(PIPELINE_LOSS).sample(n, PIPELINE_LOSS_SEED, samples_per_packet=1)


def pipeline_specs(seq) -> dict:
    """``name -> (library, call, fn)`` rows of the loss-tolerant pipeline, one per default strategy.

    A strategy with the ``ekf`` part runs on the EKF (as in ``wsnmocap eval``); every other on Madgwick.
    """
    from wsnmocap.evaluation.methods import default_strategies
    from wsnmocap.hybrid import LossTolerantEstimator, parse_strategy
    from wsnmocap.hybrid.strategy import COV_INFLATE

    g, a, m, dt = seq.gyr, seq.acc, seq.mag, seq.dt
    received = pipeline_loss_mask(len(seq))
    out = {}
    for strategy in default_strategies("madgwick"):
        flt = "ekf" if parse_strategy(strategy) & COV_INFLATE else "madgwick"
        call = f"LossTolerantEstimator({flt!r}, strategy={strategy!r}).run(gyr, acc, mag, dt, received) — {PIPELINE_LOSS} (seed {PIPELINE_LOSS_SEED})"

        def fn(flt=flt, strategy=strategy):
            return LossTolerantEstimator(flt, strategy=strategy).run(g, a, m, dt=dt, received=received).q

        out[f"pipeline {strategy}"] = ("wsnmocap", call, fn)
    return out


def _entry(library, call, t, rep, err, note=None) -> dict:
    return {
        "library": library,
        "call": call,
        "samples_timed": t.n,
        "repeats": rep,
        "times_s": t.times,
        "best_s": t.best,
        "median_s": t.median,
        "samples_per_s": t.rate,
        "us_per_sample": 1e6 / t.rate,
        "cpu_times_s": t.cpu_times,
        "cpu_samples_per_s": t.cpu_rate,
        "median_error_deg": err,
        "note": note,
    }


# ----------------------------------------------------------------------------- peers
def bench_imufusion(seq) -> dict:
    import imufusion

    from wsnmocap import frames

    n, dt = len(seq), seq.dt
    # Unit conversion is done once, outside the timing: imufusion wants deg/s and g.
    gyr_deg = np.ascontiguousarray(np.degrees(seq.gyr))
    acc_g = np.ascontiguousarray(seq.acc / frames.STANDARD_GRAVITY)
    mag = seq.mag

    def loop(n=n):
        ahrs = imufusion.Ahrs()
        ahrs.set_sample_period(dt)
        q = np.empty((n, 4))
        for k in range(n):
            ahrs.update(gyr_deg[k], acc_g[k], mag[k])
            q[k] = ahrs.get_quaternion()
        return q

    loop(100)  # warm-up
    log(f"  imufusion Ahrs ({n} samples x {REPEAT_FAST})")
    t = time_calls(loop, n, REPEAT_FAST)
    err = median_error_deg(frames.convert(t.result, "NWU", "ENU"), seq.q_true, dt)
    return {
        "imufusion Ahrs": _entry(
            "imufusion",
            "Ahrs(); set_sample_period(dt); per sample update(gyr_deg, acc_g, mag) + get_quaternion() — Python loop",
            t,
            REPEAT_FAST,
            err,
            "default settings (NWU convention; converted to ENU only for the error column)",
        )
    }


def bench_ahrs(seq) -> dict:
    from ahrs.filters import TRIAD as AhrsTriad
    from ahrs.filters import Madgwick as AhrsMadgwick

    from wsnmocap import frames
    from wsnmocap.estimators import estimate

    dt = seq.dt
    n = min(PEER_SUBSET, len(seq))
    g, a, m = seq.gyr[:n], seq.acc[:n], seq.mag[:n]
    q_start = estimate(a[0], m[0], method="triad", frame="NWU")  # ahrs' Madgwick works in NWU
    subset_note = f"timed on the first {n} samples; throughput is per sample"

    def update_loop():
        f = AhrsMadgwick(gain=0.1, frequency=1.0 / dt)
        q = np.empty((n, 4))
        q[0] = q_start
        for k in range(1, n):
            q[k] = f.updateMARG(q[k - 1], g[k], a[k], m[k])
        return q

    def batch():
        return AhrsMadgwick(gyr=g, acc=a, mag=m, gain=0.1, frequency=1.0 / dt).Q

    up = frames.gravity_reference("ENU")
    north = frames.magnetic_reference(DIP, "ENU")

    def triad():
        return AhrsTriad(w1=a, w2=m, v1=up, v2=north, representation="quaternion", frame="ENU").A

    out = {}
    for name, call, fn in [
        ("ahrs Madgwick updateMARG loop", "Madgwick(gain=0.1, frequency=100); q[k] = updateMARG(q[k-1], gyr[k], acc[k], mag[k]) — Python loop", update_loop),
        ("ahrs Madgwick batch", "Madgwick(gyr=, acc=, mag=, gain=0.1, frequency=100).Q — batch constructor (loops updateMARG internally)", batch),
    ]:
        log(f"  {name} ({n} samples x {REPEAT_SLOW})")
        t = time_calls(fn, n, REPEAT_SLOW)
        err = median_error_deg(frames.convert(t.result, "NWU", "ENU"), seq.q_true, dt)
        out[name] = _entry("ahrs", call, t, REPEAT_SLOW, err, subset_note)
    log(f"  ahrs TRIAD ({n} samples x {REPEAT_SLOW})")
    t = time_calls(triad, n, REPEAT_SLOW)
    # ahrs' TRIAD quaternion maps earth to sensor: its conjugate is our sensor→ENU.
    from wsnmocap import quaternion as qt

    out["ahrs TRIAD"] = _entry(
        "ahrs",
        "TRIAD(w1=acc, w2=mag, v1=up, v2=field_ref, representation='quaternion', frame='ENU').A — batch over arrays",
        t,
        REPEAT_SLOW,
        median_error_deg(qt.conjugate(t.result), seq.q_true, dt),
        subset_note + "; references passed explicitly (no WMM evaluation)",
    )
    # The goal compares against ahrs' fastest documented Madgwick path.
    fastest = max(("ahrs Madgwick updateMARG loop", "ahrs Madgwick batch"), key=lambda k: out[k]["samples_per_s"])
    out["ahrs Madgwick"] = dict(out[fastest], note=f"{subset_note}; fastest ahrs path = {fastest!r}", fastest_path=fastest)
    return out


# ----------------------------------------------------------------------------- cold start
_CHILD = textwrap.dedent(
    """
    import json, time
    t0 = time.perf_counter()
    import numpy as np
    from wsnmocap.filters import Madgwick
    t1 = time.perf_counter()
    rng = np.random.default_rng(0)
    n = 200
    gyr = rng.normal(0.0, 0.1, (n, 3))
    acc = rng.normal(0.0, 0.1, (n, 3)) + [0.0, 0.0, 9.81]
    mag = rng.normal(0.0, 0.5, (n, 3)) + [0.0, 24.0, -41.6]
    Madgwick().run(gyr, acc, mag, dt=0.01)
    t2 = time.perf_counter()
    print(json.dumps({"import_s": t1 - t0, "first_run_s": t2 - t1}))
    """
)


def cold_start() -> dict:
    cache = tempfile.mkdtemp(prefix="wsnmocap-bench-cold-")
    env = dict(os.environ, NUMBA_CACHE_DIR=cache)
    runs = []
    try:
        for label in ("first (empty cache: compile + write)", "second (cache hit)"):
            log(f"  subprocess: {label}")
            t0 = time.perf_counter()
            cp = subprocess.run([sys.executable, "-c", _CHILD], env=env, capture_output=True, text=True, check=False)
            wall = time.perf_counter() - t0
            if cp.returncode != 0:
                raise RuntimeError(f"cold-start child failed:\n{cp.stderr}")
            inner = json.loads(cp.stdout.strip().splitlines()[-1])
            runs.append({"label": label, "wall_s": wall, **inner})
    finally:
        shutil.rmtree(cache, ignore_errors=True)
    return {
        "command": f"{Path(sys.executable).name} -c 'from wsnmocap.filters import Madgwick; Madgwick().run(<200 samples>)'",
        "runs": runs,
        "speedup_second_vs_first": runs[0]["wall_s"] / runs[1]["wall_s"],
    }


# ----------------------------------------------------------------------------- report
def ratios(thr: dict) -> list:
    rows = []
    goals = GOALS + [(k, "vqf BasicVQF", PIPELINE_GOAL) for k in thr if k.startswith("pipeline ")]
    for ours, peer, goal in goals:
        r = thr[ours]["samples_per_s"] / thr[peer]["samples_per_s"]
        rows.append({"ours": ours, "peer": peer, "ratio": r, "ratio_cpu": _cpu_ratio(thr[ours], thr[peer]), "goal": goal,
                     "met": bool(r >= goal)})
    for ours, peer in INFO_RATIOS:
        r = thr[ours]["samples_per_s"] / thr[peer]["samples_per_s"]
        rows.append({"ours": ours, "peer": peer, "ratio": r, "ratio_cpu": _cpu_ratio(thr[ours], thr[peer]), "goal": None,
                     "met": None})
    return rows


def _cpu_ratio(ours: dict, peer: dict) -> float | None:
    """The same ratio in the calling thread's CPU time (time other processes held the core left out)."""
    a, b = ours.get("cpu_samples_per_s"), peer.get("cpu_samples_per_s")
    return a / b if a and b else None


def _fmt_rate(x: float) -> str:
    return f"{x:,.0f}"


def print_report(res: dict) -> None:
    try:
        from rich.console import Console
        from rich.table import Table
    except ImportError:  # plain text fallback
        Console = None

    thr = res["throughput"]
    order = [
        "wsnmocap Madgwick", "wsnmocap Mahony", "wsnmocap EKF", "wsnmocap TRIAD", "wsnmocap QUEST",
        "vqf BasicVQF", "vqf VQF", "wsnmocap VQF slerp, 10 % loss", "imufusion Ahrs",
        "ahrs Madgwick updateMARG loop", "ahrs Madgwick batch", "ahrs TRIAD",
    ]
    order += [k for k in thr if k not in order and k != "ahrs Madgwick"]
    thr_rows = [
        (k, f"{thr[k]['samples_timed']:,}", _fmt_rate(thr[k]["samples_per_s"]), f"{thr[k]['us_per_sample']:.3f}",
         f"{thr[k]['median_s'] / thr[k]['best_s']:.2f}", f"{thr[k]['median_error_deg']:.2f}")
        for k in order
    ]
    thr_head = ("method", "samples timed", "samples/s (best)", "µs/sample", "median/best", "median err °")
    rat_rows = []
    for r in res["ratios"]:
        goal = "—" if r["goal"] is None else f"≥ {r['goal']:g}×"
        met = "(info)" if r["met"] is None else ("MET" if r["met"] else "NOT MET")
        ratio = f"{r['ratio']:.2f}×" if r["ratio"] < 10 else f"{r['ratio']:,.0f}×"
        cpu = "—" if r.get("ratio_cpu") is None else (f"{r['ratio_cpu']:.2f}×" if r["ratio_cpu"] < 10 else f"{r['ratio_cpu']:,.0f}×")
        rat_rows.append((f"{r['ours']} vs {r['peer']}", ratio, cpu, goal, met))
    rat_head = ("comparison", "ratio", "CPU-time ratio", "goal", "status")
    comp = res["compile"]
    comp_rows = [(k, f"{v['first_call_s']:.3f}", f"{v['compile_s']:.3f}") for k, v in comp.items() if isinstance(v, dict)]
    comp_head = ("first call (100 samples)", "first call s", "≈ compile s")
    cold_rows = [(r["label"], f"{r['wall_s']:.3f}", f"{r['import_s']:.3f}", f"{r['first_run_s']:.3f}") for r in res["cold_start"]["runs"]]
    cold_head = ("cold-start process", "wall s", "import s", "first run s")

    if Console is None:
        for title, head, rows in [("Throughput", thr_head, thr_rows), ("Ratios", rat_head, rat_rows),
                                  ("Compile", comp_head, comp_rows), ("Cold start", cold_head, cold_rows)]:
            print(f"\n{title}")
            print(" | ".join(head))
            for row in rows:
                print(" | ".join(row))
    else:
        console = Console(width=140)
        for title, head, rows in [
            (f"Throughput on {res['config']['n_samples']:,} samples @ {1 / res['config']['dt_s']:.0f} Hz (best of repeats)", thr_head, thr_rows),
            ("Our speed ratio to each peer", rat_head, rat_rows),
            ("numba compile (in-process, empty cache)", comp_head, comp_rows),
            ("Cold start of a second process", cold_head, cold_rows),
        ]:
            table = Table(title=title, title_justify="left")
            for i, h in enumerate(head):
                table.add_column(h, justify="left" if i == 0 else "right")
            for row in rows:
                style = None
                if title.startswith("Our speed") and row[4] == "NOT MET":
                    style = "bold red"
                elif title.startswith("Our speed") and row[4] == "MET":
                    style = "green"
                table.add_row(*row, style=style)
            console.print(table)
    load = res["machine"].get("loadavg_1_5_15min")
    if load is not None:
        busy = load[0] > 0.5
        print(f"Load average at start: {load[0]:.2f} (1 min) on {res['machine']['cpu_count']} CPUs"
              + (" — the machine was busy just before (other processes, or make's own install step); timings may be noisier." if busy else "."))
    am = thr["ahrs Madgwick"]
    print(f"ahrs Madgwick goal uses its fastest path: {am['fastest_path']!r}. ahrs peers timed on {am['samples_timed']:,} samples (per-sample throughput).")
    print(f"Cold start: second process {res['cold_start']['speedup_second_vs_first']:.1f}x faster than the first (numba cache hit).")


# ----------------------------------------------------------------------------- main
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--output", type=Path, default=RESULTS, help="JSON output path")
    args = ap.parse_args(argv)

    t_start = time.perf_counter()
    machine = machine_info()  # before our own load enters the load average
    log("generating the synthetic sequence")
    seq = make_sequence()
    log("first calls (numba compile)")
    compile_res = first_calls(seq)
    log("throughput")
    thr = {}
    thr.update(bench_batch(seq))
    thr.update(bench_imufusion(seq))
    thr.update(bench_ahrs(seq))
    rat = ratios(thr)
    log("cold start")
    cold = cold_start()
    res = {
        "date": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "machine": machine,
        "config": {
            "n_samples": len(seq), "dt_s": seq.dt, "seed": SEED,
            "peer_subset_samples": PEER_SUBSET, "repeat_fast": REPEAT_FAST, "repeat_slow": REPEAT_SLOW,
            "timer": "time.perf_counter, best of repeats, GC paused", "settle_s_for_error": SETTLE_S,
            "numba_cache": "fresh temporary NUMBA_CACHE_DIR per process",
        },
        "compile": compile_res,
        "throughput": thr,
        "ratios": rat,
        "cold_start": cold,
    }
    res["total_runtime_s"] = time.perf_counter() - t_start
    print_report(res)
    print(f"Total benchmark time {res['total_runtime_s']:.1f} s.")
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(json.dumps(res, indent=2) + "\n")
    print(f"Wrote {args.output}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
