"""Where the time of ``Madgwick.run`` goes, measured piece by piece (run by ``run.py``).

Nothing here changes the package: the experimental loops below are benchmark
probes that call the package's own compiled ``madgwick_update`` with a
different loop shape, so their gain can be reported as a suggestion for
``filters/dispatch.py`` and ``filters/base.py``. Each probe's output is checked
against ``run_batch``'s before its time is reported.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
import textwrap

import numpy as np
from numba import njit

from bench_common import Sequence, time_calls
from wsnmocap import quaternion as qt
from wsnmocap.filters import EKF, Madgwick, layout
from wsnmocap.filters.dispatch import run_batch
from wsnmocap.filters.madgwick_kernel import madgwick_update


def _scalar_loop(kernel):
    """A batch loop that indexes scalars (no per-row array views) and checks the row itself."""

    @njit(cache=False)
    def loop(state, gyr, acc, mag, dt, use, beta, use_mag, out_q):
        n = gyr.shape[0]
        updated = 0
        for k in range(n):
            gx = gyr[k, 0]
            gy = gyr[k, 1]
            gz = gyr[k, 2]
            d = dt[k]
            if use[k] and np.isfinite(gx) and np.isfinite(gy) and np.isfinite(gz) and d > 0.0 and np.isfinite(d):
                kernel(state, gx, gy, gz, acc[k, 0], acc[k, 1], acc[k, 2], mag[k, 0], mag[k, 1], mag[k, 2], d, beta, use_mag)
                updated += 1
            for c in range(4):
                out_q[k, c] = state[c]
        return updated

    return loop


@njit(cache=False)
def _matmul_probe(a, w, n):
    """``n`` chained 3×3 products with numba's ``@`` (one BLAS call and one new array each), as the EKF does."""
    for _ in range(n):
        w = a @ w
    return w[0, 0]


@njit(cache=False)
def _inv_probe(a, n):
    acc = 0.0
    for _ in range(n):
        c = np.linalg.inv(a)
        acc += c[0, 0]
        a[0, 0] += 1e-12
    return acc


@njit(cache=False)
def _unrolled_probe(a, w, n):
    """The same chained products written out with scalars into a preallocated array (an unrolled kernel's way)."""
    t = np.empty((3, 3))
    for _ in range(n):
        for i in range(3):
            for j in range(3):
                t[i, j] = a[i, 0] * w[0, j] + a[i, 1] * w[1, j] + a[i, 2] * w[2, j]
        for i in range(3):
            for j in range(3):
                w[i, j] = t[i, j]
    return w[0, 0]


# Compiles each kernel on its own, in the order run_batch would pull them in, in a
# fresh interpreter with an empty cache, so the first-call cost can be attributed.
_COMPILE_CHILD = textwrap.dedent(
    """
    import json, time
    import numpy as np
    t = {}
    t0 = time.perf_counter()
    from wsnmocap.filters.madgwick_kernel import madgwick_update
    from wsnmocap.filters.mahony_kernel import mahony_update
    from wsnmocap.filters.ekf_kernel import ekf_update
    from wsnmocap.filters.dispatch import run_batch
    from wsnmocap.estimators import estimate
    t["import_s"] = time.perf_counter() - t0
    st = np.zeros(16); st[0] = 1.0
    args = (0.1, 0.0, 0.0, 0.0, 0.0, 9.8, 0.0, 20.0, -40.0, 0.01)
    for name, fn, extra in [("madgwick_update", madgwick_update, (0.1, True)),
                            ("mahony_update", mahony_update, (1.0, 0.01, True)),
                            ("ekf_update", ekf_update, (0.05, 0.15, 0.3, True))]:
        t0 = time.perf_counter(); fn(st, *args, *extra); t[name + "_s"] = time.perf_counter() - t0
    a = np.array([[0.0, 0.0, 9.8]]); m = np.array([[0.0, 20.0, -40.0]])
    t0 = time.perf_counter(); estimate(a, m, method="triad"); t["triad_kernel_s"] = time.perf_counter() - t0
    n = 10
    g = np.zeros((n, 3)); aa = np.tile(a, (n, 1)); mm = np.tile(m, (n, 1))
    p = np.zeros(8); p[0] = 0.1; p[7] = 1.0
    t0 = time.perf_counter()
    run_batch(0, st, g, aa, mm, np.full(n, 0.01), np.ones(n, np.bool_), p, np.empty((n, 4)))
    t["step_any_and_run_batch_s"] = time.perf_counter() - t0
    print(json.dumps(t))
    """
)


def compile_breakdown() -> dict:
    """First-call (compile) time of each kernel behind ``Madgwick().run``, in a fresh process and cache."""
    cache = tempfile.mkdtemp(prefix="wsnmocap-bench-compile-")
    try:
        cp = subprocess.run([sys.executable, "-c", _COMPILE_CHILD], env=dict(os.environ, NUMBA_CACHE_DIR=cache),
                            capture_output=True, text=True, check=False)
    finally:
        shutil.rmtree(cache, ignore_errors=True)
    if cp.returncode != 0:
        return {"error": cp.stderr[-2000:]}
    return json.loads(cp.stdout.strip().splitlines()[-1])


def seeded_rotation() -> np.ndarray:
    return qt.to_matrix(qt.from_rotvec([0.3, -0.2, 0.1]))


def profile(seq: Sequence, peer_rate: float, repeat: int = 5) -> dict:
    """Measure the pieces of ``Madgwick(0.1).run`` on ``seq`` and the EKF's small-matrix cost.

    ``peer_rate`` is BasicVQF's samples/s, used for projected ratios.
    """
    g, a, m, dt = seq.gyr, seq.acc, seq.mag, seq.dt
    n = len(seq)
    res: dict = {"n": n, "repeat": repeat}

    full = time_calls(lambda: Madgwick(0.1).run(g, a, m, dt=dt), n, repeat)
    ref_q = full.result.q

    # The state after the wrapper's own TRIAD initialisation on sample 0, so the
    # probes continue from exactly where run() hands over to run_batch.
    seeded = Madgwick(0.1)
    seeded._try_init(a[0], m[0])
    state0 = seeded._state.copy()
    params = seeded.params
    d = np.full(n - 1, dt)
    use = np.ones(n - 1, dtype=np.bool_)
    g1, a1, m1 = g[1:], a[1:], m[1:]
    out = np.empty((n - 1, 4))

    def batch():
        st = state0.copy()
        run_batch(layout.MADGWICK, st, g1, a1, m1, d, use, params, out)
        return out.copy()

    rb = time_calls(batch, n, repeat)
    if not np.array_equal(rb.result, ref_q[1:]):
        raise RuntimeError("profiling harness does not reproduce Madgwick.run")

    # Python-side work in FusionFilter.run besides run_batch.
    mask = time_calls(lambda: use & np.all(np.isfinite(g1), axis=1) & (d > 0), n, repeat)
    alloc = time_calls(lambda: (np.full((n, 4), np.nan), np.zeros(n, dtype=bool), np.ones(n, dtype=np.bool_), np.full(n, dt)), n, repeat)
    init = time_calls(lambda: Madgwick(0.1)._try_init(a[0], m[0]), 1, repeat)

    probes = {
        "scalar_loop (same kernel)": _scalar_loop(madgwick_update),
        "scalar_loop + fastmath kernel": _scalar_loop(njit(cache=False, fastmath=True)(madgwick_update.py_func)),
        # Without 'nnan'/'ninf': those would let LLVM drop the kernel's isfinite() guards.
        "scalar_loop + NaN-safe fastmath kernel": _scalar_loop(
            njit(cache=False, fastmath={"nsz", "arcp", "contract", "afn", "reassoc"})(madgwick_update.py_func)
        ),
        "scalar_loop + error_model=numpy kernel": _scalar_loop(njit(cache=False, error_model="numpy")(madgwick_update.py_func)),
    }
    probe_res = {}
    for name, loop in probes.items():

        def call(loop=loop):
            st = state0.copy()
            loop(st, g1, a1, m1, d, use, params[0], True, out)
            return out.copy()

        call()  # compile
        t = time_calls(call, n, repeat)
        err = float(np.max(np.abs(t.result - rb.result)))
        probe_res[name] = {"best_s": t.best, "median_s": t.median, "max_abs_diff_vs_run_batch": err}

    scalar = probe_res["scalar_loop (same kernel)"]["best_s"]
    # Projection: run() minus the loop overhead a scalar loop removes, minus the redundant mask.
    projected = full.best - (rb.best - scalar) - mask.best
    res.update(
        {
            "full_run_best_s": full.best,
            "full_run_median_s": full.median,
            "run_batch_best_s": rb.best,
            "wrapper_overhead_s": full.best - rb.best,
            "validity_mask_s": mask.best,
            "allocations_s": alloc.best,
            "triad_init_one_row_s": init.best,
            "probes": probe_res,
            "projected_run_s": projected,
            "projected_rate": n / projected,
            "current_ratio_vs_basicvqf": (n / full.best) / peer_rate,
            "projected_ratio_vs_basicvqf": (n / projected) / peer_rate,
        }
    )

    # EKF: how much of a step is small-matrix library calls.
    n_ekf = 20_000
    ekf = time_calls(lambda: EKF().run(g[:n_ekf], a[:n_ekf], m[:n_ekf], dt=dt), n_ekf, 3)
    # A rotation matrix keeps the chained products bounded.
    x = np.ascontiguousarray(seeded_rotation())
    k = 100_000
    _matmul_probe(x, np.eye(3), 10)
    _inv_probe(np.eye(3) + 0.1, 10)
    _unrolled_probe(x, np.eye(3), 10)
    mm = time_calls(lambda: _matmul_probe(x, np.eye(3), k), k, repeat).best / k
    inv = time_calls(lambda: _inv_probe(np.eye(3) + 0.1, k), k, repeat).best / k
    unr = time_calls(lambda: _unrolled_probe(x, np.eye(3), k), k, repeat).best / k
    # Per MARG step: predict c@p@c.T (2); each of 2 vector updates: h@p@h.T (2),
    # p@h.T@inv(s) (2 + inv), k@res (1), k@h (1), ikh@p@ikh.T (2), k@k.T (1).
    n_mm, n_inv = 2 + 2 * 9, 2
    res["ekf"] = {
        "us_per_sample": ekf.best / n_ekf * 1e6,
        "matmul_3x3_us": mm * 1e6,
        "inv_3x3_us": inv * 1e6,
        "unrolled_3x3_product_us": unr * 1e6,
        "matmul_calls_per_step": n_mm,
        "inv_calls_per_step": n_inv,
        "estimated_library_call_us_per_sample": (n_mm * mm + n_inv * inv) * 1e6,
    }
    res["compile_breakdown"] = compile_breakdown()
    return res
