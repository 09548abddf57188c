"""Command-line interface: help, version, demo, profile, and error messages naming bad values."""

import re

import pytest
from click.testing import CliRunner

from wsnmocap import __version__
from wsnmocap.cli import main


@pytest.fixture
def runner():
    return CliRunner()


@pytest.mark.parametrize("args", [[], ["demo"], ["profile"]])
def test_help_on_every_command(runner, args):
    res = runner.invoke(main, [*args, "--help"])
    assert res.exit_code == 0, res.output
    assert "Usage:" in res.output
    short = runner.invoke(main, [*args, "-h"])
    assert short.exit_code == 0 and short.output == res.output


def test_group_lists_subcommands_and_version(runner):
    res = runner.invoke(main, ["--help"])
    assert "demo" in res.output and "profile" in res.output
    ver = runner.invoke(main, ["--version"])
    assert ver.exit_code == 0 and __version__ in ver.output


def test_demo_quick_writes_the_report(runner, tmp_path):
    out = tmp_path / "demo"
    res = runner.invoke(main, ["demo", "--quick", "--out", str(out), "--seed", "2"])
    assert res.exit_code == 0, res.output
    assert (out / "report.md").is_file() and (out / "table.csv").is_file() and (out / "results.json").is_file()
    assert sorted(p.name for p in (out / "figures").glob("*.png")) == [
        "elbow_error_all.png", "elbow_hold.png", "elbow_no-loss.png", "elbow_single-frame.png", "elbow_slerp.png",
    ]
    for method in ("single-frame", "hold", "slerp", "no-loss"):
        assert re.search(rf"^\s*{re.escape(method)}\s+\d", res.output, re.M), res.output
    # The output folder is named at the end.
    assert str(out.resolve()) in res.output.strip().splitlines()[-1]


def test_demo_full_with_chosen_strategies_and_loss(runner, tmp_path):
    out = tmp_path / "d2"
    res = runner.invoke(main, ["demo", "--out", str(out), "--loss", "burst:at=60;200,packets=2",
                               "--strategies", "hold, interp+slerp,ekf"])
    assert res.exit_code == 0, res.output
    assert "interp+slerp" in res.output and "Section II" in res.output
    assert (out / "figures" / "elbow_interp_plus_slerp.png").is_file()
    assert (out / "figures" / "section2_linear_pitch.png").is_file()
    assert "burst:at=60;200,packets=2" in (out / "report.md").read_text(encoding="utf-8")


@pytest.mark.parametrize("bad", ["wobble:3", "bernoulli:1.5", "burst:at=80"])
def test_bad_loss_is_named(runner, tmp_path, bad):
    res = runner.invoke(main, ["demo", "--quick", "--out", str(tmp_path / "x"), "--loss", bad])
    assert res.exit_code != 0
    assert "--loss" in res.output and bad in res.output
    assert not (tmp_path / "x").exists()


@pytest.mark.parametrize("bad, named", [("hold,slurp", "slurp"), ("slerp+slerp-output", "slerp+slerp-output"),
                                        ("ekf+adaptive-gain", "ekf+adaptive-gain"), (",", ",")])
def test_bad_strategies_are_named(runner, tmp_path, bad, named):
    res = runner.invoke(main, ["demo", "--out", str(tmp_path / "x"), "--strategies", bad])
    assert res.exit_code != 0
    assert "--strategies" in res.output and named in res.output


def test_profile_burst_counts(runner):
    res = runner.invoke(main, ["profile", "burst:at=80,packets=4", "--packets", "100"])
    assert res.exit_code == 0, res.output
    assert "burst:at=80,packets=4" in res.output
    assert "loss rate 4.0000% (4 packets lost), 1 bursts" in res.output
    assert re.search(r"^\s*4\s+1\s+100\.0%\s+4\b", res.output, re.M), res.output


def test_profile_random_model_is_seeded(runner):
    a = runner.invoke(main, ["profile", "ge:p=0.028,r=0.25", "--packets", "3000", "--seed", "5"])
    b = runner.invoke(main, ["profile", "ge:p=0.028,r=0.25", "--packets", "3000", "--seed", "5"])
    c = runner.invoke(main, ["profile", "ge:p=0.028,r=0.25", "--packets", "3000", "--seed", "6"])
    assert a.exit_code == 0 and a.output == b.output and a.output != c.output
    assert "burst-length histogram" in a.output
    rate = float(re.search(r"loss rate ([\d.]+)%", a.output).group(1))
    assert 3.0 < rate < 20.0  # stationary rate p/(p+r) ≈ 10 %


def test_profile_no_loss_and_bad_profile(runner):
    res = runner.invoke(main, ["profile", "none", "--packets", "50"])
    assert res.exit_code == 0 and "0 bursts" in res.output and "histogram" not in res.output
    bad = runner.invoke(main, ["profile", "ge:p=2"])
    assert bad.exit_code != 0 and "ge:p=2" in bad.output
    neg = runner.invoke(main, ["profile", "none", "--packets", "0"])
    assert neg.exit_code != 0 and "--packets" in neg.output
