"""`wsnmocap warmup`: the body it compiles for is the one named, and a bad body file is refused naming --body.

What the warm-up itself compiles is tests/test_warmup.py's subject; this covers the command around it.
"""

from __future__ import annotations

from click.testing import CliRunner

import wsnmocap.streaming.warmup as warmup_module
from wsnmocap.cli import main

BODY = """
[[nodes]]
id = 7
segment = "humerus"

[[nodes]]
id = 9
segment = "forearm"

[[nodes]]
id = 11
segment = "hand"
"""


def _spy(monkeypatch) -> list:
    seen = []

    def fake_warm_up(body):
        seen.append(body)
        return 1.3

    monkeypatch.setattr(warmup_module, "warm_up", fake_warm_up)
    return seen


def test_warmup_compiles_for_the_body_file_it_is_given(tmp_path, monkeypatch):
    seen = _spy(monkeypatch)
    f = tmp_path / "b.toml"
    f.write_text(BODY)
    r = CliRunner().invoke(main, ["warmup", "--body", str(f)])
    assert r.exit_code == 0, r.output
    assert [n.node_id for n in seen[0].nodes] == [7, 9, 11]
    assert r.output.strip() == "receive path of 3 node(s) compiled or loaded from numba's cache in 1.3 s"


def test_warmup_without_a_body_compiles_for_the_built_in_arm(monkeypatch):
    from wsnmocap.streaming import arm_body

    seen = _spy(monkeypatch)
    r = CliRunner().invoke(main, ["warmup"])
    assert r.exit_code == 0, r.output
    assert seen == [arm_body()]


def test_warmup_refuses_a_bad_body_file_naming_the_option_and_key(tmp_path, monkeypatch):
    seen = _spy(monkeypatch)
    f = tmp_path / "b.toml"
    f.write_text("rate = 0.0\n" + BODY)
    r = CliRunner().invoke(main, ["warmup", "--body", str(f)])
    assert r.exit_code == 2
    assert "--body" in r.output and "rate" in r.output
    assert seen == []
