"""Body configuration <-> the tables of its TOML file: :func:`body_from_dict` and :func:`body_to_dict`.

:func:`parse_body` and :func:`load_body` read TOML text or a file
(:mod:`tomllib`) and hand the tables to :func:`body_from_dict`; every error is
a :class:`~.config.BodyConfigError` naming the file and the key.
:func:`body_to_dict` writes a :class:`~.config.BodyConfig` back as tables
(recordings keep it in their metadata); ``body_from_dict(body_to_dict(b))``
rebuilds ``b``.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import fields
from pathlib import Path

from ...calibration import bodyfile
from ...hybrid import RecoverySettings
from ...joints import Joint
from ...node import DEFAULT_SPANS
from ...node.history import format_layout, history_entries
from ...node.ranges import FullScale
from ..wire import SensorConfig
from .config import BodyConfig, BodyConfigError, EstimatorConfig, NodeConfig, ReceiverSettings, _is_number

__all__ = ["body_from_dict", "body_to_dict", "parse_body", "load_body", "sensor_table"]

_DPS = math.pi / 180.0
_G = 9.80665
_GAUSS = 100.0  # µT

# -- reading tables ------------------------------------------------------------------
_TOP_KEYS = {"name", "rate", "samples_per_packet", "estimator", "sensors", "receiver", "nodes", "joints", "wire", *bodyfile.TABLES}
_EST_KEYS = {"filter", "filter_options", "strategy", "single_frame", "recovery"}
_NODE_KEYS = {"id", "segment", "sensors", "estimator", "source", "full_scale"}
_WIRE_KEYS = {"format", "history"}
_JOINT_KEYS = {"name", "parent", "child"}
# quantity -> (SI key, datasheet-unit key, factor datasheet -> SI, per-axis allowed)
_SENSOR_KEYS = {
    "gyr_lsb": ("gyr_lsb", "gyr_lsb_mdps", 1e-3 * _DPS, True),
    "gyr_full_scale": ("gyr_full_scale", "gyr_full_scale_dps", _DPS, False),
    "acc_lsb": ("acc_lsb", "acc_lsb_mg", 1e-3 * _G, True),
    "acc_full_scale": ("acc_full_scale", "acc_full_scale_g", _G, False),
    "mag_lsb": ("mag_lsb", "mag_gain_lsb_per_gauss", None, True),  # gain: µT per count = 100 / gain
    "mag_full_scale": ("mag_full_scale", "mag_full_scale_gauss", _GAUSS, False),
}


def _err(where: str, msg: str) -> BodyConfigError:
    return BodyConfigError(f"{where}: {msg}")


def _is_about(msg: str, name: str) -> bool:
    """Whether a check's message is about field ``name``: "name must ..." or arrays.check_*'s "Expected `name` ..."."""
    return msg.startswith((name + " ", name + ":", f"Expected `{name}` "))


def _field_err(where: str, exc: Exception, names) -> BodyConfigError:
    """An error from a dataclass check, pointed at the field its message is about."""
    msg = str(exc)
    for name in sorted(names, key=len, reverse=True):
        if _is_about(msg, name):
            return _err(f"{where}.{name}", msg)
    return _err(where, msg)


def _table(v, where: str) -> dict:
    if not isinstance(v, dict):
        raise _err(where, f"must be a table, got {type(v).__name__} {v!r}")
    return v


def _check_keys(d: dict, allowed: set, where: str) -> None:
    for k in d:
        if k not in allowed:
            key = f"{where} {k}" if where.endswith(":") else f"{where}.{k}"
            raise BodyConfigError(f"{key}: unknown key; expected one of {', '.join(sorted(allowed))}")


def _positive_values(v, where: str, per_axis: bool) -> float | tuple:
    vals = v if isinstance(v, list) else [v]
    if isinstance(v, list) and (not per_axis or len(v) != 3):
        raise _err(where, f"must be one number{' or a list of three (x, y, z)' if per_axis else ''}, got {v!r}")
    for x in vals:
        if not _is_number(x) or not (math.isfinite(x) and x > 0):
            raise _err(where, f"must be positive finite number(s), got {v!r}")
    return tuple(float(x) for x in vals) if isinstance(v, list) else float(v)


def _sensor_quantities(d: dict, where: str) -> dict:
    """SI values of the quantities a [sensors] table names."""
    d = _table(d, where)
    allowed = {k for q in _SENSOR_KEYS.values() for k in q[:2]}
    _check_keys(d, allowed, where)
    out = {}
    for q, (si, alt, factor, per_axis) in _SENSOR_KEYS.items():
        if si in d and alt in d:
            raise _err(f"{where}.{alt}", f"give either {si} (SI) or {alt}, not both")
        if si in d:
            out[q] = _positive_values(d[si], f"{where}.{si}", per_axis)
        elif alt in d:
            v = _positive_values(d[alt], f"{where}.{alt}", per_axis)
            if factor is None:
                out[q] = tuple(_GAUSS / x for x in v) if isinstance(v, tuple) else _GAUSS / v
            else:
                out[q] = tuple(x * factor for x in v) if isinstance(v, tuple) else v * factor
    return out


def _sensor_config(q: dict, where: str) -> SensorConfig:
    try:
        return SensorConfig(**q)
    except ValueError as exc:
        raise _field_err(where, exc, q) from None


def _estimator_fields(d: dict, where: str) -> dict:
    d = _table(d, where)
    _check_keys(d, _EST_KEYS, where)
    out = {}
    for k in ("filter", "strategy", "single_frame"):
        if k in d:
            if not isinstance(d[k], str):
                raise _err(f"{where}.{k}", f"must be a string, got {d[k]!r}")
            out[k] = d[k]
    if "filter_options" in d:
        out["filter_options"] = dict(_table(d["filter_options"], f"{where}.filter_options"))
    if "recovery" in d:
        rec = _table(d["recovery"], f"{where}.recovery")
        _check_keys(rec, {f.name for f in fields(RecoverySettings)}, f"{where}.recovery")
        out["recovery"] = dict(rec)
    return out


def _merge_estimator(base: dict, over: dict) -> dict:
    out = dict(base)
    if "filter" in over and over["filter"] != base.get("filter", "madgwick"):
        out.pop("filter_options", None)
    for k, v in over.items():
        if k == "recovery":
            out["recovery"] = {**base.get("recovery", {}), **v}
        elif k == "filter_options" and "filter_options" in out:
            out["filter_options"] = {**out["filter_options"], **v}
        else:
            out[k] = v
    return out


def _estimator_config(f: dict, where: str) -> EstimatorConfig:
    try:
        settings = RecoverySettings(**f.get("recovery", {}))
    except (TypeError, ValueError) as exc:
        raise _field_err(f"{where}.recovery", exc, f.get("recovery", {})) from None
    try:
        return EstimatorConfig(
            filter=f.get("filter", "madgwick"),
            filter_options=f.get("filter_options", {}),
            strategy=f.get("strategy", "slerp"),
            single_frame=f.get("single_frame", "triad"),
            settings=settings,
        )
    except (TypeError, ValueError) as exc:
        raise _err(where, str(exc)) from None


def body_from_dict(d: dict, source: str = "<body>") -> BodyConfig:
    """Build a :class:`BodyConfig` from the parsed TOML tables (layout: :mod:`wsnmocap.streaming.body`)."""
    d = _table(d, source)
    _check_keys(d, _TOP_KEYS, f"{source}:")
    receiver = _receiver_settings(d, source)
    est_default = _estimator_fields(d.get("estimator", {}), f"{source}: estimator")
    sens_default = _sensor_quantities(d.get("sensors", {}), f"{source}: sensors")
    # The defaults must stand on their own, so their errors point at the default tables.
    _estimator_config(est_default, f"{source}: estimator")
    _sensor_config(sens_default, f"{source}: sensors")
    raw_nodes = d.get("nodes")
    if not isinstance(raw_nodes, list) or not raw_nodes:
        raise _err(f"{source}: nodes", "a body needs at least one [[nodes]] entry (id, segment)")
    nodes = [_node_config(nd, f"{source}: nodes[{i}]", est_default, sens_default) for i, nd in enumerate(raw_nodes)]
    joints = _joints(d.get("joints", []), source)
    kw = {k: d[k] for k in ("name", "rate", "samples_per_packet") if k in d}
    kw["wire_format"] = _wire_format(d, source)
    try:
        kw["biomechanics"] = bodyfile.biomechanics_from_tables(d, source, [n.segment for n in nodes], joints)
    except ValueError as exc:
        raise BodyConfigError(str(exc)) from None
    try:
        return BodyConfig(nodes=tuple(nodes), joints=tuple(joints), receiver=receiver, **kw)
    except ValueError as exc:
        msg = str(exc)
        key = next((k for k in ("rate", "samples_per_packet", "name") if msg.startswith(k) or _is_about(msg, k)), None)
        if key is None:
            key = "joints" if msg.startswith("joint") else "nodes"
        raise _err(f"{source}: {key}", msg) from None


def _receiver_settings(d: dict, source: str) -> ReceiverSettings:
    rd = _table(d.get("receiver", {}), f"{source}: receiver")
    _check_keys(rd, {f.name for f in fields(ReceiverSettings)}, f"{source}: receiver")
    try:
        return ReceiverSettings(**rd)
    except ValueError as exc:
        raise _field_err(f"{source}: receiver", exc, rd) from None


def _node_config(nd, where: str, est_default: dict, sens_default: dict) -> NodeConfig:
    """One [[nodes]] entry, its sensors and estimator merged over the defaults."""
    nd = _table(nd, where)
    _check_keys(nd, _NODE_KEYS, where)
    for k in ("id", "segment"):
        if k not in nd:
            raise _err(f"{where}.{k}", "missing")
    if "full_scale" in nd:
        if "sensors" in nd:
            raise _err(f"{where}.full_scale", "give either a sensors table or full_scale, not both")
        sensors = _full_scale_sensors(nd["full_scale"], f"{where}.full_scale")
    else:
        sensors = _sensor_config({**sens_default, **_sensor_quantities(nd.get("sensors", {}), f"{where}.sensors")},
                                 f"{where}.sensors")
    est = _merge_estimator(est_default, _estimator_fields(nd.get("estimator", {}), f"{where}.estimator"))
    estimator = _estimator_config(est, f"{where}.estimator")
    try:
        return NodeConfig(nd["id"], nd["segment"], sensors, estimator, nd.get("source"))
    except ValueError as exc:
        key = next((k for k in ("node_id", "segment", "source") if str(exc).startswith(k) or _is_about(str(exc), k)), "segment")
        key = "id" if key == "node_id" else key
        raise _err(f"{where}.{key}", str(exc).replace("node_id", "id")) from None


def _full_scale_sensors(v, where: str) -> SensorConfig:
    """A node's ``full_scale = {gyro = dps, acc = g, mag = gauss}`` (datasheet settings only) as its sensor scaling."""
    try:
        fs = FullScale.from_dict(v)
    except (TypeError, ValueError) as exc:
        msg = str(exc)
        sub = next((k for k in ("gyro", "acc", "mag") if msg.startswith(f"full_scale.{k} ")), None)
        raise _err(f"{where}.{sub}" if sub else where, msg) from None
    return SensorConfig(fs.gyr_lsb, fs.acc_lsb, fs.mag_lsb, *fs.limits)


def _wire_format(d: dict, source: str) -> str:
    """The ``[wire]`` table's ``format`` ("v1" without the table); ``history`` must be the v2 layout's entry count."""
    where = f"{source}: wire"
    wd = _table(d.get("wire", {}), where)
    _check_keys(wd, _WIRE_KEYS, where)
    fmt = wd.get("format", "v1")
    if fmt not in ("v1", "v2"):
        raise _err(f"{where}.format", f"must be 'v1' or 'v2', got {fmt!r}")
    if "history" in wd:
        h, k = wd["history"], history_entries(DEFAULT_SPANS)
        if isinstance(h, bool) or not isinstance(h, int) or not 1 <= h <= 10:
            raise _err(f"{where}.history", f"must be an integer in [1, 10] (history entries of a v2 packet), got {h!r}")
        if h != k:
            raise _err(f"{where}.history", f"this version's v2 layout carries {k} history entries (spans {format_layout(DEFAULT_SPANS)}), got {h}")
    return fmt


def _joints(raw_joints, source: str) -> list[Joint]:
    if not isinstance(raw_joints, list):
        raise _err(f"{source}: joints", "must be an array of tables [[joints]]")
    joints = []
    for i, jd in enumerate(raw_joints):
        where = f"{source}: joints[{i}]"
        jd = _table(jd, where)
        _check_keys(jd, _JOINT_KEYS, where)
        for k in ("name", "parent", "child"):
            if k not in jd:
                raise _err(f"{where}.{k}", "missing")
            if not isinstance(jd[k], str):
                raise _err(f"{where}.{k}", f"must be a string, got {jd[k]!r}")
        joints.append(Joint(jd["name"], jd["parent"], jd["child"]))
    return joints


def parse_body(text: str, source: str = "<string>") -> BodyConfig:
    """Parse body-configuration TOML ``text``; ``source`` names it in error messages."""
    if not isinstance(text, str):
        raise BodyConfigError(f"{source}: body configuration must be TOML text, got {type(text).__name__}")
    try:
        d = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise BodyConfigError(f"{source}: invalid TOML: {exc}") from None
    return body_from_dict(d, source)


def load_body(path) -> BodyConfig:
    """Read a body-configuration TOML file (see the module docstring and ``docs/body-arm.toml``)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise BodyConfigError(f"{p}: cannot read body configuration: {exc}") from None
    return parse_body(text, str(p))


# -- writing tables ------------------------------------------------------------------
def sensor_table(s: SensorConfig) -> dict:
    """The [sensors] table of ``s`` in SI keys (LSBs per axis, full scales)."""
    return {
        "gyr_lsb": list(s.gyr_lsb), "acc_lsb": list(s.acc_lsb), "mag_lsb": list(s.mag_lsb),
        "gyr_full_scale": s.gyr_full_scale, "acc_full_scale": s.acc_full_scale, "mag_full_scale": s.mag_full_scale,
    }


def _recovery_dict(settings: RecoverySettings, keep=()) -> dict:
    # Only what differs from the defaults (plus ``keep``), so a recording survives new or renamed fields.
    default = RecoverySettings()
    return {f.name: getattr(settings, f.name) for f in dataclasses.fields(settings)
            if f.name in keep or getattr(settings, f.name) != getattr(default, f.name)}


def _estimator_dict(e: EstimatorConfig, keep=()) -> dict:
    return {"filter": e.filter, "filter_options": dict(e.filter_options), "strategy": e.strategy,
            "single_frame": e.single_frame, "recovery": _recovery_dict(e.settings, keep)}


def body_to_dict(body: BodyConfig) -> dict:
    """The body configuration as the tables of its TOML file (``body_from_dict(body_to_dict(b))`` rebuilds it).

    The first node's sensors and estimator become the defaults; other nodes
    list only what differs. Recovery settings list only non-default values.
    """
    if not isinstance(body, BodyConfig):
        raise ValueError(f"body must be a BodyConfig, got {type(body).__name__}")
    first = body.nodes[0]
    est0, sens0 = first.estimator, first.sensors
    top_recovery = _recovery_dict(est0.settings)
    nodes = []
    for n in body.nodes:
        d = {"id": n.node_id, "segment": n.segment}
        if n.source is not None:
            d["source"] = n.source
        if n.sensors != sens0:
            d["sensors"] = sensor_table(n.sensors)
        if n.estimator != est0:
            # Node tables merge over the defaults (recovery key by key, hence ``keep``); a node whose
            # filter options drop a default key cannot be expressed, which Recorder detects.
            d["estimator"] = _estimator_dict(n.estimator, keep=top_recovery)
        nodes.append(d)
    extra = bodyfile.biomechanics_tables(body.biomechanics) if body.biomechanics is not None else {}
    return {
        **extra,
        "name": body.name,
        "rate": body.rate,
        "samples_per_packet": body.samples_per_packet,
        "estimator": _estimator_dict(est0),
        "sensors": sensor_table(sens0),
        "receiver": dataclasses.asdict(body.receiver),
        "nodes": nodes,
        "joints": [{"name": j.name, "parent": j.parent, "child": j.child} for j in body.joints],
        **({"wire": {"format": body.wire_format}} if body.wire_format != "v1" else {}),
    }
