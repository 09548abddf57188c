"""Shared pieces of the benchmark: the synthetic sequence, the timer and machine facts.

Quaternions are Hamilton, scalar first ``[w, x, y, z]``, sensor→ENU; SI units
(gyro rad/s, accelerometer m/s², magnetometer µT, time s).
"""

from __future__ import annotations

import gc
import os
import platform
import sys
import time
from dataclasses import dataclass
from importlib import metadata

import numpy as np

from wsnmocap import frames
from wsnmocap import quaternion as qt

SEED = 20240611
N_SAMPLES = 100_000
DT = 0.01  # s (100 Hz)
DIP = np.radians(60.0)  # rad, positive down
FIELD = 48.0  # µT
GYR_NOISE = 0.01  # rad/s
ACC_NOISE = 0.1  # m/s²
MAG_NOISE = 0.5  # µT


@dataclass(frozen=True)
class Sequence:
    """A 9-axis recording with its true orientation (scalar first, sensor→ENU)."""

    q_true: np.ndarray
    gyr: np.ndarray
    acc: np.ndarray
    mag: np.ndarray
    dt: float

    def __len__(self) -> int:
        return self.gyr.shape[0]


def make_sequence(n: int = N_SAMPLES, dt: float = DT, seed: int = SEED) -> Sequence:
    """Smooth rotation (incommensurate sines in the rotation vector) plus white sensor noise.

    The gyro is the mean body rate over each step, so integrating the noise-free
    rate reproduces the true orientation exactly; noise is added after.
    """
    t = np.arange(n + 1) * dt
    rv = np.stack([0.8 * np.sin(0.7 * t), 0.5 * np.sin(1.1 * t + 1.0), 1.2 * np.sin(0.3 * t + 2.0)], axis=1)
    q = qt.from_rotvec(rv)
    gyr = qt.as_rotvec(qt.multiply(qt.conjugate(q[:-1]), q[1:])) / dt
    q = q[1:]
    q_inv = qt.conjugate(q)
    acc = qt.rotate(q_inv, np.tile(frames.gravity_reference(g=frames.STANDARD_GRAVITY), (n, 1)))
    mag = qt.rotate(q_inv, np.tile(frames.magnetic_reference(DIP, magnitude=FIELD), (n, 1)))
    rng = np.random.default_rng(seed)
    gyr = gyr + rng.normal(0.0, GYR_NOISE, gyr.shape)
    acc = acc + rng.normal(0.0, ACC_NOISE, acc.shape)
    mag = mag + rng.normal(0.0, MAG_NOISE, mag.shape)
    # Every peer gets C-contiguous float64 (vqf requires it; no library pays for a copy).
    return Sequence(*(np.ascontiguousarray(x, dtype=np.float64) for x in (q, gyr, acc, mag)), dt=dt)


@dataclass
class Timing:
    """Wall times (s) of repeated calls on ``n`` samples; the last call's return value.

    ``cpu_times`` are the calling thread's CPU times of the same calls (``time.thread_time``):
    unlike wall time they do not count the time other processes held the core, so on a
    shared machine a ratio of best CPU times moves less between runs.
    """

    times: list
    n: int
    result: object = None
    cpu_times: list | None = None

    @property
    def best(self) -> float:
        return min(self.times)

    @property
    def median(self) -> float:
        return float(np.median(self.times))

    @property
    def rate(self) -> float:
        """Samples per second from the best repeat."""
        return self.n / self.best

    @property
    def cpu_rate(self) -> float | None:
        """Samples per CPU second of the calling thread, from the best repeat (None if not measured)."""
        return self.n / min(self.cpu_times) if self.cpu_times else None


def time_calls(fn, n: int, repeat: int) -> Timing:
    """Call ``fn()`` ``repeat`` times with ``time.perf_counter``; the garbage collector is paused while timing (as timeit does)."""
    times = []
    cpu = []
    result = None
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        for _ in range(repeat):
            c0 = time.thread_time()
            t0 = time.perf_counter()
            result = fn()
            times.append(time.perf_counter() - t0)
            cpu.append(time.thread_time() - c0)
    finally:
        if was_enabled:
            gc.enable()
    return Timing(times, n, result, cpu)


def time_round_robin(calls: dict, n: int, rounds: int) -> dict:
    """Time several ``name -> fn`` calls in interleaved rounds (A B C, A B C, ...).

    Interleaving makes every method see the same background load, so a burst
    from another process cannot favour one side of a ratio.
    """
    times = {name: [] for name in calls}
    cpu = {name: [] for name in calls}
    results = {}
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        for _ in range(rounds):
            for name, fn in calls.items():
                c0 = time.thread_time()
                t0 = time.perf_counter()
                results[name] = fn()
                times[name].append(time.perf_counter() - t0)
                cpu[name].append(time.thread_time() - c0)
    finally:
        if was_enabled:
            gc.enable()
    return {name: Timing(times[name], n, results[name], cpu[name]) for name in calls}


def _version(dist: str) -> str | None:
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return None


def _cpu_model() -> str | None:
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.lower().startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or None


def machine_info() -> dict:
    """Facts that make the numbers comparable between runs."""
    try:
        usable = len(os.sched_getaffinity(0))
    except AttributeError:
        usable = None
    try:
        load = list(os.getloadavg())
    except (AttributeError, OSError):
        load = None
    return {
        "cpu_count": os.cpu_count(),
        "loadavg_1_5_15min": load,
        "cpu_usable": usable,
        "cpu_model": _cpu_model(),
        "platform": platform.platform(),
        "python": sys.version.split()[0],
        "python_implementation": platform.python_implementation(),
        "versions": {d: _version(d) for d in ("numpy", "numba", "llvmlite", "scipy", "wsnmocap", "ahrs", "imufusion", "vqf")},
        "env": {k: os.environ.get(k) for k in ("OPENBLAS_CORETYPE", "NUMBA_NUM_THREADS", "OMP_NUM_THREADS", "PYTHONDONTWRITEBYTECODE")},
    }
