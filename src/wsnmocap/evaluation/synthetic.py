"""Synthetic trials with known answers, in BROAD's layout (for tests, examples and smoke runs).

:func:`constant_rotation_trial` builds a :class:`wsnmocap.io.BroadTrial` of a
sensor turning at a constant rate about the vertical, with noise-free
gyroscope, accelerometer and magnetometer, so the error of every strategy is
known in closed form (see tests/test_evaluation.py). :func:`write_broad_file`
stores any trial in the BROAD HDF5 layout, so the command line can read it.

Quaternions are Hamilton, scalar first ``[w, x, y, z]``, sensor→ENU.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .. import frames
from .. import quaternion as qt
from ..io import BroadTrial

__all__ = ["constant_rotation_trial", "write_broad_file"]


def constant_rotation_trial(
    n: int = 1500,
    rate: float = 50.0,
    omega: float = 0.5,
    tilt_deg: float = 20.0,
    dip_deg: float = 60.0,
    rest: int = 50,
    name: str = "synthetic_constant_rotation",
    groups=("all_trials", "undisturbed", "rotation", "slow"),
) -> BroadTrial:
    """A sensor tilted by ``tilt_deg`` about east, turning at ``omega`` rad/s about the vertical.

    The true orientation is ``q(t) = exp(ω·t·z) ⊗ q0`` (earth-frame rotation
    about up), so the body rate is constant and the gyroscope samples (mean
    rate over each step) are exact; acc is gravity (9.81 m/s², up) and mag a
    48 µT field with ``dip_deg`` dip, both rotated into the sensor frame
    without noise. ``movement`` is False for the first ``rest`` samples.
    Every error is then a rotation about the vertical: heading error = total
    error, inclination error = 0.
    """
    if n < 2 or rate <= 0:
        raise ValueError(f"need n >= 2 samples and a positive rate, got n={n}, rate={rate}")
    dt = 1.0 / rate
    t = np.arange(1, n + 1) * dt
    q0 = qt.from_axis_angle([1.0, 0.0, 0.0], np.radians(tilt_deg))
    q = qt.multiply(qt.from_rotvec(np.outer(omega * t, [0.0, 0.0, 1.0])), np.tile(q0, (n, 1)))
    body_rate = qt.rotate(qt.conjugate(q0), np.array([0.0, 0.0, omega]))
    gyr = np.tile(body_rate, (n, 1))
    acc = qt.rotate(qt.conjugate(q), np.tile(frames.gravity_reference(g=9.81), (n, 1)))
    mag = qt.rotate(qt.conjugate(q), np.tile(frames.magnetic_reference(np.radians(dip_deg), magnitude=48.0), (n, 1)))
    movement = np.ones(n, dtype=bool)
    movement[:rest] = False
    return BroadTrial(
        name=name, gyr=gyr, acc=acc, mag=mag, quat_ref=q, pos=np.zeros((n, 3)), movement=movement,
        rate=float(rate), info="synthetic constant rotation about the vertical", groups=list(groups),
    )


def write_broad_file(trial, folder, listing: bool = True) -> Path:
    """Write ``trial`` as ``folder/<name>.hdf5`` in the BROAD layout; with ``listing``, add it to ``trials.json``."""
    import h5py

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{trial.name}.hdf5"
    with h5py.File(path, "w") as f:
        f["imu_gyr"] = np.asarray(trial.gyr, dtype=np.float64)
        f["imu_acc"] = np.asarray(trial.acc, dtype=np.float64)
        f["imu_mag"] = np.asarray(trial.mag, dtype=np.float64)
        f["opt_quat"] = np.asarray(trial.quat_ref, dtype=np.float64)
        f["opt_pos"] = np.asarray(getattr(trial, "pos", np.zeros((len(trial.gyr), 3))), dtype=np.float64)
        f["movement"] = np.asarray(trial.movement, dtype=bool)
        f.attrs["sampling_rate"] = float(trial.rate)
        f.attrs["info"] = str(getattr(trial, "info", ""))
    if listing:
        lp = folder / "trials.json"
        data = json.loads(lp.read_text(encoding="utf-8")) if lp.is_file() else {"groups": [], "trials": {}}
        groups = list(getattr(trial, "groups", []) or ["all_trials"])
        known = {g["name"] for g in data.get("groups", [])}
        for g in groups:
            if g not in known:
                data.setdefault("groups", []).append({"name": g, "level": 0 if g == "all_trials" else 1, "category": ""})
        data.setdefault("trials", {})[trial.name] = {"description": str(getattr(trial, "description", "")),
                                                    "groups": groups}
        lp.write_text(json.dumps(data, indent=1), encoding="utf-8")
    return path
