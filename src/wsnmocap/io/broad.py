"""Reader for BROAD trials (Berlin Robust Orientation Estimation Assessment Dataset).

Each trial is one HDF5 file with, at its root, the datasets ``imu_gyr``
(rad/s), ``imu_acc`` (m/s²), ``imu_mag`` (µT), all ``(N, 3)`` in the sensor
frame, ``opt_quat`` ``(N, 4)`` (optical ground truth, Hamilton, scalar first
``[w, x, y, z]``, rotating sensor-frame vectors into ENU, NaN rows where the
cameras lost the body), ``opt_pos`` ``(N, 3)`` (m) and ``movement`` ``(N,)``
bool, and the attributes ``sampling_rate`` (Hz) and ``info`` (text). A
``trials.json`` beside the files gives each trial's groups.

BROAD: Laidig, Caruso, Cereatti, Seel, "BROAD — A Benchmark for Robust Inertial
Orientation Estimation", Data 6(7):72, 2021, CC BY 4.0.

This module depends only on numpy, h5py and the standard library, so readers
stay usable without the estimator stack.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np

__all__ = ["BroadTrial", "load_broad_trial", "broad_data_dir", "list_broad_trials", "BROAD_ENV_VAR"]

#: Environment variable that, when set, names the BROAD folder.
BROAD_ENV_VAR = "WSNMOCAP_BROAD"

# (dataset name, width of the second axis or None for 1-D, kind)
_FIELDS = (
    ("imu_gyr", 3, "float"),
    ("imu_acc", 3, "float"),
    ("imu_mag", 3, "float"),
    ("opt_quat", 4, "float"),
    ("opt_pos", 3, "float"),
    ("movement", None, "bool"),
)


@dataclass(frozen=True, eq=False)
class BroadTrial:
    """One BROAD trial, fully read into memory.

    Attributes
    ----------
    name : str
        Trial name (the file name without ``.hdf5``).
    gyr, acc, mag : ndarray (N, 3) float64
        Angular rate (rad/s), specific force (m/s²), magnetic field (µT), sensor frame.
    quat_ref : ndarray (N, 4) float64
        Ground-truth orientation, Hamilton scalar-first, sensor to ENU; NaN rows
        where the optical reference is missing.
    pos : ndarray (N, 3) float64
        Optical position, m.
    movement : ndarray (N,) bool
        Samples that count for error metrics.
    rate : float
        Sampling rate, Hz (285.714… for BROAD).
    info : str
        The file's description attribute ("" when absent).
    groups : list of str
        Groups from ``trials.json`` beside the file ([] when absent or unlisted).
    description : str
        Trial description from ``trials.json`` ("" when absent).
    path : Path
        The file read.
    """

    name: str
    gyr: np.ndarray
    acc: np.ndarray
    mag: np.ndarray
    quat_ref: np.ndarray
    pos: np.ndarray
    movement: np.ndarray
    rate: float
    info: str = ""
    groups: list[str] = field(default_factory=list)
    description: str = ""
    path: Path | None = None

    def __len__(self) -> int:
        return len(self.gyr)

    @property
    def dt(self) -> float:
        """Sample period, s."""
        return 1.0 / self.rate

    @property
    def time(self) -> np.ndarray:
        """Sample times ``(N,)`` in s, starting at 0."""
        return np.arange(len(self)) / self.rate


def _read_field(f: h5py.File, name: str, width, kind: str, path: Path) -> np.ndarray:
    if name not in f:
        raise ValueError(f"BROAD file {path}: missing dataset {name!r}")
    obj = f[name]
    if not isinstance(obj, h5py.Dataset):
        raise ValueError(f"BROAD file {path}: {name!r} is a {type(obj).__name__}, expected a dataset")
    expected = "(N,)" if width is None else f"(N, {width})"
    shape = obj.shape
    if width is None:
        ok_shape = len(shape) == 1
    else:
        ok_shape = len(shape) == 2 and shape[1] == width
    if not ok_shape:
        raise ValueError(f"BROAD file {path}: dataset {name!r} must have shape {expected}, got {shape}")
    dt = obj.dtype
    if kind == "float":
        if dt.kind != "f":
            raise ValueError(f"BROAD file {path}: dataset {name!r} must be floating point, got dtype {dt}")
    elif dt.kind not in "bui":
        raise ValueError(f"BROAD file {path}: dataset {name!r} must be boolean, got dtype {dt}")
    try:
        data = obj[()]
    except OSError as exc:
        raise ValueError(f"BROAD file {path}: cannot read dataset {name!r}: {exc}") from exc
    if kind == "float":
        return np.ascontiguousarray(data, dtype=np.float64)
    if dt.kind != "b":
        # Integer 0/1 is how some tools (e.g. MATLAB) store logicals; anything else is not a mask.
        if np.any((data != 0) & (data != 1)):
            raise ValueError(
                f"BROAD file {path}: dataset {name!r} must be boolean (or 0/1), got other integer values"
            )
    return np.asarray(data, dtype=bool)


def _read_rate(f: h5py.File, path: Path) -> float:
    if "sampling_rate" not in f.attrs:
        raise ValueError(f"BROAD file {path}: missing attribute 'sampling_rate'")
    raw = np.asarray(f.attrs["sampling_rate"])
    if raw.size != 1 or raw.dtype.kind not in "fiu":
        raise ValueError(f"BROAD file {path}: attribute 'sampling_rate' must be one number, got {raw!r}")
    rate = float(raw.reshape(()))
    if not (np.isfinite(rate) and rate > 0):
        raise ValueError(f"BROAD file {path}: attribute 'sampling_rate' must be positive, got {rate}")
    return rate


def _read_info(f: h5py.File) -> str:
    raw = f.attrs.get("info", "")
    if isinstance(raw, bytes):
        return raw.decode("utf-8", errors="replace")
    if isinstance(raw, np.ndarray) and raw.size == 1:
        raw = raw.reshape(()).item()
        if isinstance(raw, bytes):
            return raw.decode("utf-8", errors="replace")
    return str(raw)


def _trial_listing(path: Path, name: str) -> tuple[list[str], str]:
    listing = path.parent / "trials.json"
    if not listing.is_file():
        return [], ""
    try:
        with open(listing, encoding="utf-8") as fh:
            trials = json.load(fh).get("trials", {})
    except (OSError, ValueError, AttributeError) as exc:
        raise ValueError(f"cannot read trial groups from {listing}: {exc}") from exc
    entry = trials.get(name) if isinstance(trials, dict) else None
    if not isinstance(entry, dict):
        return [], ""
    groups = entry.get("groups", [])
    if not isinstance(groups, list) or not all(isinstance(g, str) for g in groups):
        raise ValueError(f"{listing}: 'groups' of trial {name!r} must be a list of strings")
    return list(groups), str(entry.get("description", ""))


def _resolve(path) -> Path:
    p = Path(path)
    if p.exists() or p.suffix:
        return p
    # A bare trial name such as "02_undisturbed_slow_rotation_B": look in the BROAD folder.
    d = broad_data_dir()
    if d is not None and (d / f"{p.name}.hdf5").is_file():
        return d / f"{p.name}.hdf5"
    return p


def load_broad_trial(path) -> BroadTrial:
    """Read one BROAD trial file completely and validate it.

    ``path`` is the ``.hdf5`` file, or a bare trial name looked up in
    :func:`broad_data_dir`. Raises ``FileNotFoundError`` if it does not exist
    and ``ValueError`` (naming the file and the field) for a file that is not
    HDF5, lacks a dataset or ``sampling_rate``, or has a dataset of the wrong
    shape, dtype or length. Nothing is returned unless every field was read.
    Quaternions in ``quat_ref`` are Hamilton, scalar first, sensor to ENU.
    """
    p = _resolve(path)
    if not p.is_file():
        raise FileNotFoundError(f"BROAD trial file not found: {p}")
    try:
        f = h5py.File(p, "r")
    except OSError as exc:
        raise ValueError(f"BROAD file {p}: not a readable HDF5 file ({exc})") from exc
    with f:
        data = {name: _read_field(f, name, width, kind, p) for name, width, kind in _FIELDS}
        rate = _read_rate(f, p)
        info = _read_info(f)
    n = len(data["imu_gyr"])
    for name, arr in data.items():
        if len(arr) != n:
            raise ValueError(
                f"BROAD file {p}: dataset {name!r} has shape {arr.shape}, but 'imu_gyr' has {n} samples"
            )
    name = p.stem
    groups, description = _trial_listing(p, name)
    return BroadTrial(
        name=name,
        gyr=data["imu_gyr"],
        acc=data["imu_acc"],
        mag=data["imu_mag"],
        quat_ref=data["opt_quat"],
        pos=data["opt_pos"],
        movement=data["movement"],
        rate=rate,
        info=info,
        groups=groups,
        description=description,
        path=p,
    )


def broad_data_dir() -> Path | None:
    """The folder holding the BROAD trials, or ``None`` if it cannot be found.

    If the environment variable ``WSNMOCAP_BROAD`` is set (non-empty) it is the
    only place looked at. Otherwise the first ``shared/data/broad`` folder is
    taken found by walking up from this file and then from the current
    directory; for the usual layout that is ``../shared/data/broad`` beside the
    repository root.
    """
    env = os.environ.get(BROAD_ENV_VAR, "").strip()
    if env:
        p = Path(env).expanduser()
        return p if p.is_dir() else None
    for start in (Path(__file__).resolve().parent, Path.cwd().resolve()):
        for base in (start, *start.parents):
            cand = base / "shared" / "data" / "broad"
            if cand.is_dir():
                return cand
    return None


def list_broad_trials(directory=None) -> list[Path]:
    """Sorted ``.hdf5`` trial files in ``directory`` (default :func:`broad_data_dir`; [] if none found).

    Raises ``ValueError`` naming ``directory`` when it is given but not a folder.
    """
    if directory is None:
        d = broad_data_dir()
        if d is None:
            return []
    else:
        d = Path(directory)
        if not d.is_dir():
            raise ValueError(f"directory is not a folder: {d}")
    return sorted(p for p in d.glob("*.hdf5") if p.is_file())
