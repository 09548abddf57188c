"""docs/settings.md is generated from the settings dataclasses and must match them.

Fails when a filter or recovery setting is added, renamed or re-defaulted
without regenerating the table (``python -m wsnmocap.settings_doc``), and when
a field is declared without its meaning, unit and provenance.
"""

from __future__ import annotations

import dataclasses

import pytest

from wsnmocap import settings_doc
from wsnmocap.filters import EKFSettings, MadgwickSettings
from wsnmocap.hybrid import RecoverySettings
from wsnmocap.setting import documented, setting, setting_info


def test_docs_settings_md_is_generated_from_the_code():
    text = settings_doc.DOC_PATH.read_text(encoding="utf-8")
    assert text == settings_doc.render(), "docs/settings.md is out of date: run .venv/bin/python -m wsnmocap.settings_doc"


def test_every_setting_field_has_its_text_and_a_row():
    assert settings_doc.undocumented_fields() == []
    text = settings_doc.render()
    for heading, _, cls in settings_doc.SETTINGS_CLASSES:
        section = text.split(f"## {heading}\n", 1)[1].split("\n## ", 1)[0]
        rows = [line for line in section.splitlines() if line.startswith("| `")]
        assert [r.split("`")[1] for r in rows] == [f.name for f in dataclasses.fields(cls)], heading
        for f, row in zip(dataclasses.fields(cls), rows):
            info = setting_info(f)
            assert f"`{f.default!r}`" in row and info.chosen_by.split()[0] in row


def test_the_table_covers_the_filters_and_recovery():
    classes = {cls for _, _, cls in settings_doc.SETTINGS_CLASSES}
    from wsnmocap.filters import MahonySettings
    from wsnmocap.filters.vqf import BasicVQFSettings, VQFSettings

    assert classes == {MadgwickSettings, MahonySettings, EKFSettings, BasicVQFSettings, VQFSettings, RecoverySettings}
    # The recovery constants' provenance names the evaluation that chose them.
    rec = {f.name: setting_info(f).chosen_by for f in dataclasses.fields(RecoverySettings)}
    assert "tune_recovery.py" in rec["rho"] and "BROAD" in rec["gate_sigma"] and "cross-validation" in rec["window_tau"]


def test_a_field_without_text_is_reported_and_not_rendered(monkeypatch):
    @dataclasses.dataclass(frozen=True)
    class Loose:
        documented_one: float = setting(1.0, "s", "A documented value.", chosen_by="a test")
        bare: float = 2.0

    monkeypatch.setattr(settings_doc, "SETTINGS_CLASSES", (("Loose", "a test", Loose),))
    assert settings_doc.undocumented_fields() == ["Loose.bare"]
    with pytest.raises(ValueError, match="Loose.bare"):
        settings_doc.render()


def test_documented_puts_each_setting_into_the_docstring():
    doc = MadgwickSettings.__doc__
    assert doc.startswith("Settings of :class:`Madgwick`.")
    assert "\nbeta : float, rad/s\n" in doc and "Default 0.1 —" in " ".join(doc.split())
    assert "\nacc_noise : float\n" in EKFSettings.__doc__  # dimensionless: no unit after the type

    @documented
    @dataclasses.dataclass
    class Example:
        """An example."""

        period: float = setting(0.5, "s", "How long.", chosen_by="nobody")

    assert Example.__doc__ == "An example.\n\nperiod : float, s\n    How long. Default 0.5 — nobody.\n"
    assert Example().period == 0.5 and Example(2.0).period == 2.0


def test_setting_needs_its_text():
    with pytest.raises(ValueError, match="meaning"):
        setting(1.0, "s", "  ", chosen_by="x")
    with pytest.raises(ValueError, match="chosen_by"):
        setting(1.0, "s", "Meaning.", chosen_by="")


def test_check_mode_reports_a_stale_file(tmp_path, capsys):
    path = tmp_path / "settings.md"
    assert settings_doc.main([str(path), "--check"]) == 1
    assert settings_doc.main([str(path)]) == 0
    assert settings_doc.main([str(path), "--check"]) == 0
    path.write_text(path.read_text(encoding="utf-8").replace("`0.1`", "`0.2`", 1), encoding="utf-8")
    assert settings_doc.main([str(path), "--check"]) == 1
    assert "out of date" in capsys.readouterr().err
