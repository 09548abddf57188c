"""v2 nodes of a replayed trial integrate at the trial's native rate, as firmware does between output samples."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from wsnmocap import quaternion as qt
from wsnmocap.io.csv import ImuRecording
from wsnmocap.node.ranges import EVAL_FULL_SCALE
from wsnmocap.streaming import arm_body
from wsnmocap.streaming.emulator import Emulator, load_source
from wsnmocap.streaming.sources import _assign, _trial_signals
from wsnmocap.streaming.wire import SensorConfig, decode_packet

NATIVE = 300.0
RATE = 50.0
FS = EVAL_FULL_SCALE
SENSORS = SensorConfig(FS.gyr_lsb, FS.acc_lsb, FS.mag_lsb, *FS.limits)
BROAD = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "broad"


def _coning_trial(seconds=6.0):
    """A fast coning motion (the rate vector turns at 3 Hz): body-rate integration of its samples drifts."""
    t = np.arange(int(seconds * NATIVE)) / NATIVE
    w = 2 * np.pi * 3.0
    gyr = np.column_stack([6.0 * np.cos(w * t), 6.0 * np.sin(w * t), np.full_like(t, 1.0)])
    acc = np.tile([0.0, 0.0, 9.81], (t.size, 1))
    mag = np.tile([20.0, 0.0, -40.0], (t.size, 1))
    return ImuRecording("coning", t, gyr, acc, mag=mag, rate=NATIVE)


def _node_orientations(body, signals):
    plan = Emulator(body, signals, packet_format="v2").plans[0]
    return np.array([decode_packet(b).quaternion for b in plan.packets]), plan


def test_a_replayed_trial_is_integrated_at_its_native_rate():
    from wsnmocap.node import node_stream
    from wsnmocap.resample import resample_trial

    trial = _coning_trial()
    body = arm_body(sensors=SENSORS)
    signals = _assign(body, _trial_signals(trial, RATE, None), "coning")
    q_node, plan = _node_orientations(body, signals)
    r = resample_trial(trial, RATE)
    ns = node_stream(trial.gyr, NATIVE, RATE, r.acc, r.mag, FS)
    P = body.samples_per_packet
    m = len(q_node)
    assert m == len(r.gyr) // P
    # Each packet carries the node's native-rate orientation at its last sample, to the wire's 16-bit rounding (≤ 0.006°).
    assert np.degrees(qt.angle_between(q_node, ns.q[P - 1:m * P:P])).max() < 0.01
    raw = np.vstack([decode_packet(b).raw for b in plan.packets])
    np.testing.assert_array_equal(raw, ns.counts[:m * P])
    # Integrating the output-rate samples instead (what the emulator did) misses the coning between them.
    body_rate = {nid: type(s)(s.node_id, s.segment, s.counts, s.present) for nid, s in signals.items()}
    q_coarse, _ = _node_orientations(body, body_rate)
    coarse = np.degrees(qt.angle_between(q_coarse, ns.q[P - 1:m * P:P])).max()
    assert coarse > 0.5


@pytest.mark.skipif(not BROAD.is_dir(), reason="BROAD data not found (../shared/data/broad)")
def test_broad_replay_sends_what_the_v2_evaluation_decodes():
    from wsnmocap.evaluation.packet_v2 import decode_v2_samples
    from wsnmocap.io import load_broad_trial
    from wsnmocap.resample import resample_trial

    name = "02_undisturbed_slow_rotation_B"
    body = arm_body(sensors=SENSORS)
    q_emulated, _ = _node_orientations(body, load_source(f"broad:{name}", body, duration=12.0))
    trial = load_broad_trial(name)
    r = resample_trial(trial, RATE)
    dec = decode_v2_samples(trial.gyr, trial.rate, RATE, r.acc, r.mag, body.samples_per_packet, full_scale=FS)
    np.testing.assert_array_equal(q_emulated, dec.packets.q_end[: len(q_emulated)])
