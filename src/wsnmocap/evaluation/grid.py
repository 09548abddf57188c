"""Parameter grids for sweeps: ``--grid rho=1,2,4,8 --grid tau=1,2``.

A grid axis names a recovery setting (any field of
:class:`wsnmocap.hybrid.RecoverySettings`: ``rho``, ``tau``, ``gain_boost``,
``gain_decay``, ``gap_rate``, ``gap_output``, ...) or a filter setting
(``beta`` for Madgwick; ``kp``, ``ki`` for Mahony; ``gyr_noise``,
``acc_noise``, ``mag_noise``, ``initial_std`` for the EKF). Values are a
comma-separated list, or ``start:stop:step`` for an inclusive arithmetic
range (``beta=0.05:0.3:0.05``). The grid is the Cartesian product of its axes.

With ``--packet-format v2`` the history layout is sweepable too:
``history_spans`` (packets per entry joined by ``/``, e.g.
``history_spans=1/1/2/2/4,1/1/1/1/1/1``; the entry count K is their number)
and ``history_exp_bits`` (per-entry exponent bits, ``history_exp_bits=1,2``);
a layout whose 76-bit word leaves fewer than 2 bits per component is an
error naming both (the word's last bit is always the node's prediction flag).
"""

from __future__ import annotations

import dataclasses
import itertools
import math

from .methods import FILTER_PARAMS, HISTORY_PARAMS, SETTINGS_PARAMS, Method, parse_spans, point_text

__all__ = ["GRID_PARAMS", "parse_axis", "expand", "apply_point", "grid_methods"]

#: Every parameter a grid axis may name.
GRID_PARAMS = tuple(SETTINGS_PARAMS) + tuple(FILTER_PARAMS) + tuple(HISTORY_PARAMS)

_BOOL = {"true": True, "1": True, "yes": True, "on": True, "false": False, "0": False, "no": False, "off": False}


def _convert(name: str, text: str, typ: type):
    t = text.strip()
    if typ is tuple:
        try:
            return "/".join(map(str, parse_spans(t)))
        except ValueError as exc:
            raise ValueError(f"grid {exc}") from None
    if typ is bool:
        if t.lower() not in _BOOL:
            raise ValueError(f"grid {name}: {t!r} is not true/false")
        return _BOOL[t.lower()]
    if typ is int:
        try:
            return int(t)
        except ValueError:
            raise ValueError(f"grid {name}: {t!r} is not an integer") from None
    if typ is float:
        try:
            v = float(t)
        except ValueError:
            raise ValueError(f"grid {name}: {t!r} is not a number") from None
        if not math.isfinite(v):
            raise ValueError(f"grid {name}: {t!r} is not finite")
        return v
    return t


def _range(name: str, text: str, typ: type) -> list:
    parts = text.split(":")
    if len(parts) != 3:
        raise ValueError(f"grid {name}: a range is start:stop:step, got {text!r}")
    a, b, s = (_convert(name, p, float if typ is float else int) for p in parts)
    if s <= 0 or b < a:
        raise ValueError(f"grid {name}: range {text!r} needs step > 0 and stop >= start")
    n = int(math.floor((b - a) / s + 1e-9)) + 1
    if n > 10000:
        raise ValueError(f"grid {name}: range {text!r} has {n} values; at most 10000")
    vals = [a + i * s for i in range(n)]
    return [round(v, 12) for v in vals] if typ is float else [int(v) for v in vals]


def parse_axis(text: str) -> tuple[str, list]:
    """``"name=v1,v2,..."`` or ``"name=start:stop:step"`` -> ``(name, values)``; ValueError naming the problem."""
    if not isinstance(text, str) or "=" not in text:
        raise ValueError(f"grid axis must look like name=v1,v2,... (e.g. rho=1,2,4), got {text!r}")
    name, _, body = text.partition("=")
    name = name.strip().lower().replace("-", "_")
    if name not in GRID_PARAMS:
        raise ValueError(f"unknown grid parameter {name!r}; choose from {', '.join(GRID_PARAMS)}")
    typ = SETTINGS_PARAMS.get(name) or HISTORY_PARAMS.get(name) or FILTER_PARAMS[name][1]
    body = body.strip()
    if not body:
        raise ValueError(f"grid {name}: no values")
    if ":" in body and typ in (int, float):
        values = _range(name, body, typ)
    else:
        values = [_convert(name, v, typ) for v in body.split(",") if v.strip()]
    if not values:
        raise ValueError(f"grid {name}: no values")
    return name, list(dict.fromkeys(values))


def expand(axes) -> list[dict]:
    """Cartesian product of ``axes`` (``[(name, values), ...]`` or ``{name: values}``) as dicts, first axis slowest."""
    items = list(axes.items()) if isinstance(axes, dict) else list(axes)
    names = [n for n, _ in items]
    if len(set(names)) != len(names):
        raise ValueError(f"grid parameter given twice: {', '.join(n for n in names if names.count(n) > 1)}")
    if not items:
        return [{}]
    return [dict(zip(names, combo)) for combo in itertools.product(*(v for _, v in items))]


def apply_point(method: Method, point: dict) -> Method:
    """``method`` with the grid point's settings and filter parameters set (label shows the point).

    Raises ``ValueError`` if a filter parameter does not belong to the
    method's filter, or a value is invalid (e.g. ``rho=0``).
    """
    settings_kw = {k: v for k, v in point.items() if k in SETTINGS_PARAMS}
    history_kw = {k: v for k, v in point.items() if k in HISTORY_PARAMS}
    filter_kw = {k: v for k, v in point.items() if k in FILTER_PARAMS}
    for k in filter_kw:
        if FILTER_PARAMS[k][0] != method.filter:
            raise ValueError(
                f"grid parameter {k!r} belongs to the {FILTER_PARAMS[k][0]} filter, but {method.label!r} "
                f"runs on {method.filter}"
            )
    try:
        settings = dataclasses.replace(method.settings, **settings_kw)
    except ValueError as exc:
        raise ValueError(f"grid point {point}: {exc}") from None
    opts = dict(method.filter_options)
    opts.update({k: float(v) for k, v in filter_kw.items()})
    label = f"{method.label} {point_text(point)}" if point else method.label
    try:
        return method.replace(settings=settings, filter_options=tuple(sorted(opts.items())),
                              point=tuple(point.items()), label=label, **history_kw)
    except ValueError as exc:
        raise ValueError(f"grid point {point}: {exc}") from None


def grid_methods(methods, axes) -> list[Method]:
    """Every method at every grid point (method-major order)."""
    points = expand(axes)
    return [apply_point(m, p) for m in methods for p in points]
