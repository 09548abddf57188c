"""Download of the BROAD trials, verified against SHA-256 checksums and cached (pooch).

BROAD (Laidig, Caruso, Cereatti, Seel, "BROAD — A Benchmark for Robust
Inertial Orientation Estimation", Data 6(7):72, 2021; CC BY 4.0) is published
in the GitHub repository ``dlaidig/broad``: trials in ``data_hdf5/``, the
trial groups in ``data_mat/trials.json`` and the authors' Madgwick results
in ``example_code/out/results_madgwick_average_rmse.json``. By default files
are fetched from that repository's ``main`` branch as raw files
(:data:`DEFAULT_BROAD_URL` + the path in the repository).

Only the thirteen files of wsnmocap's evaluation subset are registered: the
eleven trials below, ``trials.json`` and ``reference_madgwick_rmse.json``.
Their checksums were computed from the copies wsnmocap is developed with;
that those are byte-identical to the repository's files is an assumption
(the JSON files have the repository files' exact lengths). A file whose
checksum differs is rejected, never saved, so a changed upstream file shows
up as an error here rather than as silently different results.

A file already in the destination with the right checksum is not downloaded
again. The destination defaults to :func:`default_cache_dir`; point
``WSNMOCAP_BROAD`` at it so :func:`~wsnmocap.io.broad_data_dir` finds it.
"""

from __future__ import annotations

import contextlib
import logging
import os
from dataclasses import dataclass, field
from pathlib import Path

__all__ = [
    "DEFAULT_BROAD_URL",
    "BROAD_FILES",
    "BROAD_REGISTRY",
    "FetchResult",
    "default_cache_dir",
    "fetch_broad",
    "broad_file_names",
]

#: Raw-file root of the BROAD repository; a file's URL is this + its path in the repository.
DEFAULT_BROAD_URL = "https://raw.githubusercontent.com/dlaidig/broad/main/"

#: Environment variable naming the download cache (default: the OS cache folder of wsnmocap).
CACHE_ENV_VAR = "WSNMOCAP_CACHE"

#: Local file name -> (path in the BROAD repository, SHA-256 of the file).
BROAD_FILES: dict[str, tuple[str, str]] = {
    "02_undisturbed_slow_rotation_B.hdf5": (
        "data_hdf5/02_undisturbed_slow_rotation_B.hdf5",
        "33ed3432ece89cfbd8c5c069a176106a05dad019302759353244c71d70d7e5f5",
    ),
    "03_undisturbed_slow_rotation_C.hdf5": (
        "data_hdf5/03_undisturbed_slow_rotation_C.hdf5",
        "389e1ff9dae1f6f9e2703bf136e12475dcf498be0edc8eae533bd263c7b61e05",
    ),
    "07_undisturbed_fast_rotation_B.hdf5": (
        "data_hdf5/07_undisturbed_fast_rotation_B.hdf5",
        "bff6444d38b836482040a328d6060741816ed0150cf2640db94550c6a796b3d8",
    ),
    "10_undisturbed_slow_translation_A.hdf5": (
        "data_hdf5/10_undisturbed_slow_translation_A.hdf5",
        "bbe80427429f27d0adfffa6720d0b1371a42138290999d1992066e1b9c64ef30",
    ),
    "15_undisturbed_fast_translation_A.hdf5": (
        "data_hdf5/15_undisturbed_fast_translation_A.hdf5",
        "77112d2218c27331ca41eb615450ad9cd67e8385cb0e46e5eda5b5a6d0dd2daf",
    ),
    "16_undisturbed_fast_translation_B.hdf5": (
        "data_hdf5/16_undisturbed_fast_translation_B.hdf5",
        "eebc009755c4fc53c49369a19bae942cf093342a13a51a1ca0eeb23b2cc74abc",
    ),
    "24_disturbed_tapping_A.hdf5": (
        "data_hdf5/24_disturbed_tapping_A.hdf5",
        "6ede0072e95814b561e2c86f8f10fe9f6c79a68a0880d4ca32578fd646ae3bfd",
    ),
    "27_disturbed_phone_vibration_B.hdf5": (
        "data_hdf5/27_disturbed_phone_vibration_B.hdf5",
        "9041093636cd2c2e992651f4cd7f7f25c4b585971fd5d4821b020ca3c5d15dff",
    ),
    "30_disturbed_stationary_magnet_C.hdf5": (
        "data_hdf5/30_disturbed_stationary_magnet_C.hdf5",
        "a4e14a8671c7d0a38c4d41c1883ea2ea471937dfe61ad1bdbee042cea3040808",
    ),
    "32_disturbed_attached_magnet_1cm.hdf5": (
        "data_hdf5/32_disturbed_attached_magnet_1cm.hdf5",
        "7520dbf2c9844cff6f80e0b7ef1ed93afec08964042ee3d2ee055144379af363",
    ),
    "33_disturbed_attached_magnet_2cm.hdf5": (
        "data_hdf5/33_disturbed_attached_magnet_2cm.hdf5",
        "b81855b453629e023635d966f77c87cd17b195c919888d725b57b1cca037962d",
    ),
    "trials.json": (
        "data_mat/trials.json",
        "9f4a680062fd5b6b500653fe7f8e7dd774dedbf4fe573210328ec8d0d263c2fd",
    ),
    "reference_madgwick_rmse.json": (
        "example_code/out/results_madgwick_average_rmse.json",
        "21c1c4bb1b6f2480791214546f763fdcfb371b96cebdcb19b0fd6b59a1ea4cac",
    ),
}

#: pooch registry: local file name -> "sha256:<hex>".
BROAD_REGISTRY: dict[str, str] = {name: f"sha256:{sha}" for name, (_, sha) in BROAD_FILES.items()}


@dataclass(frozen=True)
class FetchResult:
    """Outcome of :func:`fetch_broad`: the folder, every file's path, and which were downloaded or already cached."""

    directory: Path
    files: dict[str, Path] = field(default_factory=dict)
    downloaded: tuple[str, ...] = ()
    cached: tuple[str, ...] = ()


def default_cache_dir() -> Path:
    """``$WSNMOCAP_CACHE/broad`` if that variable is set, else the OS user cache of wsnmocap + ``/broad``."""
    env = os.environ.get(CACHE_ENV_VAR, "").strip()
    if env:
        return Path(env).expanduser() / "broad"
    import pooch

    return Path(pooch.os_cache("wsnmocap")) / "broad"


def broad_file_names(names=None) -> list[str]:
    """Registered file names for ``names`` (file or trial names, e.g. ``"02_undisturbed_slow_rotation_B"``; None: all)."""
    if names is None:
        return list(BROAD_FILES)
    out = []
    for n in names:
        cand = n if n in BROAD_FILES else f"{n}.hdf5"
        if cand not in BROAD_FILES:
            raise ValueError(
                f"{n!r} is not a registered BROAD file; registered are {', '.join(sorted(BROAD_FILES))} "
                "(only wsnmocap's eleven-trial subset is registered)"
            )
        if cand not in out:
            out.append(cand)
    return out


def _url(name: str, base_url: str, flat: bool) -> str:
    base = base_url if base_url.endswith("/") else base_url + "/"
    return base + (name if flat else BROAD_FILES[name][0])


@contextlib.contextmanager
def _quiet_pooch(pooch):
    """Pooch's own logger at WARNING while we fetch (we report per file through ``progress``)."""
    logger = pooch.get_logger()
    level = logger.level
    logger.setLevel(logging.WARNING)
    try:
        yield
    finally:
        logger.setLevel(level)


def _fetch_one(pooch, store, downloader, name: str, target: Path, url: str) -> tuple[bool, Path]:
    """(whether ``name`` was already cached, its local path), fetched by ``store`` and checked."""
    import requests

    sha = BROAD_FILES[name][1]
    was_cached = target.is_file() and pooch.file_hash(str(target), alg="sha256") == sha
    try:
        return was_cached, Path(store.fetch(name, downloader=downloader))
    except ValueError as exc:
        raise ValueError(
            f"BROAD file {name} from {url} does not match its registered SHA-256 {sha}; "
            f"rejected and not saved ({exc})"
        ) from exc
    except requests.exceptions.RequestException as exc:
        raise OSError(f"cannot download BROAD file {name} from {url}: {exc}") from exc


def fetch_broad(
    dest=None,
    base_url: str | None = None,
    *,
    files=None,
    flat: bool = False,
    timeout: float = 60.0,
    progress=None,
) -> FetchResult:
    """Download the registered BROAD files into ``dest`` (default :func:`default_cache_dir`), verified.

    ``base_url`` is the repository's raw-file root (default
    :data:`DEFAULT_BROAD_URL`) or a mirror with the same layout; with
    ``flat=True`` the mirror holds every file under its local name in one
    folder (as ``shared/data/broad`` does). ``files`` picks file or trial
    names (default all thirteen). ``progress(name, status)`` is called per
    file with status ``"cached"`` or ``"downloaded"``.

    A file already in ``dest`` with the registered SHA-256 is not downloaded
    again. Raises ``ValueError`` naming the file and URL when a download's
    checksum does not match (nothing is saved) and ``OSError`` when it cannot
    be downloaded.
    """
    import pooch

    names = broad_file_names(files)
    directory = Path(dest).expanduser() if dest is not None else default_cache_dir()
    base = DEFAULT_BROAD_URL if base_url is None else str(base_url)
    if not base.lower().startswith(("http://", "https://", "ftp://")):
        raise ValueError(f"base_url must be an http(s) or ftp URL, got {base!r}")
    urls = {n: _url(n, base, flat) for n in names}
    store = pooch.create(
        path=directory,
        base_url=base if base.endswith("/") else base + "/",
        registry={n: BROAD_REGISTRY[n] for n in names},
        urls=urls,
        retry_if_failed=0,
        allow_updates=True,
    )
    downloader = pooch.HTTPDownloader(timeout=timeout, progressbar=False)
    paths, downloaded, cached = {}, [], []
    with _quiet_pooch(pooch):
        for n in names:
            was_cached, paths[n] = _fetch_one(pooch, store, downloader, n, directory / n, urls[n])
            (cached if was_cached else downloaded).append(n)
            if progress is not None:
                progress(n, "cached" if was_cached else "downloaded")
    return FetchResult(directory=directory, files=paths, downloaded=tuple(downloaded), cached=tuple(cached))
