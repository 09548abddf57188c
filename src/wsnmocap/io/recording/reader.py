"""Reader of a recording: :func:`read_recording` validates a whole file and returns a :class:`Recording`."""

from __future__ import annotations

import json
import math
from pathlib import Path

import h5py
import numpy as np

from .schema import (
    FORMAT_NAME,
    FORMAT_VERSION,
    _ESTIMATE_COLUMNS,
    _NODE_COLUMN,
    _PACKET_COLUMNS,
    _SAMPLE_TABLES,
    _QUANTITIES,
    Estimates,
    JointTrack,
    NodeData,
    PacketLog,
    Recording,
    SampleLog,
    _check_sensor_config,
    _sample_columns,
)


# ------------------------------------------------------------------ reader
def _attr(obj, name: str, where: str):
    if name not in obj.attrs:
        raise ValueError(f"{where}: missing attribute {name!r}")
    v = obj.attrs[name]
    if isinstance(v, bytes):
        v = v.decode("utf-8", errors="replace")
    elif isinstance(v, np.ndarray) and v.size == 1:
        v = v.reshape(()).item()
    elif isinstance(v, np.generic):
        v = v.item()
    return v


def _num_attr(obj, name: str, where: str) -> float:
    v = _attr(obj, name, where)
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ValueError(f"{where}: attribute {name!r} must be a number, got {v!r}")
    return float(v)


def _json_attr(obj, name: str, where: str) -> dict:
    text = _attr(obj, name, where)
    if not isinstance(text, str):
        raise ValueError(f"{where}: attribute {name!r} must be JSON text")
    try:
        value = json.loads(text)
    except ValueError as exc:
        raise ValueError(f"{where}: attribute {name!r} is not valid JSON ({exc})") from exc
    if not isinstance(value, dict):
        raise ValueError(f"{where}: attribute {name!r} must hold a JSON object")
    return value


def _read_table(f: h5py.File, where: str, columns: dict, label: str) -> dict:
    if where not in f or not isinstance(f[where], h5py.Group):
        raise ValueError(f"{label}: missing group {where!r}")
    g = f[where]
    n = _attr(g, "n_rows", f"{label} {where}")
    if isinstance(n, bool) or not isinstance(n, int) or n < 0:
        raise ValueError(f"{label} {where}: attribute 'n_rows' must be an integer >= 0, got {n!r}")
    out = {}
    for k, (dtype, trail) in columns.items():
        if k not in g or not isinstance(g[k], h5py.Dataset):
            raise ValueError(f"{label}: missing dataset {where}/{k}")
        ds = g[k]
        if ds.ndim != 1 + len(trail) or tuple(ds.shape[1:]) != tuple(trail):
            raise ValueError(f"{label}: dataset {where}/{k} must have shape (n, {', '.join(map(str, trail))}), got {ds.shape}".replace(", )", ")"))
        want = np.dtype(dtype).kind
        ok = ds.dtype.kind == want or (want == "b" and ds.dtype.kind in "iu") or (want == "i" and ds.dtype.kind == "u")
        if not ok:
            raise ValueError(f"{label}: dataset {where}/{k} has dtype {ds.dtype}, expected {np.dtype(dtype)}")
        if ds.shape[0] < n:
            raise ValueError(f"{label}: dataset {where}/{k} has {ds.shape[0]} rows, fewer than n_rows = {n}")
        try:
            out[k] = np.asarray(ds[:n], dtype=dtype)
        except OSError as exc:
            raise ValueError(f"{label}: cannot read dataset {where}/{k}: {exc}") from exc
    return out


def _node_header(g, node_id: str, label: str) -> dict:
    """A node group's attributes, checked: segment, sensor_config, rate, t0, raw, has_mag."""
    if not isinstance(g, h5py.Group):
        raise ValueError(f"{label}: /nodes/{node_id} must be a group")
    h = {"segment": str(_attr(g, "segment", label)), "config": _check_sensor_config(_json_attr(g, "sensor_config", label), node_id),
         "rate": _num_attr(g, "rate", label), "t0": _num_attr(g, "t0", label), "raw": bool(_attr(g, "raw", label)),
         "has_mag": bool(_attr(g, "has_mag", label))}
    if not (math.isfinite(h["rate"]) and h["rate"] > 0):
        raise ValueError(f"{label}: attribute 'rate' must be a positive number of Hz, got {h['rate']!r}")
    if h["raw"] and h["config"].get("scale") is None:
        raise ValueError(f"{label}: samples are raw counts but sensor_config has no 'scale'")
    return h


def _node_data(node_id: str, h: dict, pk: dict, sm: dict, es: dict, label: str) -> NodeData:
    """One node's :class:`NodeData` from its header and its rows of the three tables (checked)."""
    config, t0, raw, has_mag = h["config"], h["t0"], h["raw"], h["has_mag"]
    npk, ns = len(pk["arrival_time"]), len(sm["index"])
    if ns and (sm["packet"].min() < 0 or sm["packet"].max() >= npk):
        raise ValueError(f"{label}: samples/packet refers to packets beyond the {npk} recorded")
    if ns and sm["index"].min() < -1:
        raise ValueError(f"{label}: samples/index must be >= -1")
    if np.any(sm["index"] >= 0) and not math.isfinite(t0):
        raise ValueError(f"{label}: attribute 't0' must be finite once samples are recorded")
    rawd = None
    if raw:
        rawd = {q: sm[f"{q}_raw"] for q in _QUANTITIES}
        si = {q: rawd[q] * config["scale"][q] if q in config["scale"] else np.full((ns, 3), np.nan) for q in _QUANTITIES}
    else:
        si = {q: sm[q] for q in _QUANTITIES}
    if not has_mag:
        si["mag"] = np.full((ns, 3), np.nan)
    return NodeData(
        node_id=node_id,
        segment=h["segment"],
        sensor_config=config,
        rate=h["rate"],
        t0=t0,
        has_mag=has_mag,
        packets=PacketLog(**pk),
        samples=SampleLog(index=sm["index"], packet=sm["packet"], gyr=si["gyr"], acc=si["acc"], mag=si["mag"], raw=rawd),
        estimates=Estimates(**es),
    )


def _read_node_v1(f: h5py.File, node_id: str, path: Path) -> NodeData:
    """Format 1: the node's own three tables under ``/nodes/<id>``."""
    base = f"/nodes/{node_id}"
    label = f"recording {path}, node {node_id!r}"
    h = _node_header(f[base], node_id, label)
    pk = _read_table(f, f"{base}/packets", _PACKET_COLUMNS, label)
    sm = _read_table(f, f"{base}/samples", _sample_columns(h["raw"]), label)
    es = _read_table(f, f"{base}/estimates", _ESTIMATE_COLUMNS, label)
    return _node_data(node_id, h, pk, sm, es, label)


def _rows_by_node(table: dict, where: str, indices: list[int], label: str) -> dict[int, dict]:
    """The rows of a format-2 table split by its node column (each node's in file order); unknown nodes raise."""
    node = table["node"]
    known = np.array(indices, np.int64)
    unknown = ~np.isin(node, known)
    if unknown.any():
        raise ValueError(f"{label}: {where}/node has rows of node index {int(node[unknown][0])}, which no node has")
    order = np.argsort(node, kind="stable")
    lo, hi = np.searchsorted(node[order], known, "left"), np.searchsorted(node[order], known, "right")
    return {int(i): {k: v[order[a:b]] for k, v in table.items() if k != "node"} for i, a, b in zip(known, lo, hi)}


def _read_nodes_v2(f: h5py.File, path: Path) -> dict[str, NodeData]:
    """Format 2: the recording's tables (a node column each) split by the node groups' ``index``."""
    label = f"recording {path}"
    headers, index = {}, {}
    for nid in f["nodes"]:
        node_label = f"{label}, node {nid!r}"
        headers[nid] = _node_header(f[f"/nodes/{nid}"], nid, node_label)
        i = _attr(f[f"/nodes/{nid}"], "index", node_label)
        if isinstance(i, bool) or not isinstance(i, int) or i < 0 or i in index.values():
            raise ValueError(f"{node_label}: attribute 'index' must be an integer >= 0 that no other node has, got {i!r}")
        index[nid] = i
    split = {}
    for where, columns in (("/packets", _PACKET_COLUMNS), ("/estimates", _ESTIMATE_COLUMNS),
                           *((w, _sample_columns(raw)) for raw, w in _SAMPLE_TABLES.items())):
        split[where] = _rows_by_node(_read_table(f, where, {**_NODE_COLUMN, **columns}, label), where, list(index.values()), label)
    nodes = {}
    for nid, h in headers.items():
        i, node_label = index[nid], f"{label}, node {nid!r}"
        other = _SAMPLE_TABLES[not h["raw"]]
        if len(split[other][i]["index"]):
            raise ValueError(f"{node_label}: has samples in {other}, which holds those of nodes {'with' if h['raw'] else 'without'} a scale")
        nodes[nid] = _node_data(nid, h, split["/packets"][i], split[_SAMPLE_TABLES[h["raw"]]][i], split["/estimates"][i], node_label)
    return nodes


def open_recording_file(path) -> h5py.File:
    """Open a recording read-only without HDF5 file locking, so a live writer may keep it open.

    ``FileNotFoundError`` if absent, ``ValueError`` naming the file if it is not HDF5.
    """
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"recording file not found: {p}")
    try:
        return h5py.File(p, "r", locking=False)
    except OSError as exc:
        raise ValueError(f"recording {p}: not a readable HDF5 file ({exc})") from exc


def read_recording(path, *, require_complete: bool = False) -> Recording:
    """Read a recording written by :class:`RecordingWriter` or :func:`write_recording`.

    Validates the whole file first and raises ``ValueError`` naming the field
    for anything missing or of the wrong shape or type; ``FileNotFoundError``
    if absent. A file whose writer is still open or was killed is read up to
    its last flush and comes back with ``complete = False`` (or raises, with
    ``require_complete=True``). Safe to call while a writer has the file open.
    """
    p = Path(path)
    f = open_recording_file(p)
    label = f"recording {p}"
    try:
        with f:
            fmt = _attr(f, "format", label)
            if fmt != FORMAT_NAME:
                raise ValueError(f"{label}: attribute 'format' is {fmt!r}, not {FORMAT_NAME!r}")
            version = _attr(f, "format_version", label)
            if isinstance(version, bool) or not isinstance(version, int) or not 1 <= version <= FORMAT_VERSION:
                raise ValueError(f"{label}: format_version {version!r} is not supported (this reader knows 1..{FORMAT_VERSION})")
            complete = bool(_attr(f, "closed", label))
            if require_complete and not complete:
                raise ValueError(f"{label}: the recording was not closed (writer killed or still running)")
            metadata = _json_attr(f, "metadata", label)
            statistics = _json_attr(f, "statistics", label) if "statistics" in f.attrs else {}
            for grp in ("nodes", "joints"):
                if grp not in f or not isinstance(f[grp], h5py.Group):
                    raise ValueError(f"{label}: missing group {grp!r}")
            nodes = {nid: _read_node_v1(f, nid, p) for nid in f["nodes"]} if version == 1 else _read_nodes_v2(f, p)
            joints = {}
            for name in f["joints"]:
                ds = f[f"joints/{name}/angle"] if f"joints/{name}/angle" in f else None
                trail = tuple(ds.shape[1:]) if isinstance(ds, h5py.Dataset) else ()
                tab = _read_table(f, f"/joints/{name}", {"t": (np.float64, ()), "angle": (np.float64, trail)}, label)
                joints[name] = JointTrack(t=tab["t"], angle=tab["angle"])
            created = str(_attr(f, "created", label))
            wv = str(_attr(f, "wsnmocap_version", label))
    except (KeyError, OSError, RuntimeError) as exc:
        raise ValueError(f"{label}: malformed or partly written file ({exc})") from exc
    return Recording(
        metadata=metadata,
        nodes=nodes,
        joints=joints,
        statistics=statistics,
        created=created,
        wsnmocap_version=wv,
        format_version=version,
        complete=complete,
        path=p,
    )
