"""Trials an evaluation runs on: BROAD files by name, or trial objects held in memory.

A :class:`TrialSource` is what travels to a worker process (or a Dask
worker): for a file only its path and content hash, for an in-memory trial the
object itself. :func:`load` reads (and resamples) it once per process and
keeps it in a small cache, so the many cells of one trial pay for it once.

A trial is anything with the fields of :class:`wsnmocap.io.BroadTrial`
(``name``, ``gyr``, ``acc``, ``mag`` (N, 3) rad/s, m/s², µT; ``quat_ref``
(N, 4) Hamilton scalar-first sensor→ENU, NaN rows unknown; ``movement`` (N,)
bool; ``rate`` Hz; ``groups`` list of str).
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from ..io import broad_data_dir, list_broad_trials, load_broad_trial

__all__ = [
    "TrialSource",
    "resolve_trials",
    "group_order",
    "load",
    "trial_fingerprint",
    "rate_key",
    "parse_rate",
]

NATIVE = "native"


def parse_rate(value) -> float | str:
    """``"native"`` or a positive rate in Hz (ValueError naming ``rate`` otherwise)."""
    if isinstance(value, str) and value.strip().lower() == NATIVE:
        return NATIVE
    try:
        r = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"rate must be a positive number of Hz or 'native', got {value!r}") from None
    if not (math.isfinite(r) and r > 0):
        raise ValueError(f"rate must be a positive number of Hz or 'native', got {value!r}")
    return r


def rate_key(rate) -> str:
    """Text form of a rate for keys and file names (``"native"`` or e.g. ``"50"``)."""
    return NATIVE if rate == NATIVE else format(float(rate), "g")


def trial_fingerprint(trial) -> str:
    """SHA-256 (hex) of a trial's arrays and rate: the identity of in-memory data."""
    h = hashlib.sha256()
    for name in ("gyr", "acc", "mag", "quat_ref", "movement"):
        a = np.ascontiguousarray(getattr(trial, name))
        h.update(name.encode())
        h.update(str(a.dtype).encode() + str(a.shape).encode())
        h.update(a.tobytes())
    h.update(repr(float(trial.rate)).encode())
    return h.hexdigest()


@lru_cache(maxsize=64)
def _file_hash(path: str, size: int, mtime_ns: int) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def file_hash(path) -> str:
    """SHA-256 (hex) of a file's bytes (cached on path, size and modification time)."""
    st = Path(path).stat()
    return _file_hash(str(Path(path).resolve()), st.st_size, st.st_mtime_ns)


@dataclass(frozen=True, eq=False)
class TrialSource:
    """Where a worker gets one trial.

    name : str
        Trial name (as in tables and ``trials.json``).
    identity : str
        Content hash of the data (file bytes or arrays): part of every cell key,
        so results of changed data are never reused.
    groups : tuple of str
        Groups of the trial (``trials.json``; ``("all_trials",)`` at least).
    path : str or None
        BROAD ``.hdf5`` file, read by the worker; ``None`` for in-memory trials.
    trial : object or None
        The in-memory trial (pickled to workers); ``None`` for files.
    """

    name: str
    identity: str
    groups: tuple
    path: str | None = None
    trial: object = None

    @classmethod
    def from_file(cls, path) -> "TrialSource":
        """A BROAD file; groups from the ``trials.json`` beside it."""
        p = Path(path)
        groups = _groups_from_listing(p.parent / "trials.json", p.stem)
        return cls(p.stem, file_hash(p), _with_all(groups), str(p.resolve()), None)

    @classmethod
    def from_trial(cls, trial) -> "TrialSource":
        """A trial object held in memory (e.g. a simulated or synthetic recording)."""
        for f in ("name", "gyr", "acc", "mag", "quat_ref", "movement", "rate"):
            if not hasattr(trial, f):
                raise ValueError(f"trial object {trial!r} lacks the field {f!r} (see wsnmocap.io.BroadTrial)")
        groups = tuple(getattr(trial, "groups", ()) or ())
        return cls(str(trial.name), trial_fingerprint(trial), _with_all(groups), None, trial)

    def read(self):
        """The trial at its native rate."""
        if self.trial is not None:
            return self.trial
        return load_broad_trial(self.path)


def _with_all(groups) -> tuple:
    g = [str(x) for x in groups]
    if "all_trials" not in g:
        g.insert(0, "all_trials")
    return tuple(g)


def _groups_from_listing(listing: Path, name: str) -> tuple:
    if not listing.is_file():
        return ()
    try:
        entry = json.loads(listing.read_text(encoding="utf-8")).get("trials", {}).get(name, {})
    except (OSError, ValueError, AttributeError) as exc:
        raise ValueError(f"cannot read trial groups from {listing}: {exc}") from exc
    groups = entry.get("groups", []) if isinstance(entry, dict) else []
    return tuple(g for g in groups if isinstance(g, str))


def group_order(directory=None) -> list[str]:
    """Group names in the order ``trials.json`` lists them (``[]`` without a listing)."""
    d = Path(directory) if directory is not None else broad_data_dir()
    if d is None or not (d / "trials.json").is_file():
        return []
    try:
        groups = json.loads((d / "trials.json").read_text(encoding="utf-8")).get("groups", [])
    except (OSError, ValueError, AttributeError):
        return []
    return [g["name"] for g in groups if isinstance(g, dict) and isinstance(g.get("name"), str)]


def resolve_trials(names, directory=None) -> list[TrialSource]:
    """Trial sources for ``names`` (``"all"``, a comma-separated string or a list) in ``directory``.

    ``directory`` defaults to :func:`wsnmocap.io.broad_data_dir`. A name may be
    the full trial name or an unambiguous prefix (``"02"``). Raises
    ``ValueError`` naming the unknown or ambiguous trial, or a missing folder.
    """
    d = Path(directory) if directory is not None else broad_data_dir()
    if d is None:
        raise ValueError(
            "no BROAD data folder found: pass --data DIR or set WSNMOCAP_BROAD (see wsnmocap.io.broad_data_dir)"
        )
    if not d.is_dir():
        raise ValueError(f"data folder {d} does not exist")
    files = {p.stem: p for p in list_broad_trials(d)}
    if not files:
        raise ValueError(f"no .hdf5 trial files in {d}")
    if isinstance(names, str):
        items = [s.strip() for s in names.split(",") if s.strip()]
    else:
        items = [str(s).strip() for s in names if str(s).strip()]
    if not items:
        raise ValueError("no trial given; name trials or use 'all'")
    chosen: list[str] = []
    for item in items:
        if item.lower() == "all":
            chosen.extend(sorted(files))
            continue
        if item.endswith(".hdf5"):
            item = item[:-5]
        if item in files:
            chosen.append(item)
            continue
        matches = [n for n in sorted(files) if n.startswith(item)]
        if len(matches) == 1:
            chosen.append(matches[0])
        elif not matches:
            raise ValueError(f"unknown trial {item!r} in {d}; available: {', '.join(sorted(files))}")
        else:
            raise ValueError(f"trial {item!r} is ambiguous in {d}: {', '.join(matches)}")
    unique = list(dict.fromkeys(chosen))
    return [TrialSource.from_file(files[n]) for n in unique]


# Per-process cache of loaded (and resampled) trials, keyed by identity and rate.
_CACHE: dict = {}
_CACHE_MAX = 4


def load(source: TrialSource, rate):
    """The trial of ``source`` at ``rate`` (Hz or ``"native"``), cached per process.

    Resampling uses :func:`wsnmocap.resample.resample_trial`.
    """
    key = (source.identity, rate_key(rate))
    hit = _CACHE.get(key)
    if hit is not None:
        return hit
    trial = source.read()
    if rate != NATIVE and not math.isclose(float(rate), float(trial.rate), rel_tol=1e-12):
        trial = resample(trial, float(rate))
    if len(_CACHE) >= _CACHE_MAX:
        _CACHE.pop(next(iter(_CACHE)))
    _CACHE[key] = trial
    return trial


def resample(trial, rate: float):
    """``wsnmocap.resample.resample_trial(trial, rate)``, with a clear error while it is missing."""
    try:
        from ..resample import resample_trial
    except ImportError as exc:
        raise ValueError(
            f"resampling to {rate:g} Hz needs wsnmocap.resample.resample_trial, which is not available "
            f"({exc}); use rate 'native'"
        ) from None
    return resample_trial(trial, rate)
