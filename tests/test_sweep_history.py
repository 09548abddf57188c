"""``sweep --packet-format v2`` over the history layout: ``--grid history_spans=... --grid history_exp_bits=...``."""

from __future__ import annotations

import csv
import json

import pytest
from click.testing import CliRunner

from wsnmocap.cli.evaluate import sweep_command
from wsnmocap.evaluation import grid_methods, parse_axis, parse_methods, run_evaluation
from wsnmocap.evaluation.runner import plan_cells
from wsnmocap.evaluation.synthetic import constant_rotation_trial, write_broad_file
from wsnmocap.node import DEFAULT_EXP_BITS, DEFAULT_SPANS

PROFILE = "ge:p=0.1,r=0.2"


def test_axes_parse_to_layouts_and_bad_layouts_are_named():
    assert parse_axis("history_spans=1/1/2/2/4, 1/1/1") == ("history_spans", ["1/1/2/2/4", "1/1/1"])
    assert parse_axis("history-exp-bits=0:2:1") == ("history_exp_bits", [0, 1, 2])
    m = grid_methods(parse_methods("bridge+fill"), [("history_spans", ["2/2"]), ("history_exp_bits", [1])])[0]
    assert m.history_layout() == ((2, 2), 1) and m.to_dict()["history"] == {"spans": [2, 2], "exp_bits": 1}
    assert "history_spans=2/2 history_exp_bits=1" in m.label
    # The default layout adds nothing to a method's description: stored cell keys stay valid.
    plain = parse_methods("bridge+fill")[0]
    assert "history" not in plain.to_dict() and plain.history_layout() == (tuple(DEFAULT_SPANS), DEFAULT_EXP_BITS)
    with pytest.raises(ValueError, match="history_spans"):
        parse_axis("history_spans=1/0/2")
    with pytest.raises(ValueError, match="history_spans=1/1/1/1/1/1/1/1/1/1 history_exp_bits=3"):
        grid_methods(parse_methods("bridge"), [("history_spans", ["1/1/1/1/1/1/1/1/1/1"]), ("history_exp_bits", [3])])
    # Every layout the word holds leaves its last bit for the prediction flag: a shared exponent is valid.
    assert grid_methods(parse_methods("bridge"), [("history_exp_bits", [0])])[0].history_layout() == (tuple(DEFAULT_SPANS), 0)
    with pytest.raises(ValueError, match="packet_format 'v2'"):
        plan_cells([constant_rotation_trial(n=300)], grid_methods(parse_methods("hold"), [("history_exp_bits", [1])]),
                   ["none"], [0])


def test_the_layout_reaches_the_wire_path():
    trial = constant_rotation_trial(n=3000, rate=200.0, omega=1.5)
    methods = grid_methods(parse_methods("bridge+fill"), [("history_spans", ["1/1/2/2/4", "1"])])
    res = run_evaluation([trial], methods, [PROFILE], [0, 1], rate=50.0, packet_format="v2")
    by = {}
    for r in res.records:
        c = by.setdefault(r["point"]["history_spans"], {"gaps": 0, "ends_lost": 0, "beyond_history": 0})
        for k in c:
            c[k] += r["bridge"][k]
    # Same losses, same gaps; a one-packet history leaves the ends of longer bursts unknown.
    assert by["1"]["gaps"] == by["1/1/2/2/4"]["gaps"] > 10
    assert by["1"]["ends_lost"] > by["1/1/2/2/4"]["ends_lost"] >= 0
    assert by["1"]["beyond_history"] > by["1/1/2/2/4"]["beyond_history"]


def test_sweep_cli_varies_the_history(tmp_path):
    data = tmp_path / "broad"
    data.mkdir()
    write_broad_file(constant_rotation_trial(n=1200, omega=1.0, name="01_synthetic"), data)
    out = tmp_path / "sw"
    args = ["--data", data, "--rate", "native", "--seeds", "1", "--jobs", "1", "--out", out, "--profiles", PROFILE,
            "--packet-format", "v2", "--strategies", "bridge+fill", "--baselines", "hold", "--metric", "total_rmse_deg",
            "--grid", "history_spans=1/1/2/2/4,1/1", "--grid", "history_exp_bits=1,2", "--no-plots"]
    res = CliRunner().invoke(sweep_command, [str(a) for a in args], catch_exceptions=False)
    assert res.exit_code == 0, res.output
    rows = list(csv.DictReader(open(out / "sweep.csv")))
    assert {(r["grid_history_spans"], r["grid_history_exp_bits"]) for r in rows if r["grid_history_spans"]} == {
        ("1/1/2/2/4", "1"), ("1/1/2/2/4", "2"), ("1/1", "1"), ("1/1", "2")}
    cells = [json.loads(line) for line in (out / "cells.jsonl").read_text().splitlines()]
    assert len(cells) == 4 + 1 and len({c["key"] for c in cells}) == 5
