"""``wsnmocap eval`` and ``wsnmocap sweep`` on a folder of synthetic trials in the BROAD layout."""

import csv
import json

import pytest
from click.testing import CliRunner

from wsnmocap.cli.evaluate import eval_command, sweep_command
from wsnmocap.evaluation.synthetic import constant_rotation_trial, write_broad_file


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    d = tmp_path_factory.mktemp("broad")
    write_broad_file(constant_rotation_trial(n=900, omega=0.6, name="01_synthetic_slow"), d)
    write_broad_file(constant_rotation_trial(n=900, omega=-1.2, tilt_deg=35.0, name="02_synthetic_fast",
                                             groups=("all_trials", "undisturbed", "rotation", "fast")), d)
    return d


def run(cmd, args):
    return CliRunner().invoke(cmd, [str(a) for a in args], catch_exceptions=False)


def base(data, out):
    return ["--data", data, "--rate", "native", "--seeds", "2", "--jobs", "1", "--out", out,
            "--profiles", "none;ge:p=0.05,r=0.3"]


def test_help_lists_the_options():
    for cmd, words in ((eval_command, ["--trials", "--profiles", "--strategies", "--seeds", "--filter", "--beta",
                                       "--jobs", "--out", "SeedSequence"]),
                       (sweep_command, ["--grid", "--scheduler", "--heatmap", "--metric", "cells.jsonl"])):
        res = run(cmd, ["--help"])
        assert res.exit_code == 0
        for w in words:
            assert w in res.output


@pytest.mark.parametrize("args, words", [
    (["--profiles", "none;magic:1"], ["--profiles", "unknown loss model 'magic'"]),
    (["--profiles", "ge:p=2,r=0.5"], ["--profiles", "p"]),
    (["--strategies", "hold,magic"], ["--strategies", "unknown strategy 'magic'"]),
    (["--strategies", "ekf@madgwick"], ["--strategies", "needs the ekf filter"]),
    (["--trials", "99_nope"], ["--trials", "unknown trial '99_nope'", "01_synthetic_slow"]),
    (["--seeds", "0"], ["--seeds", "count must be >= 1"]),
    (["--rate", "fast"], ["--rate", "positive number of Hz or 'native'"]),
    (["--param", "rho=0"], ["--param", "Expected `rho` to be an integer >= 1"]),
    (["--param", "magic=1"], ["--param", "unknown grid parameter 'magic'"]),
])
def test_bad_options_give_clear_errors(data, tmp_path, args, words):
    res = run(eval_command, ["--data", data, "--out", tmp_path / "o", *args])
    assert res.exit_code == 2, res.output
    for w in words:
        assert w in res.output
    assert not (tmp_path / "o").exists()


def test_missing_data_folder_is_a_usage_error(tmp_path):
    res = run(eval_command, ["--data", tmp_path / "nothing", "--out", tmp_path / "o"])
    assert res.exit_code == 2 and "--trials" in res.output and "does not exist" in res.output


def test_eval_writes_tables_and_figures(data, tmp_path):
    out = tmp_path / "ev"
    res = run(eval_command, [*base(data, out), "--strategies", "hold,slerp,interp+gated", "--beta", "0.05"])
    assert res.exit_code == 0, res.output
    assert "post-gap RMSE (deg) per group" in res.output and "interp+gated" in res.output
    # The causal bound (true orientation re-seeded after each gap) is a reference row of every evaluation.
    assert "32 runs computed, 0 reused" in res.output and "bound:true-reseed" in res.output
    for name in ("cells.jsonl", "runs.csv", "runs.json", "trials.csv", "groups.csv", "groups.json", "curves.json",
                 "summary.md", "rmse_vs_loss_all_trials.png", "events_all_trials_ge_p_0_05_r_0_3.png"):
        assert (out / name).is_file(), name
    runs = list(csv.DictReader(open(out / "runs.csv")))
    assert len(runs) == 2 * 2 * 2 * 4
    assert {r["label"] for r in runs} == {"hold", "slerp", "interp+gated", "bound:true-reseed"}
    groups = json.loads((out / "groups.json").read_text())
    assert {g["group"] for g in groups["groups"]} == {"all_trials", "undisturbed", "rotation", "slow", "fast"}
    assert groups["meta"]["seeds"] == [0, 1] and groups["meta"]["rate"] == "native"
    assert all(g["filter_options"] == {"beta": 0.05} for g in groups["groups"])
    # Re-running the same command reuses every stored cell and gives the same files.
    again = run(eval_command, [*base(data, out), "--strategies", "hold,slerp,interp+gated", "--beta", "0.05"])
    assert "0 runs computed, 32 reused" in again.output
    assert list(csv.DictReader(open(out / "runs.csv")))[3]["total_rmse_deg"] == runs[3]["total_rmse_deg"]


def test_sweep_writes_ranking_and_heatmap_and_resumes(data, tmp_path):
    out = tmp_path / "sw"
    args = [*base(data, out), "--trials", "01", "--grid", "rho=1,2,4", "--grid", "tau=1,2", "--beta", "0.05"]
    res = run(sweep_command, args)
    assert res.exit_code == 0, res.output
    assert "sweep ranked by post_gap_rmse_deg" in res.output
    assert (out / "heatmap_slerp_rho_tau_ge_p_0_05_r_0_3.png").is_file()
    rows = list(csv.DictReader(open(out / "sweep.csv")))
    assert {r["grid_rho"] for r in rows if r["grid_rho"]} == {"1", "2", "4"}
    n = len((out / "cells.jsonl").read_text().splitlines())
    assert n == (6 + 2) * 2 * 2  # grid cells + the hold and bound:true-reseed baselines, × profiles × seeds
    lines = (out / "cells.jsonl").read_text().splitlines()
    (out / "cells.jsonl").write_text("\n".join(lines[:-5]) + "\n")
    again = run(sweep_command, args)
    assert f"5 runs computed, {n - 5} reused" in again.output


def test_sweep_rejects_bad_grids(data, tmp_path):
    for grid, words in (("rho=0,1", "Expected `rho` to be an integer >= 1"), ("beta=0.1", None), ("gyr_noise=0.1", "belongs to the ekf")):
        res = run(sweep_command, [*base(data, tmp_path / "x"), "--grid", grid, "--grid", "tau=1"])
        if words is None:
            assert res.exit_code == 0, res.output
            continue
        assert res.exit_code == 2 and "--grid" in res.output and words in res.output
    res = run(sweep_command, [*base(data, tmp_path / "y"), "--grid", "rho=1,2", "--heatmap", "rho,beta"])
    assert res.exit_code == 2 and "--heatmap" in res.output


def test_eval_offline_adds_the_smoother_and_its_bound_and_no_bounds_drops_them(data, tmp_path):
    out = tmp_path / "off"
    res = run(eval_command, [*base(data, out), "--trials", "01", "--strategies", "hold", "--offline", "--no-plots"])
    assert res.exit_code == 0, res.output
    labels = {r["label"] for r in csv.DictReader(open(out / "runs.csv"))}
    assert labels == {"hold", "offline", "bound:true-reseed", "bound:true-fill"}
    summary = (out / "summary.md").read_text()
    assert all("**" not in ln for ln in summary.splitlines() if ln.startswith("| bound:"))
    out2 = tmp_path / "nob"
    res = run(eval_command, [*base(data, out2), "--trials", "01", "--strategies", "hold", "--no-bounds", "--no-plots"])
    assert res.exit_code == 0, res.output
    assert {r["label"] for r in csv.DictReader(open(out2 / "runs.csv"))} == {"hold"}
