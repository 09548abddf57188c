"""Where virtual nodes' samples come from: simulation, a BROAD trial, or a recording.

:func:`load_source` gives, per node id of a body, the raw counts its virtual
node sends (:class:`NodeSignal`); :class:`~.emulator.Emulator` cuts them into
packets.

Sources
-------
``sim`` (or ``sim:random``): :func:`~wsnmocap.simulation.simulate_arm` with a
:class:`~wsnmocap.simulation.RandomMotion`; ``sim:extension`` the paper's arm
extension, ``sim:elbow`` elbow flexion cycles. The humerus and forearm
signals go to the nodes on those segments; nodes on other segments take them
in turn (node ``i`` the ``i mod 2``-th).
``broad:TRIAL``: a BROAD trial (file or name in the BROAD folder) resampled
to the body's rate (:func:`~wsnmocap.resample.resample_trial`), the same
signals for every node. With ``packet_format="v2"`` its nodes integrate the
trial's gyro at the trial's native rate (285.7 Hz), as a node's firmware
does between output samples (:func:`wsnmocap.node.node_stream`).
``FILE``: a wsnmocap recording (nodes matched by segment, then in turn; a
sample the recording lost makes its packet absent from the source: it is
never sent and is counted in ``source_gaps``) or a BROAD-format HDF5 file.
SI signals are turned into counts with each node's
:class:`~.wire.SensorConfig` (rounded, clipped to int16; simulator counts are
used as they are when the scaling matches).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

from ..arrays import check_real
from ..node import node_stream
from .body import BodyConfig
from .wire import SensorConfig

__all__ = ["SOURCE_KINDS", "DEFAULT_SIM_DURATION", "NodeSignal", "NativeSignal", "load_source", "native_stream"]

#: What ``--source`` accepts.
SOURCE_KINDS = ("sim", "sim:random", "sim:extension", "sim:elbow", "broad:TRIAL", "FILE")
#: Default length of a simulated source, s.
DEFAULT_SIM_DURATION = 20.0


@dataclass(frozen=True, eq=False)
class NodeSignal:
    """What one virtual node sends: ``counts`` (N, 9) int16 ``[g a m]`` and which samples exist.

    ``present`` (N,) bool is False for samples the source does not have (lost
    in a replayed recording); a packet with any absent sample is never sent.
    """

    node_id: int
    segment: str
    counts: np.ndarray
    present: np.ndarray
    native: "NativeSignal | None" = None

    def __len__(self) -> int:
        return int(self.counts.shape[0])


@dataclass(frozen=True, eq=False)
class NativeSignal:
    """The source at the sensor's own rate, for a v2 node that integrates between output samples.

    ``gyr`` (N, 3) rad/s at ``rate`` Hz (a BROAD trial's native rate);
    ``acc`` m/s² and ``mag`` µT (M, 3), the output-rate samples at the times
    :func:`wsnmocap.resample.new_sample_times` gives for those native times.
    The node's output is cut to the first ``keep`` output samples.
    """

    gyr: np.ndarray
    rate: float
    acc: np.ndarray
    mag: np.ndarray
    keep: int


def _sim_motion(kind: str, duration: float, seed: int):
    from ..simulation import ArmExtension, ElbowFlexion, RandomMotion

    if kind in ("", "random"):
        return RandomMotion(seed=seed, length=duration)
    if kind == "extension":
        return ArmExtension()
    if kind == "elbow":
        return ElbowFlexion()
    raise ValueError(f"source 'sim:{kind}': unknown motion; expected one of random, extension, elbow")


def _counts_for(sensors: SensorConfig, gyr, acc, mag) -> tuple[np.ndarray, np.ndarray]:
    g, a, m = (np.asarray(x, dtype=np.float64) for x in (gyr, acc, mag))
    present = np.all(np.isfinite(np.hstack([g, a, m])), axis=1)
    return sensors.to_counts(g, a, m), present


@dataclass(frozen=True)
class _Ranges:
    """A :class:`~.wire.SensorConfig` as :func:`wsnmocap.node.node_stream` reads a full-scale setting."""

    gyr_lsb: tuple
    acc_lsb: tuple
    mag_lsb: tuple
    limits: tuple


def native_stream(native: NativeSignal, rate: float, sensors: SensorConfig) -> tuple[np.ndarray, np.ndarray]:
    """A v2 node's output counts ``(keep, 9)`` and orientations ``(keep, 4)`` (scalar first) from its native-rate source."""
    ranges = _Ranges(sensors.gyr_lsb, sensors.acc_lsb, sensors.mag_lsb,
                     (sensors.gyr_full_scale, sensors.acc_full_scale, sensors.mag_full_scale))
    acc, mag = (np.nan_to_num(np.asarray(x, dtype=np.float64)) for x in (native.acc, native.mag))
    ns = node_stream(np.nan_to_num(native.gyr), native.rate, rate, acc, mag, ranges)
    return ns.counts[:native.keep].astype(np.int64), ns.q[:native.keep]


def _assign(body: BodyConfig, signals: dict[str, tuple], what: str) -> dict[int, NodeSignal]:
    """Node id → its signal: a node on a segment the source has gets that one, the others take them in turn."""
    names = list(signals)
    if not names:
        raise ValueError(f"source {what} has no signals")
    out = {}
    for i, n in enumerate(body.nodes):
        name = n.segment if n.segment in signals else names[i % len(names)]
        make = signals[name]
        counts, present, *native = make(n.sensors)
        out[n.node_id] = NodeSignal(n.node_id, n.segment, counts, present, *native)
    return out


def _is_recording(path: Path) -> bool:
    try:
        with h5py.File(path, "r", locking=False) as f:
            fmt = f.attrs.get("format")
    except OSError:
        return False
    if isinstance(fmt, bytes):
        fmt = fmt.decode("utf-8", "replace")
    return fmt == "wsnmocap-recording"


def _trial_signals(trial, rate: float, duration: float | None):
    from ..resample import resample_trial

    r = resample_trial(trial, rate) if abs(trial.rate - rate) > 1e-9 else trial
    n = len(r.gyr) if duration is None else min(len(r.gyr), int(round(duration * rate)))
    if n < 1:
        raise ValueError(f"trial {getattr(trial, 'name', '')!r} has no samples at {rate} Hz")
    mag = r.mag if getattr(r, "mag", None) is not None else np.zeros_like(r.gyr)
    native = NativeSignal(np.asarray(trial.gyr, dtype=np.float64), float(trial.rate), r.acc, mag, n)
    gyr, acc, mag = r.gyr[:n], r.acc[:n], mag[:n]
    return {"trial": lambda s: (*_counts_for(s, gyr, acc, mag), native)}


def load_source(source: str, body: BodyConfig, *, duration: float | None = None, seed: int = 0) -> dict[int, NodeSignal]:
    """Per node id of ``body``, the counts its virtual node sends (sources: module docstring).

    ``duration`` (s) cuts the source (a simulation is generated that long,
    default 20 s); ``seed`` seeds the simulation. Raises ``ValueError``
    naming the source for anything unusable, ``FileNotFoundError`` for a
    missing file.
    """
    if not isinstance(source, str) or not source.strip():
        raise ValueError(f"source must be one of {', '.join(SOURCE_KINDS)}, got {source!r}")
    if duration is not None:
        check_real(duration, "duration", lo=0, lo_open=True)
    src = source.strip()
    rate = body.rate
    if src == "sim" or src.startswith("sim:"):
        from ..simulation import PAPER_PLATFORM, simulate_arm

        d = DEFAULT_SIM_DURATION if duration is None else float(duration)
        motion = _sim_motion(src[4:].strip().lower(), d, seed)
        rec = simulate_arm(motion, duration=d, rate=rate, seed=seed)
        paper = SensorConfig.from_sensor_set(PAPER_PLATFORM)

        def sim_signal(seg):
            node = rec[seg]

            def make(sensors: SensorConfig):
                if sensors == paper:
                    # The simulator's register values, exactly.
                    c = np.hstack([node.gyr_counts, node.acc_counts, node.mag_counts]).astype(np.int16)
                    return c, np.ones(len(c), bool)
                return _counts_for(sensors, node.gyr, node.acc, node.mag)

            return make

        return _assign(body, {seg: sim_signal(seg) for seg in rec.nodes}, f"{src!r}")
    if src.startswith("broad:"):
        from ..io import load_broad_trial

        name = src[6:].strip()
        if not name:
            raise ValueError("source 'broad:' needs a trial name or file, e.g. broad:02_undisturbed_slow_rotation_B")
        trial = load_broad_trial(name)
        return _assign(body, _trial_signals(trial, rate, duration), f"{src!r}")
    path = Path(src)
    if not path.is_file():
        raise FileNotFoundError(f"source {src!r}: no such file (sources: {', '.join(SOURCE_KINDS)})")
    if _is_recording(path):
        return _assign(body, _recording_signals(path, rate, duration), f"{src!r}")
    from ..io import load_broad_trial

    try:
        trial = load_broad_trial(path)
    except ValueError as exc:
        raise ValueError(f"source {src!r} is neither a wsnmocap recording nor a BROAD-format trial: {exc}") from None
    return _assign(body, _trial_signals(trial, rate, duration), f"{src!r}")


def _recording_signals(path: Path, rate: float, duration: float | None):
    from ..io import read_recording

    rec = read_recording(path)
    out = {}
    for nid, node in rec.nodes.items():
        if abs(node.rate - rate) > 1e-9:
            raise ValueError(f"source {str(path)!r}: node {nid!r} was recorded at {node.rate} Hz, the body runs at {rate} Hz")
        tl = node.timeline()
        n = len(tl) if duration is None else min(len(tl), int(round(duration * rate)))
        mag = tl.mag if tl.mag is not None else np.zeros_like(tl.gyr)
        g, a, m, ok = tl.gyr[:n], tl.acc[:n], mag[:n], tl.received[:n]

        def make(sensors, g=g, a=a, m=m, ok=ok):
            counts, present = _counts_for(sensors, np.nan_to_num(g), np.nan_to_num(a), np.nan_to_num(m))
            return counts, present & ok

        out[node.segment or nid] = make
    return out
