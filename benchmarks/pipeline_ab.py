"""Before/after of the pipeline rows in ONE process: a git revision's wsnmocap against this checkout's.

``make bench`` times one version; on a shared machine two runs minutes apart see
different load, so a kernel change is judged here instead: the revision's
``src/wsnmocap`` is exported (``git archive``) into a temporary folder as the
package ``wsnmocap_base``, and its rows, this checkout's rows and vqf's
``BasicVQF`` run in the same interleaved rounds on ``make bench``'s sequence and
loss (``run.PIPELINE_LOSS``). Printed per row: best CPU time of this thread per
call, the ratio to ``BasicVQF``, and the largest difference between the two
versions' quaternions (scalar first, sensor→ENU), "(bit for bit)" when they are equal, NaNs included::

    .venv/bin/python benchmarks/pipeline_ab.py --base main --strategies hold,ekf,gated --ekf-batch

Each run compiles both versions afresh (minutes on a loaded machine). ``--cache DIR`` keeps the exported
base (one folder per commit) and numba's compiled code in ``DIR`` for the next run: the base's is reused
as long as DIR holds it, this checkout's only while its sources are unchanged (numba's own check misses a
changed constant imported from another module, so any change under ``src/wsnmocap`` drops all of it).
"""

from __future__ import annotations

import argparse
import hashlib
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

# Must precede every numba import (numba reads its configuration once).
os.environ["NUMBA_CACHE_DIR"] = tempfile.mkdtemp(prefix="wsnmocap-ab-numba-")

import numpy as np  # noqa: E402

HERE = Path(__file__).resolve().parent


def _sources_digest(package: Path) -> str:
    """SHA-1 over the paths and contents of the package's ``.py`` files."""
    h = hashlib.sha1()
    for f in sorted(package.rglob("*.py")):
        h.update(str(f.relative_to(package)).encode() + b"\0" + f.read_bytes() + b"\0")
    return h.hexdigest()


def prepare_cache(cache: Path, rev: str, package: Path = HERE.parent / "src" / "wsnmocap") -> tuple[Path, Path]:
    """``(numba's cache folder, the folder holding rev's export)`` under ``cache``: ``cache/numba`` and
    ``cache/base-SHA`` (exported once per commit).

    numba keeps each source folder's compiled code in a subfolder of its cache named after that folder's path
    (``_CacheLocator.get_suitable_cache_subpath``): the subfolders of ``package`` (this checkout's sources) are
    removed whenever its ``.py`` files differ from the last run's; the base's stay (a commit's export never changes).
    """
    sha = subprocess.run(["git", "-C", str(HERE.parent), "rev-parse", f"{rev}^{{commit}}"], check=True,
                         capture_output=True, text=True).stdout.strip()
    numba_dir = cache / "numba"
    numba_dir.mkdir(parents=True, exist_ok=True)
    digest = _sources_digest(package)
    stamp = numba_dir / f"checkout-{hashlib.sha1(str(package).encode()).hexdigest()[:12]}.sources"
    if not stamp.exists() or stamp.read_text() != digest:
        for folder in [package, *(d for d in package.rglob("*") if d.is_dir())]:
            sub = f"{folder.name}_{hashlib.sha1(str(folder).encode()).hexdigest()}"
            shutil.rmtree(numba_dir / sub, ignore_errors=True)
        stamp.write_text(digest)
    base = cache / f"base-{sha}"
    if not (base / "wsnmocap_base").is_dir():
        # Exported beside it and renamed into place: an export cut short leaves no folder a later run would reuse.
        part = Path(tempfile.mkdtemp(prefix=f"base-{sha}.part-", dir=cache))
        try:
            export_base(sha, part)
        except BaseException:
            shutil.rmtree(part, ignore_errors=True)
            raise
        shutil.rmtree(base, ignore_errors=True)
        part.rename(base)
    return numba_dir, base


def export_base(rev: str, into: Path) -> None:
    """``src/wsnmocap`` of ``rev`` as the package ``into/wsnmocap_base`` (its imports are relative)."""
    tar = subprocess.run(["git", "-C", str(HERE.parent), "archive", rev, "src/wsnmocap"], check=True, capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(into)], input=tar, check=True)
    (into / "src" / "wsnmocap").rename(into / "wsnmocap_base")


def calls(strategies, ekf_batch, seq, received):
    """``name -> fn``: BasicVQF, then each row in both versions."""
    import vqf
    import wsnmocap_base.filters
    import wsnmocap_base.hybrid
    import wsnmocap.filters
    import wsnmocap.hybrid
    from wsnmocap.hybrid.strategy import COV_INFLATE

    g, a, m, dt = seq.gyr, seq.acc, seq.mag, seq.dt
    out = {"BasicVQF": lambda: vqf.BasicVQF(dt).updateBatch(g, a, m)["quat9D"]}
    for st in strategies:
        flt = "ekf" if wsnmocap.hybrid.parse_strategy(st) & COV_INFLATE else "madgwick"
        for tag, pkg in (("base", wsnmocap_base), ("new", wsnmocap)):
            est = pkg.hybrid.LossTolerantEstimator
            out[f"{st} {tag}"] = lambda est=est, flt=flt, st=st: est(flt, strategy=st).run(g, a, m, dt=dt, received=received).q
    if ekf_batch:
        for tag, pkg in (("base", wsnmocap_base), ("new", wsnmocap)):
            out[f"EKF batch {tag}"] = lambda ekf=pkg.filters.EKF: ekf().run(g, a, m, dt=dt).q
    return out


def alternating_rounds(fns: dict, n: int, rounds: int, time_round_robin) -> dict:
    """``time_round_robin`` one round at a time, each row's ``base`` and ``new`` swapped every other round.

    The order within a round is otherwise fixed, and the call that follows another of the same code runs on
    warmer caches: alternating cancels that bias from the per-round pairs. Returns ``name -> Timing`` over all rounds.
    """
    swapped = {}
    for name in fns:
        if name.endswith(" base"):
            row = name[:-len(" base")]
            swapped[f"{row} new"], swapped[name] = fns[f"{row} new"], fns[name]
        elif not name.endswith(" new"):
            swapped[name] = fns[name]
    out = None
    for r in range(rounds):
        t = time_round_robin(swapped if r % 2 else fns, n, 1)
        if out is None:
            out = t
        else:
            for name, timing in t.items():
                out[name].times += timing.times
                out[name].cpu_times += timing.cpu_times
                out[name].result = timing.result
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", default="main", help="git revision to compare against [main]")
    ap.add_argument("--strategies", default="hold,ekf,gated,interp+gated", help="comma-separated pipeline rows")
    ap.add_argument("--ekf-batch", action="store_true", help="also time EKF().run (no loss)")
    ap.add_argument("--rounds", type=int, default=15, help="interleaved rounds (best of)")
    ap.add_argument("--cache", type=Path, metavar="DIR",
                    help="keep the exported base and the compiled code here for the next run [fresh each run]")
    args = ap.parse_args(argv)
    strategies = [s for s in args.strategies.split(",") if s]

    if args.cache is not None:
        if "numba" in sys.modules:
            raise SystemExit("--cache: numba was imported before its cache folder could be set")
        numba_dir, tmp = prepare_cache(args.cache.resolve(), args.base)
        os.environ["NUMBA_CACHE_DIR"] = str(numba_dir)
        import numba  # noqa: F401  (reads its cache folder now: run.py, imported below, sets a fresh one)
    else:
        tmp = Path(tempfile.mkdtemp(prefix="wsnmocap-ab-"))
        export_base(args.base, tmp)
    sys.path.insert(0, str(tmp))
    sys.path.insert(0, str(HERE))
    import run as bench
    from bench_common import make_sequence, time_round_robin

    seq = make_sequence()
    fns = calls(strategies, args.ekf_batch, seq, bench.pipeline_loss_mask(len(seq)))
    for fn in fns.values():
        fn()  # compile before timing
    load = os.getloadavg()[0]
    t = alternating_rounds(fns, len(seq), args.rounds, time_round_robin)
    vqf_cpu = min(t["BasicVQF"].cpu_times)
    print(f"base {args.base} vs this checkout; {len(seq):,} samples, loss {bench.PIPELINE_LOSS} (seed {bench.PIPELINE_LOSS_SEED}), "
          f"{args.rounds} interleaved rounds, nice {os.nice(0)}; load {load:.2f} → {os.getloadavg()[0]:.2f}")
    print(f"BasicVQF {vqf_cpu * 1e3:.2f} ms CPU; ratio = BasicVQF CPU time / row CPU time (best of rounds)")
    for row in strategies + (["EKF batch"] if args.ekf_batch else []):
        b, n = t[f"{row} base"], t[f"{row} new"]
        cb, cn = min(b.cpu_times), min(n.cpu_times)
        lo, paired, hi = np.percentile(np.array(n.cpu_times) / np.array(b.cpu_times), [25, 50, 75])
        mb, mn = np.median(b.cpu_times), np.median(n.cpu_times)
        print(f"  {row:16s} base {cb * 1e3:6.2f} ms {vqf_cpu / cb:5.2f}x   new {cn * 1e3:6.2f} ms {vqf_cpu / cn:5.2f}x   "
              f"(medians {mb * 1e3:.2f} / {mn * 1e3:.2f} ms)   "
              f"new/base per round {paired:.3f} [{lo:.3f}, {hi:.3f}]   max |Δq| {np.nanmax(np.abs(b.result - n.result)):.1e}"
              f"{' (bit for bit)' if b.result.tobytes() == n.result.tobytes() else ''}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
