"""Evaluation runs: known metric values on a synthetic trial, seed derivation, aggregation, the cell store."""

import json
import math

import numpy as np
import pytest

from wsnmocap.evaluation import (
    CellStore,
    EvalOptions,
    Method,
    TrialSource,
    event_curves,
    goal_check,
    loss_seed,
    parse_method,
    parse_methods,
    parse_profiles,
    parse_seeds,
    per_group,
    plan_cells,
    run_cell,
    run_evaluation,
)
from wsnmocap.evaluation.synthetic import constant_rotation_trial
from wsnmocap.hybrid import RecoverySettings
from wsnmocap.loss import inject

W, DT, LAM = 0.5, 0.02, 24  # rad/s, s, samples lost by burst:at=500,packets=4 (samples 504..527)
BURST = "burst:at=500,packets=4"
GE = "ge:p=0.028,r=0.25"


@pytest.fixture(scope="module")
def trial():
    return constant_rotation_trial(n=1500, rate=50.0, omega=W)


def _records(trial, strategies, profiles, beta=0.0, seeds=(0,), **kw):
    ms = parse_methods(strategies, filter_options={"madgwick": {"beta": beta}}, **kw)
    return run_evaluation([trial], ms, profiles, list(seeds), rate="native").records


def _by_label(records, profile):
    return {r["label"]: r for r in records if r["profile"] == profile}


def test_lossless_noise_free_run_has_almost_zero_error(trial):
    rec = _by_label(_records(trial, "hold,slerp,interp+gated", ["none"]), "none")
    for r in rec.values():
        # Only Madgwick's first-order integration drifts: (ωΔt)³/12 per step, 0.004° after 30 s.
        assert r["total_rmse_deg"] < 0.01
        assert r["inclination_rmse_deg"] < 1e-9
        assert r["n_events"] == 0 and r["post_gap_rmse_deg"] is None and r["loss_rate"] == 0.0
        assert r["lossless_total_rmse_deg"] == pytest.approx(r["total_rmse_deg"], abs=0.0)


def test_known_burst_gives_closed_form_errors(trial):
    """β = 0 (pure gyro), rotation about the vertical at ω, 24 samples lost from sample 504.

    Held output in the gap: error (i+1)·ω·Δt at the i-th lost sample. After the
    gap hold is λ·ω·Δt behind for good; slerp leaves μ = ρτ/(λ + ρτ) = 1/7 of it
    (exact TRIAD, nothing corrects it later); interp rebuilds a constant rate exactly.
    """
    rec = _by_label(_records(trial, "hold,slerp,interp,dt-stretch", [BURST]), BURST)
    missed = math.degrees(LAM * W * DT)
    gap = math.degrees(W * DT * math.sqrt(np.mean(np.arange(1, LAM + 1) ** 2)))
    e = np.zeros(1500)
    e[504:528] = np.arange(1, LAM + 1) * W * DT
    e[528:] = LAM * W * DT
    total = math.degrees(math.sqrt(np.mean(e[50:] ** 2)))
    tol = 0.01  # degrees: the integration drift above
    h = rec["hold"]
    assert h["n_events"] == 1 and h["n_lost_samples"] == LAM
    assert h["gap_rmse_deg"] == pytest.approx(gap, abs=tol)
    assert h["post_gap_rmse_deg"] == pytest.approx(missed, abs=tol)
    assert h["peak_error_deg"] == pytest.approx(missed, abs=tol)
    assert h["total_rmse_deg"] == pytest.approx(total, abs=tol)
    assert h["heading_rmse_deg"] == pytest.approx(h["total_rmse_deg"], abs=1e-9)
    assert h["inclination_rmse_deg"] < 1e-9
    # Never back within 2° of the lossless error: recovery time = the 2 s window, one unrecovered event.
    assert h["mean_recovery_time_s"] == pytest.approx(2.0) and h["n_unrecovered"] == 1
    s = rec["slerp"]
    mu = RecoverySettings().rho * RecoverySettings().tau / (LAM + RecoverySettings().rho * RecoverySettings().tau)
    assert s["post_gap_rmse_deg"] == pytest.approx(mu * missed, abs=tol)
    assert s["gap_rmse_deg"] == pytest.approx(gap, abs=tol)  # every method holds the same output in the gap
    assert s["mean_recovery_time_s"] == 0.0
    assert rec["interp"]["post_gap_rmse_deg"] < tol
    assert rec["dt-stretch"]["post_gap_rmse_deg"] < 0.1  # one first-order step over (1 + λ)Δt


def test_event_curve_reproduces_the_hold_ramp(trial):
    res = run_evaluation([trial], parse_methods("hold", filter_options={"madgwick": {"beta": 0.0}}), [BURST], [0],
                         rate="native", options=EvalOptions(curve_pre=0.6, curve_post=1.0))
    (c,) = event_curves(res.records)
    t = np.array(c["t"])
    err = np.array(c["error_deg"])
    assert np.all(np.array(c["count"]) == 1)
    # t = 0 is the first received sample; at t = -k·Δt (k = 1..24) the held output lags by (25 - k)·ω·Δt.
    k = np.arange(1, LAM + 1)
    idx = np.searchsorted(t, -k * DT - 1e-9)
    np.testing.assert_allclose(err[idx], np.degrees((LAM + 1 - k) * W * DT), atol=0.01)
    assert np.all(np.abs(err[t >= 0] - math.degrees(LAM * W * DT)) < 0.01)
    assert np.all(np.array(c["lossless_deg"]) < 0.01)


def test_same_seeds_same_numbers_and_losses_shared_by_strategies(trial):
    def numbers(records):
        return [{k: v for k, v in r.items() if k != "elapsed_s"} for r in records]

    a = _records(trial, "hold,slerp,interp+gated", [GE], beta=0.1, seeds=(3, 4))
    b = _records(trial, "hold,slerp,interp+gated", [GE], beta=0.1, seeds=(3, 4))
    assert numbers(a) == numbers(b)
    for seed in (3, 4):
        losses = {(r["n_lost_samples"], r["loss_rate"], r["n_events"]) for r in a if r["seed"] == seed}
        assert len(losses) == 1  # every strategy saw the same lost packets
        # ... and they are the documented draw: SeedSequence(seed, spawn_key=(word(trial), word(profile))).
        real = inject(1500, GE, seed=loss_seed(seed, trial.name, GE), samples_per_packet=6)
        assert losses == {(int((~real.sample_received).sum()), real.statistics.loss_rate, len(real.events))}
    masks = [inject(1500, GE, seed=loss_seed(s, trial.name, GE)).sample_received for s in (3, 4)]
    assert not np.array_equal(*masks)


def test_loss_seed_depends_on_seed_trial_and_profile_only():
    base = loss_seed(1, "t", GE).generate_state(4)
    assert np.array_equal(base, loss_seed(1, "t", GE).generate_state(4))
    for other in (loss_seed(2, "t", GE), loss_seed(1, "u", GE), loss_seed(1, "t", "bernoulli:0.1")):
        assert not np.array_equal(base, other.generate_state(4))
    with pytest.raises(ValueError, match="seed"):
        loss_seed(-1, "t", GE)


def test_cell_keys_follow_every_input_but_not_labels(trial):
    src = TrialSource.from_trial(trial)
    m = parse_method("slerp")
    (c,) = plan_cells([src], [m], [GE], [0])
    same = plan_cells([src], [m.replace(label="renamed")], [GE], [0])[0]
    assert same.key == c.key
    changed = [
        plan_cells([src], [parse_method("slerp", settings=RecoverySettings(rho=2))], [GE], [0])[0],
        plan_cells([src], [m], [GE], [1])[0],
        plan_cells([src], [m], ["bernoulli:0.1"], [0])[0],
        plan_cells([src], [m], [GE], [0], samples_per_packet=3)[0],
        plan_cells([src], [parse_method("slerp", filter_options={"madgwick": {"beta": 0.2}})], [GE], [0])[0],
        plan_cells([TrialSource.from_trial(constant_rotation_trial(n=1500, omega=0.6))], [m], [GE], [0])[0],
    ]
    assert len({x.key for x in changed} | {c.key}) == len(changed) + 1


def test_run_cell_record_is_strict_json(trial):
    (c,) = plan_cells([TrialSource.from_trial(trial)], [parse_method("slerp")], ["none"], [0], rate="native")
    rec = run_cell(c, trial)
    back = json.loads(json.dumps(rec, allow_nan=False))  # no NaN anywhere: undefined metrics are null
    assert back["key"] == c.key and back["post_gap_rmse_deg"] is None and back["n_samples"] == 1500


def test_profiles_and_seeds_parsing():
    assert parse_profiles("none;ge:p=0.028,r=0.25") == ["none", "ge:p=0.028,r=0.25"]
    # A ';' inside a burst's lists does not start a new profile.
    assert parse_profiles(["burst:at=80;400,packets=4;2", "none", "none"]) == ["burst:at=80;400,packets=4;2", "none"]
    with pytest.raises(ValueError, match="unknown loss model 'magic'"):
        parse_profiles("none;magic:1")
    with pytest.raises(ValueError, match="bad loss profile"):
        parse_profiles("ge:p=2,r=0.5")
    assert parse_seeds("3") == [0, 1, 2]
    assert parse_seeds("4,1,4") == [4, 1]
    assert parse_seeds("2-4") == [2, 3, 4]
    assert parse_seeds([5, 6]) == [5, 6]
    for bad in ("0", "x", "1,-2", "-3"):
        with pytest.raises(ValueError, match="seeds"):
            parse_seeds(bad)


def test_method_parsing_and_filter_choice():
    assert parse_method("ekf").filter == "ekf"
    assert parse_method("ekf+slerp").label == "ekf+slerp"
    m = parse_method("slerp@mahony", filter_options={"mahony": {"kp": 2.0}})
    assert m.filter == "mahony" and dict(m.filter_options) == {"kp": 2.0} and m.label == "slerp@mahony"
    for bad, msg in [("magic", "unknown strategy 'magic'"), ("slerp@kalman", "unknown filter"),
                     ("ekf@madgwick", "needs the ekf filter"), ("adaptive-gain@ekf", "needs a filter with a gain"),
                     ("slerp+gated", "exclude")]:
        with pytest.raises(ValueError, match=msg):
            parse_method(bad)
    with pytest.raises(ValueError, match="listed twice"):
        parse_methods("slerp, slerp")
    with pytest.raises(ValueError, match="beta"):
        Method("slerp", "madgwick", (("beta", -1.0),))
    with pytest.raises(ValueError, match="has no parameter"):
        Method("slerp", "madgwick", (("kp", 1.0),))


def _row(label, trial, groups, post, total, ll, seed=0):
    return {"label": label, "profile": GE, "trial": trial, "groups": groups, "seed": seed,
            "post_gap_rmse_deg": post, "total_rmse_deg": total, "lossless_total_rmse_deg": ll}


def test_group_means_are_means_of_trial_means_over_seeds():
    g1, g2 = ["all_trials", "slow"], ["all_trials", "fast"]
    recs = [
        _row("a", "t1", g1, 1.0, 2.0, 1.0, 0), _row("a", "t1", g1, 3.0, 4.0, 1.0, 1),  # trial mean post 2, total 3
        _row("a", "t2", g2, 10.0, 10.0, 2.0, 0),
        _row("hold", "t1", g1, 5.0, 5.0, 1.0), _row("hold", "t2", g2, 8.0, 8.0, 2.0),
        _row("slerp", "t1", g1, 4.0, 4.0, 1.0), _row("slerp", "t2", g2, 12.0, 12.0, 2.0),
    ]
    rows = {(r["label"], r["group"]): r for r in per_group(recs, ["all_trials", "fast", "slow"])}
    a_all = rows[("a", "all_trials")]
    assert a_all["post_gap_rmse_deg"] == pytest.approx((2.0 + 10.0) / 2)
    assert a_all["n_trials"] == 2 and a_all["n_runs"] == 3
    assert a_all["total_over_lossless"] == pytest.approx(((3.0 + 10.0) / 2) / 1.5)
    assert rows[("a", "slow")]["post_gap_rmse_deg"] == pytest.approx(2.0)
    assert [r["group"] for r in per_group(recs, ["all_trials", "fast", "slow"]) if r["label"] == "a"] == \
        ["all_trials", "fast", "slow"]
    g = goal_check(per_group(recs), "a", GE)
    by = {x["group"]: x for x in g["groups"]}
    assert by["slow"]["beats"] and not by["fast"]["beats"] and not g["passed"]
    assert g["worst_margin_deg"] == pytest.approx(10.0 - 8.0)
    # None values (no events) are skipped, not counted as zero.
    recs.append(_row("a", "t1", g1, None, 6.0, 1.0, 2))
    assert {(r["label"], r["group"]): r for r in per_group(recs)}[("a", "slow")]["post_gap_rmse_deg"] == 2.0


def test_cell_store_survives_a_cut_line_and_garbage(tmp_path):
    p = tmp_path / "cells.jsonl"
    store = CellStore(p)
    store.add([{"key": "a", "v": 1.0}, {"key": "b", "v": float("nan")}])
    store.close()
    with open(p, "a", encoding="utf-8") as fh:
        fh.write("not json\n[1, 2]\n{\"key\": \"c\", \"v\": 3")  # garbage, a non-record, a cut-off write
    again = CellStore(p)
    assert set(again.records) == {"a", "b"} and again.records["b"]["v"] is None
    assert again.skipped_lines == 3
    again.add([{"key": "d", "v": 4.0}])
    again.close()
    assert set(CellStore(p, lock=False).records) == {"a", "b", "d"}
    assert p.read_text().endswith("\n")


def test_cell_store_refuses_a_second_writer(tmp_path):
    p = tmp_path / "cells.jsonl"
    first = CellStore(p)
    with pytest.raises(ValueError, match="another evaluation is writing"):
        CellStore(p)
    first.close()
    CellStore(p).close()
