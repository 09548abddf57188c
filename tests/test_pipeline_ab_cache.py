"""``benchmarks/pipeline_ab.py --cache DIR``: the base's export and compiled code are kept, this checkout's
compiled code only while its sources are unchanged (numba does not see a changed imported constant)."""

import hashlib
import os

from bench_modules import load_benchmark


def numba_subfolder(numba_dir, folder):
    """Where numba's cache keeps the compiled code of the sources in ``folder`` (``get_suitable_cache_subpath``)."""
    from numba.core.caching import _CacheLocator

    sub = _CacheLocator.get_suitable_cache_subpath(str(folder / "x.py"))
    assert sub == f"{folder.name}_{hashlib.sha1(str(folder).encode()).hexdigest()}"
    return numba_dir / sub


def test_cache_keeps_the_base_and_drops_a_changed_checkout(tmp_path, monkeypatch):
    monkeypatch.setenv("NUMBA_CACHE_DIR", os.environ.get("NUMBA_CACHE_DIR", ""))  # the script sets it on import
    ab = load_benchmark("pipeline_ab", "cache")
    package = tmp_path / "src" / "wsnmocap"
    (package / "hybrid").mkdir(parents=True)
    (package / "a.py").write_text("X = 1\n")
    (package / "hybrid" / "b.py").write_text("Y = 2\n")
    cache = tmp_path / "cache"

    numba_dir, base = ab.prepare_cache(cache, "HEAD", package)
    assert (base / "wsnmocap_base" / "__init__.py").is_file()
    mine = [numba_subfolder(numba_dir, package), numba_subfolder(numba_dir, package / "hybrid")]
    theirs = numba_subfolder(numba_dir, base / "wsnmocap_base" / "hybrid")
    for d in mine + [theirs]:
        d.mkdir(parents=True)
        (d / "f.nbi").write_text("compiled")

    # Unchanged sources: everything kept, the export not redone.
    (base / "marker").write_text("")
    assert ab.prepare_cache(cache, "HEAD", package) == (numba_dir, base)
    assert all(d.is_dir() for d in mine + [theirs]) and (base / "marker").exists()

    # A changed constant in one file: all of this checkout's compiled code goes, the base's stays.
    (package / "hybrid" / "b.py").write_text("Y = 3\n")
    ab.prepare_cache(cache, "HEAD", package)
    assert not any(d.exists() for d in mine)
    assert theirs.is_dir() and (base / "marker").exists()


def test_an_export_cut_short_is_not_reused(tmp_path, monkeypatch):
    """The export is made beside the base folder and renamed into place: one that fails leaves no base-SHA a later
    run would take for complete, and the part it began is removed."""
    monkeypatch.setenv("NUMBA_CACHE_DIR", os.environ.get("NUMBA_CACHE_DIR", ""))
    ab = load_benchmark("pipeline_ab", "cache_cut")
    package = tmp_path / "src" / "wsnmocap"
    package.mkdir(parents=True)
    (package / "a.py").write_text("X = 1\n")
    cache = tmp_path / "cache"
    real = ab.export_base

    def cut_short(rev, into):
        (into / "wsnmocap_base").mkdir()  # begun, then the disk fills
        raise OSError("No space left on device")

    monkeypatch.setattr(ab, "export_base", cut_short)
    try:
        ab.prepare_cache(cache, "HEAD", package)
    except OSError:
        pass
    assert not [d for d in cache.iterdir() if d.name.startswith("base-")]  # neither a base nor the part begun
    monkeypatch.setattr(ab, "export_base", real)
    _, base = ab.prepare_cache(cache, "HEAD", package)
    assert (base / "wsnmocap_base" / "__init__.py").is_file()
