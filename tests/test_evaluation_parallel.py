"""Sweeps: grids, identical results serially / on local processes / on a Dask cluster, resuming."""

import json

import pytest

from wsnmocap.evaluation import (
    CELLS_FILE,
    grid_methods,
    parse_axis,
    parse_methods,
    run_evaluation,
)
from wsnmocap.evaluation.grid import apply_point, expand
from wsnmocap.evaluation.synthetic import constant_rotation_trial

GE = "ge:p=0.05,r=0.3"


@pytest.fixture(scope="module")
def trials():
    # Two small in-memory trials: they travel to the workers pickled inside the tasks.
    return [constant_rotation_trial(n=900, omega=0.8, name="synthetic_a"),
            constant_rotation_trial(n=900, omega=-0.4, tilt_deg=40.0, name="synthetic_b", groups=("all_trials", "fast"))]


@pytest.fixture(scope="module")
def methods():
    base = parse_methods("hold", filter_options={"madgwick": {"beta": 0.05}})
    swept = grid_methods(parse_methods("slerp", filter_options={"madgwick": {"beta": 0.05}}),
                         [parse_axis("rho=1,2"), parse_axis("tau=1,2")])
    return base + swept


def _numbers(result):
    # Everything but the compute time: where a cell ran must not change it.
    return [{k: v for k, v in r.items() if k != "elapsed_s"} for r in result.records]


@pytest.fixture(scope="module")
def serial(trials, methods):
    return run_evaluation(trials, methods, ["none", GE], [0, 1], rate="native")


def test_grid_axes_and_points():
    assert parse_axis("rho=1,2,4") == ("rho", [1, 2, 4])
    assert parse_axis("beta=0.05:0.2:0.05") == ("beta", [0.05, 0.1, 0.15, 0.2])
    assert parse_axis("gap_output=hold,predict") == ("gap_output", ["hold", "predict"])
    assert parse_axis("gate-acc=1,2")[0] == "gate_acc"
    assert expand([("rho", [1, 2]), ("tau", [1, 2, 3])])[:3] == [{"rho": 1, "tau": 1}, {"rho": 1, "tau": 2},
                                                                  {"rho": 1, "tau": 3}]
    for bad, msg in [("rho", "name=v1"), ("magic=1", "unknown grid parameter 'magic'"), ("rho=1.5", "not an integer"),
                     ("beta=x", "not a number"), ("rho=", "no values"), ("beta=1:0:0.1", "step > 0"),
                     ("interp_accmag=maybe", "true/false")]:
        with pytest.raises(ValueError, match=msg):
            parse_axis(bad)
    with pytest.raises(ValueError, match="given twice"):
        expand([("rho", [1]), ("rho", [2])])
    (m,) = parse_methods("slerp")
    assert apply_point(m, {"rho": 8, "beta": 0.3}).label == "slerp rho=8 beta=0.3"
    with pytest.raises(ValueError, match="Expected `rho` to be an integer >= 1"):
        apply_point(m, {"rho": 0})
    with pytest.raises(ValueError, match="belongs to the ekf filter"):
        apply_point(m, {"gyr_noise": 0.1})


def test_sweep_rows_follow_the_grid(serial, methods):
    labels = [r["label"] for r in serial.group_rows if r["profile"] == GE and r["group"] == "all_trials"]
    assert labels == ["hold", "slerp rho=1 tau=1", "slerp rho=1 tau=2", "slerp rho=2 tau=1", "slerp rho=2 tau=2"]
    post = {r["label"]: r["post_gap_rmse_deg"] for r in serial.group_rows if r["profile"] == GE and r["group"] == "all_trials"}
    # μ depends on ρτ only: the two cells with ρτ = 2 agree, and every slerp cell beats hold.
    assert post["slerp rho=1 tau=2"] == pytest.approx(post["slerp rho=2 tau=1"], rel=1e-9)
    assert post["slerp rho=1 tau=1"] != pytest.approx(post["slerp rho=2 tau=2"], rel=1e-6)
    assert max(v for k, v in post.items() if k != "hold") < post["hold"]
    assert {r["group"] for r in serial.group_rows} == {"all_trials", "undisturbed", "rotation", "slow", "fast"}


def test_local_processes_give_the_serial_numbers(serial, trials, methods):
    par = run_evaluation(trials, methods, ["none", GE], [0, 1], rate="native", jobs=2)
    assert par.report.backend == "processes" and par.report.computed == len(serial.records)
    assert _numbers(par) == _numbers(serial)


@pytest.mark.parametrize("processes", [False, True])
def test_dask_cluster_gives_the_serial_numbers(serial, trials, methods, processes):
    distributed = pytest.importorskip("dask.distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=processes, host="127.0.0.1",
                                  protocol="tcp", dashboard_address=None) as cluster:
        address = cluster.scheduler_address
        assert address.startswith("tcp://127.0.0.1:")
        res = run_evaluation(trials, methods, ["none", GE], [0, 1], rate="native", scheduler=address)
    assert res.report.backend == "dask" and res.report.workers == 2
    assert _numbers(res) == _numbers(serial)


def test_resume_skips_finished_cells(tmp_path, serial, trials, methods):
    out = tmp_path / "sweep"
    first = run_evaluation(trials, methods, ["none", GE], [0, 1], rate="native", out=out)
    n = len(first.records)
    assert (first.report.computed, first.report.reused) == (n, 0)
    cells = out / CELLS_FILE
    lines = cells.read_text().splitlines()
    assert len(lines) == n and all(json.loads(x)["key"] for x in lines)
    # Lose three finished cells and cut the last line short, as an interruption mid-write would.
    kept = lines[:5] + lines[8:]
    cells.write_text("\n".join(kept[:-1]) + "\n" + kept[-1][: len(kept[-1]) // 2])
    again = run_evaluation(trials, methods, ["none", GE], [0, 1], rate="native", out=out)
    assert (again.report.computed, again.report.reused) == (4, n - 4)
    assert _numbers(again) == _numbers(serial)
    third = run_evaluation(trials, methods, ["none", GE], [0, 1], rate="native", out=out)
    assert (third.report.computed, third.report.reused) == (0, n)
    # A new grid point computes only its own cells; --fresh (resume=False) recomputes all.
    more = methods + grid_methods(parse_methods("slerp", filter_options={"madgwick": {"beta": 0.05}}),
                                  [parse_axis("rho=8"), parse_axis("tau=1")])
    grown = run_evaluation(trials, more, ["none", GE], [0, 1], rate="native", out=out)
    assert grown.report.computed == 2 * 2 * 2
    fresh = run_evaluation(trials, methods, ["none", GE], [0, 1], rate="native", out=out, resume=False)
    assert fresh.report.computed == n and len((out / CELLS_FILE).read_text().splitlines()) == n
