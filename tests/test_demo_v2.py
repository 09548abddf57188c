"""``wsnmocap demo``'s wire-v2 rows: the paper's scenario with ``bridge`` and ``bridge+fill``."""

from __future__ import annotations

import numpy as np
import pytest

from wsnmocap import metrics
from wsnmocap.experiments import run_arm_extension
from wsnmocap.experiments.methods import DEFAULT_STRATEGIES, MethodSpec, run_method
from wsnmocap.simulation import ArmExtension, simulate_arm


@pytest.fixture(scope="module")
def result():
    return run_arm_extension(strategies=["hold", "interp", "bridge", "bridge+fill"], section2=False)


def test_the_v2_rows_are_in_the_default_demo_and_say_their_parameters(result):
    assert {"bridge", "bridge+fill"} <= set(DEFAULT_STRATEGIES)
    label = result.row("bridge+fill")["label"]
    assert "wire v2" in label and "1,1,2,4,4 | 2,2,4,6,8 (by sequence number)" in label and "±250 dps" in label


def test_bridge_recovers_at_the_first_packet_and_fill_rebuilds_the_gap(result):
    hold, interp, bridge, fill, ref = (result.row(k) for k in ("hold", "interp", "bridge", "bridge+fill", "no-loss"))
    # The bridge carries the gap across: after the loss as good as the best receiver-side rebuild, far better than hold.
    assert bridge["peak_after_loss_deg"] < 0.25 * hold["peak_after_loss_deg"]
    assert bridge["peak_after_loss_deg"] <= interp["peak_after_loss_deg"] + 0.5
    # During the gap bridge holds (the peak is the held gap), the fill rebuilds it: near the lossless run.
    assert bridge["peak_elbow_error_deg"] > 5 * fill["peak_elbow_error_deg"]
    assert fill["rms_elbow_error_deg"] < 1.2 * ref["rms_elbow_error_deg"]
    assert fill["time_above_threshold_s"] == 0.0


def test_without_loss_the_v2_path_costs_only_quantisation():
    rec = simulate_arm(ArmExtension(rest_before=1.0, rest_after=1.0), seed=3)
    h = rec["humerus"]
    v1 = run_method(MethodSpec("hold", "", "madgwick", "hold"), h.gyr, h.acc, h.mag, rec.dt)
    v2 = run_method(MethodSpec("bridge", "", "madgwick", "bridge"), h.gyr, h.acc, h.mag, rec.dt)
    d = np.degrees(metrics.orientation_error(v2, v1).total)
    assert v2.shape == v1.shape and np.all(np.isfinite(v2))
    assert 0 < np.max(d) < 1.0
