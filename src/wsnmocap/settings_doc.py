"""The settings table (``docs/settings.md``), generated from the settings dataclasses.

Every filter setting (:class:`~wsnmocap.filters.MadgwickSettings`,
:class:`~wsnmocap.filters.MahonySettings`, :class:`~wsnmocap.filters.EKFSettings`,
the VQF settings of :mod:`wsnmocap.filters.vqf`) and every
:class:`~wsnmocap.hybrid.RecoverySettings` field has one row: meaning, unit,
default and the evaluation or source that chose the default. The text lives
next to each field (:func:`wsnmocap.setting.setting`); this module only lays
it out, so the table cannot drift from the code (tests/test_settings_doc.py
fails when docs/settings.md is out of date or a field has no text).

Regenerate::

    .venv/bin/python -m wsnmocap.settings_doc            # writes docs/settings.md
    .venv/bin/python -m wsnmocap.settings_doc --check    # exit 1 if it is out of date
"""

from __future__ import annotations

import argparse
import dataclasses
import re
import sys
from pathlib import Path

from .filters.ekf import EKFSettings
from .filters.madgwick import MadgwickSettings
from .filters.mahony import MahonySettings
from .filters.vqf import BasicVQFSettings, VQFSettings
from .hybrid.strategy import RecoverySettings
from .setting import setting_info

__all__ = ["SETTINGS_CLASSES", "undocumented_fields", "render", "main"]

#: (heading, how to set it, settings class), in the order of the document.
SETTINGS_CLASSES = (
    ("Madgwick", '`make_filter("madgwick", beta=...)`, `--beta`', MadgwickSettings),
    ("Mahony", '`make_filter("mahony", kp=..., ki=...)`, `--kp`, `--ki`', MahonySettings),
    ("EKF", '`make_filter("ekf", gyr_noise=...)`, `--gyr-noise`, `--acc-noise`, `--mag-noise`', EKFSettings),
    ("Basic VQF", '`make_filter("basicvqf", tau_acc=...)` (extra `vqf`)', BasicVQFSettings),
    ("VQF", '`make_filter("vqf", tau_acc=..., rest_th_gyr=...)` (extra `vqf`); VQF\'s own units', VQFSettings),
    ("Recovery (`RecoverySettings`)", "`LossTolerantEstimator(settings=RecoverySettings(...))`, "
     "body files' `[estimator.recovery]`, `wsnmocap eval --param NAME=VALUE`", RecoverySettings),
)

DOC_PATH = Path(__file__).resolve().parents[2] / "docs" / "settings.md"

_HEADER = """# Settings

Every setting of the fusion filters and of the loss recovery, with its meaning,
unit, default and what chose the default. Generated from the code by
`.venv/bin/python -m wsnmocap.settings_doc` (the text sits next to each field,
`wsnmocap.setting.setting`); `tests/test_settings_doc.py` fails when this file is
out of date. Do not edit it by hand.

Units: SI unless a row says otherwise (VQF keeps its own °/s and °); an empty
unit is dimensionless or a switch.
"""


def undocumented_fields() -> list[str]:
    """``Class.field`` of every field of :data:`SETTINGS_CLASSES` declared without its text."""
    return [f"{cls.__name__}.{f.name}" for _, _, cls in SETTINGS_CLASSES
            for f in dataclasses.fields(cls) if setting_info(f) is None]


def _markdown(text: str) -> str:
    """reST roles and literals of the docstrings as Markdown code spans, on one line."""
    text = re.sub(r":(?:class|func|mod|data|meth):`~(?:[\w.]+\.)?(\w+)`", r"`\1`", str(text))
    text = re.sub(r":(?:class|func|mod|data|meth):`([\w.]+)`", r"`\1`", text)
    return " ".join(text.replace("``", "`").split())


def _cell(text: str) -> str:
    return _markdown(text).replace("|", "\\|")


def _intro(cls) -> str:
    """The class docstring before its generated field section."""
    doc = cls.__doc__ or ""
    first = dataclasses.fields(cls)[0].name
    cut = doc.find(f"\n\n{first} : ")
    return doc[:cut] if cut >= 0 else doc


def _table(cls) -> list[str]:
    lines = ["| setting | meaning | unit | default | default chosen by |", "|:---|:---|:---|---:|:---|"]
    for f in dataclasses.fields(cls):
        info = setting_info(f)
        if info is None:
            raise ValueError(f"{cls.__name__}.{f.name} has no setting text: declare it with wsnmocap.setting.setting")
        cells = (f"`{f.name}`", info.meaning, info.unit, f"`{f.default!r}`", info.chosen_by)
        lines.append("| " + " | ".join(_cell(c) for c in cells) + " |")
    return lines


def render() -> str:
    """The whole of ``docs/settings.md``."""
    out = [_HEADER]
    for heading, how, cls in SETTINGS_CLASSES:
        out += [f"## {heading}", "", f"Set with {how}.", ""]
        out += [_markdown(par) + "\n" for par in _intro(cls).strip().split("\n\n")]
        out += _table(cls) + [""]
    return "\n".join(out)


def main(argv=None) -> int:
    """Write docs/settings.md (or ``--check`` it); returns the exit status."""
    parser = argparse.ArgumentParser(prog="python -m wsnmocap.settings_doc", description=__doc__.split("\n\n")[0])
    parser.add_argument("path", nargs="?", type=Path, default=DOC_PATH, help="output file (default: docs/settings.md)")
    parser.add_argument("--check", action="store_true", help="only compare; exit 1 if the file differs")
    args = parser.parse_args(argv)
    text = render()
    if args.check:
        current = args.path.read_text(encoding="utf-8") if args.path.is_file() else None
        if current != text:
            print(f"{args.path} is out of date: run python -m wsnmocap.settings_doc", file=sys.stderr)
            return 1
        return 0
    args.path.write_text(text, encoding="utf-8")
    print(f"wrote {args.path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
