"""Documented settings: dataclass fields that carry their meaning, unit and provenance.

A settings dataclass declares each field with :func:`setting` and is decorated
with :func:`documented`::

    @documented
    @dataclass(frozen=True)
    class MadgwickSettings:
        \"\"\"Settings of :class:`Madgwick`.\"\"\"

        beta: float = setting(0.1, "rad/s", "Gradient-descent step ...", chosen_by="...")

:func:`setting` is :func:`dataclasses.field` with the text in its metadata;
:func:`documented` appends a numpy-style section (``name : unit`` then the
meaning, the default and who chose it) to the class docstring, so ``help()``
and the generated settings table (``docs/settings.md``, written by
:mod:`wsnmocap.settings_doc`) read the same words from one place.

Plain standard library; below every other module.
"""

from __future__ import annotations

import dataclasses
import inspect
import textwrap
from dataclasses import dataclass

__all__ = ["SettingInfo", "setting", "setting_info", "documented"]

_KEY = "wsnmocap.setting"


@dataclass(frozen=True)
class SettingInfo:
    """What one setting means: ``unit`` (``"rad/s"``, ``"s"``, ``""`` for dimensionless),
    ``meaning`` (one or two sentences) and ``chosen_by`` (the evaluation or source of its default)."""

    unit: str
    meaning: str
    chosen_by: str


def setting(default, unit: str, meaning: str, *, chosen_by: str):
    """A dataclass field with ``default`` and its documentation (see the module docstring)."""
    for name, text in (("unit", unit), ("meaning", meaning), ("chosen_by", chosen_by)):
        if not isinstance(text, str) or (name != "unit" and not text.strip()):
            raise ValueError(f"setting {name} must be a non-empty string, got {text!r}")
    return dataclasses.field(default=default, metadata={_KEY: SettingInfo(unit, meaning, chosen_by)})


def setting_info(f: dataclasses.Field) -> SettingInfo | None:
    """The :class:`SettingInfo` of a dataclass field declared with :func:`setting`, or None."""
    return f.metadata.get(_KEY)


def _section(cls) -> str:
    lines = []
    for f in dataclasses.fields(cls):
        info = setting_info(f)
        if info is None:
            continue
        kind = f.type if isinstance(f.type, str) else getattr(f.type, "__name__", str(f.type))
        lines.append(f"{f.name} : {kind}" + (f", {info.unit}" if info.unit else ""))
        body = f"{info.meaning} Default {f.default!r} — {info.chosen_by}."
        lines += textwrap.wrap(body, 76, initial_indent="    ", subsequent_indent="    ", break_on_hyphens=False)
    return "\n".join(lines)


def documented(cls):
    """Class decorator: append the section of every :func:`setting` field to ``cls.__doc__``."""
    doc = inspect.cleandoc(cls.__doc__ or "")
    cls.__doc__ = f"{doc}\n\n{_section(cls)}\n"
    return cls
