"""The paper's arm-extension experiment and its report: behaviour, invariants, files."""

import csv
import json
import math
import re

import numpy as np
import pytest

from wsnmocap import joints
from wsnmocap.experiments import (
    DEFAULT_STRATEGIES,
    REFERENCE,
    SINGLE_FRAME,
    hold_last,
    method_specs,
    run_arm_extension,
    run_linear_pitch,
    write_report,
)
from wsnmocap.hybrid import STRATEGIES

FAST = ["hold", "slerp", "interp+slerp"]


@pytest.fixture(scope="module")
def result():
    return run_arm_extension(seed=0, strategies=FAST)


@pytest.fixture(scope="module")
def report_dir(result, tmp_path_factory):
    out = tmp_path_factory.mktemp("report")
    return write_report(result, out, dpi=50), out


def _rows_equal(a, b):
    if a.keys() != b.keys():
        return False
    for k in a:
        x, y = a[k], b[k]
        if isinstance(x, float) and math.isnan(x):
            if not (isinstance(y, float) and math.isnan(y)):
                return False
        elif x != y:
            return False
    return True


# ----------------------------------------------------------------------------- the set-up
def test_truth_elbow_angle_is_zero_throughout(result):
    assert np.max(np.abs(result.truth["elbow"])) < 1e-9
    assert np.max(np.abs(result.truth["elbow_rotation"])) < 1e-6
    # The arm really moves: 90° of humerus pitch, from hanging to horizontal.
    pitch = np.degrees(result.truth["pitch_humerus"])
    assert pitch[0] == pytest.approx(-90.0, abs=1e-6) and pitch[-1] == pytest.approx(0.0, abs=1e-6)


def test_the_papers_loss_hits_the_humerus_only(result):
    # 4 packets of 6 samples after sample 80: packets 14..17 = samples 84..107, mid-movement.
    (ev,) = result.events
    assert (ev.start, ev.length, ev.next_received) == (84, 24, 108)
    assert result.received.sum() == len(result.t) - 24
    assert 1.0 < result.t[ev.start] < 3.0
    # The forearm stream is lossless, so its estimate does not depend on the humerus strategy.
    for key in ("hold", "slerp"):
        np.testing.assert_array_equal(result.methods[key].q["forearm"], result.methods[REFERENCE].q["forearm"])


def test_methods_and_rows(result):
    assert list(result.methods) == [SINGLE_FRAME, *FAST, REFERENCE]
    assert [r["method"] for r in result.rows] == list(result.methods)
    for m in result.methods.values():
        n = len(result.t)
        assert m.q["humerus"].shape == (n, 4) and m.elbow.shape == (n,)
        assert np.all(np.isfinite(m.q["humerus"]))
        np.testing.assert_allclose(m.elbow, joints.pitch_difference_angle(m.q["humerus"], m.q["forearm"]))
    assert result.row("slerp")["filter"] == "madgwick"
    with pytest.raises(KeyError):
        result.row("nope")


def test_default_runs_every_strategy():
    names = [s.key for s in method_specs()]
    assert names[0] == SINGLE_FRAME and names[-1] == REFERENCE
    assert set(STRATEGIES) <= set(names) and "interp+slerp" in names
    assert tuple(names[1:-1]) == DEFAULT_STRATEGIES
    specs = {s.key: s for s in method_specs()}
    assert specs["ekf"].filter == "ekf" and specs["slerp"].filter == "madgwick"


# ----------------------------------------------------------------------------- behaviour
def test_slerp_equals_hold_until_the_gap_ends(result):
    end = result.events[0].next_received
    np.testing.assert_array_equal(result.methods["hold"].q["humerus"][:end], result.methods["slerp"].q["humerus"][:end])


def test_hold_deviates_long_after_the_loss_and_slerp_recovers_fast(result):
    hold, slerp = result.row("hold"), result.row("slerp")
    # Same frozen output in the gap, so the whole-run peaks are equal ...
    assert hold["peak_elbow_error_deg"] == pytest.approx(slerp["peak_elbow_error_deg"])
    # ... but after the gap the filter alone is still ~35° off and needs > 2 s (the paper: > 2 s) ...
    assert hold["peak_after_loss_deg"] > 25.0
    assert hold["recovery_time_s"] > 2.0 and hold["recovered"]
    assert hold["time_above_threshold_s"] > 2.0
    # ... while the hybrid is back within a few degrees almost at once.
    assert slerp["peak_after_loss_deg"] < hold["peak_after_loss_deg"] / 3
    assert slerp["recovery_time_s"] < 0.5
    assert slerp["rms_elbow_error_deg"] < hold["rms_elbow_error_deg"] / 2


def test_single_frame_is_jerky_and_the_reference_is_accurate(result):
    sf, hold, ref = result.row(SINGLE_FRAME), result.row("hold"), result.row(REFERENCE)
    assert sf["rms_jerk_received_rad_s3"] > 3 * hold["rms_jerk_received_rad_s3"]
    assert sf["peak_after_loss_deg"] < 20.0  # the paper's bound for TRIAD
    assert ref["peak_elbow_error_deg"] < 5.0 and ref["time_above_threshold_s"] == 0.0
    assert math.isnan(ref["peak_after_loss_deg"])
    for r in result.rows:
        assert r["jerk_ratio"] > 1.0  # every estimate is rougher than the minimum-jerk truth


def test_no_loss_makes_every_filter_strategy_identical():
    r = run_arm_extension(profile="none", strategies=["hold", "slerp"], section2=False)
    assert r.events == ()
    ref = r.methods[REFERENCE].q["humerus"]
    for key in ("hold", "slerp"):
        np.testing.assert_array_equal(r.methods[key].q["humerus"], ref)
        assert math.isnan(r.row(key)["recovery_time_s"])


def test_same_seed_same_table_other_seed_other_table(result):
    again = run_arm_extension(seed=0, strategies=FAST)
    assert all(_rows_equal(a, b) for a, b in zip(result.rows, again.rows))
    assert all(_rows_equal(a, b) for a, b in zip(result.section2.rows, again.section2.rows))
    other = run_arm_extension(seed=1, strategies=["hold"], section2=False)
    assert other.row("hold")["rms_elbow_error_deg"] != result.row("hold")["rms_elbow_error_deg"]


def test_duration_sets_the_recording_length():
    r = run_arm_extension(strategies=["hold"], duration=4.0, section2=False)
    assert len(r.t) == 200 and r.settings["n_samples"] == 200


def test_hold_last_known_answer():
    q = np.array([[1.0, 0, 0, 0], [0, 1.0, 0, 0], [0, 0, 1.0, 0], [np.nan] * 4, [0, 0, 0, 1.0]])
    rec = np.array([False, True, False, True, True])
    out = hold_last(q, rec)
    assert np.all(np.isnan(out[0]))
    np.testing.assert_array_equal(out[1:4], np.tile([0, 1.0, 0, 0], (3, 1)))  # lost and NaN rows hold
    np.testing.assert_array_equal(out[4], [0, 0, 0, 1.0])


# ----------------------------------------------------------------------------- Section II
def test_section2_linear_pitch():
    s2 = run_linear_pitch(seed=0)
    (ev,) = s2.loss.events
    assert ev.start == 2004 and ev.length == 240  # after 40 s at 50 Hz
    np.testing.assert_allclose(np.diff(np.degrees(s2.truth_pitch)), 2.0 / 50, atol=1e-9)
    missed = ev.length / s2.rate * 2.0  # degrees the held output misses at 2 °/s
    sf, df = s2.row("single-frame"), s2.row("data-fusion")
    for r in (sf, df):
        assert r["max_pitch_error_deg"] == pytest.approx(missed, abs=1.5)
    # The single frame is back at once; the filter is still off when the packets return.
    assert sf["max_pitch_error_after_loss_deg"] < 2.0 < df["max_pitch_error_after_loss_deg"]
    assert df["recovery_time_s"] > sf["recovery_time_s"]
    assert sf["rms_jerk_rad_s3"] > 2 * df["rms_jerk_rad_s3"]


# ----------------------------------------------------------------------------- validation
@pytest.mark.parametrize("bad", ["slurp", "hold,slurp", "slerp+slerp-output", "ekf+adaptive-gain", "hold,hold", ""])
def test_bad_strategies_are_named(bad):
    with pytest.raises(ValueError) as exc:
        method_specs(bad)
    assert repr(bad.split(",")[-1]) in str(exc.value) or repr(bad) in str(exc.value)


def test_bad_profile_is_named():
    with pytest.raises(ValueError, match="wobble"):
        run_arm_extension(profile="wobble:3")
    with pytest.raises(ValueError, match="seed"):
        run_arm_extension(seed=-1)
    with pytest.raises(ValueError, match="duration"):
        run_arm_extension(duration=0.0)


# ----------------------------------------------------------------------------- report
def test_figures_are_non_empty_pngs(report_dir, result):
    report, out = report_dir
    pngs = sorted((out / "figures").glob("*.png"))
    assert len(pngs) == len(result.methods) + 2  # one per method, the overview, Section II
    for p in pngs:
        data = p.read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 5000


def test_report_links_every_image_and_carries_the_table(report_dir, result):
    report, out = report_dir
    assert report == out / "report.md" and report.exists()
    text = report.read_text(encoding="utf-8")
    links = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", text)
    assert len(links) == len(list((out / "figures").glob("*.png")))
    for link in links:
        assert not link.startswith("/") and (out / link).is_file()
    for key in result.methods:
        assert f"| {key} |" in text
    assert "14.9" in text and "8.5" in text  # the paper's Section II numbers beside ours
    assert "Why the numbers differ" in text


def test_table_csv_and_results_json(report_dir, result):
    _, out = report_dir
    with open(out / "table.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [r["method"] for r in rows] == list(result.methods)
    assert float(rows[1]["peak_after_loss_deg"]) == pytest.approx(result.row("hold")["peak_after_loss_deg"])
    data = json.loads((out / "results.json").read_text())
    assert data["profile"] == "burst:at=80,packets=4" and data["seed"] == 0
    assert data["loss_events"] == [{"start": 84, "length": 24, "next_received": 108}]
    assert [r["method"] for r in data["rows"]] == list(result.methods)
    assert data["rows"][-1]["peak_after_loss_deg"] is None  # NaN → null, valid JSON
    assert (out / "section2.csv").is_file()
