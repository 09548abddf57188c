"""Late corrections: the rows of a gap rebuilt by ``bridge+fill`` once the packet after it arrived.

A :class:`CorrectionUpdate` replaces, sample index by sample index, the held
rows (``in_gap`` True) a node's :class:`~.updates.SegmentUpdate` published for
its lost samples. The receiver calls listeners' ``on_correction`` right after
the ``on_segment`` of the last packet the fill reads (the post-gap packet and
up to two more, :mod:`.v2_channel`). Sinks that can take a
correction get it (the WebSocket output,
:func:`wsnmocap.outputs.websocket.correction_to_json`, through
:class:`CorrectionForwarder`; the
recorder, in the table ``/corrections/<node id>``); time-aligned frames
(LSL, OSC, WebSocket frames) never change once sent.

Recording layout (append-only, like every table of the format: attribute
``n_rows`` counts the committed rows), one row per corrected sample:
``sample_index`` int64 (node sample counter, unwrapped, as in the estimates),
``session`` int64, ``seq`` int64 (the post-gap packet), ``t`` float64 (s,
receiver clock), ``q`` ``(n, 4)`` float64. :func:`read_corrections` reads it,
:func:`apply_corrections` puts it into a timeline.

Quaternions are Hamilton, scalar first ``[w, x, y, z]``, sensor→ENU
(segment→ENU where the body file has a [calibration] for the segment), as in
the segment updates.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

from ..io.recording import open_recording_file

__all__ = ["CORRECTIONS_GROUP", "CorrectionUpdate", "CorrectionForwarder", "CorrectionTable", "read_corrections",
           "correction_columns", "apply_corrections"]

#: Where the tables live in a recording: one group per node id.
CORRECTIONS_GROUP = "/corrections"
_COLUMNS = (("sample_index", np.int64, ()), ("session", np.int64, ()), ("seq", np.int64, ()),
            ("t", np.float64, ()), ("q", np.float64, (4,)))


@dataclass(frozen=True, eq=False)
class CorrectionUpdate:
    """Rebuilt orientations of the lost samples of one gap of one node.

    node_id, segment, session
        As in :class:`~.updates.SegmentUpdate`.
    seq : int
        Sequence number of the packet that ended the gap (and carried the history).
    sample_index : (n,) int64
        Node sample counter of each row, unwrapped: the rows it replaces.
    t : (n,) float, s
        Their sample times (receiver clock).
    q : (n, 4) float
        Rebuilt orientation, scalar first ``[w, x, y, z]``, sensor→ENU
        (segment→ENU with a [calibration] for the segment).
    published_time : float, s
        When it was published (receiver clock).
    """

    node_id: int
    segment: str
    seq: int
    session: int
    sample_index: np.ndarray
    t: np.ndarray
    q: np.ndarray
    published_time: float

    def __len__(self) -> int:
        return int(self.t.shape[0])


class CorrectionForwarder:
    """A receiver listener handing corrections to the sinks that take them (``publish_correction``).

    A sink that raises is counted in ``errors`` and skipped; corrections never stop the session.
    """

    def __init__(self, sinks):
        self.sinks = [s for s in sinks if callable(getattr(s, "publish_correction", None))]
        self.forwarded = 0
        self.errors = 0

    def on_correction(self, correction: CorrectionUpdate) -> None:
        for s in self.sinks:
            try:
                s.publish_correction(correction)
                self.forwarded += 1
            except Exception:
                self.errors += 1


class CorrectionTable:
    """``/corrections/<node>`` in an open h5py file: :meth:`append` adds rows, committed by the ``n_rows`` attribute."""

    def __init__(self, chunk_rows: int = 1024):
        self.chunk_rows = chunk_rows

    def append(self, f: h5py.File, columns: dict[str, np.ndarray]) -> int:
        """Write the rows of :func:`correction_columns` (``node`` says whose); return the rows written."""
        node = columns["node"]
        rows = 0
        for nid in dict.fromkeys(node.tolist()):
            sel = node == nid
            g = f.require_group(f"{CORRECTIONS_GROUP}/{int(nid)}")
            n = int(np.count_nonzero(sel))
            if "t" not in g:
                for name, dtype, shape in _COLUMNS:
                    g.create_dataset(name, shape=(0, *shape), maxshape=(None, *shape), dtype=dtype,
                                     chunks=(self.chunk_rows, *shape))
                g.attrs["n_rows"] = np.int64(0)
            old = int(g.attrs["n_rows"])
            for name, _, _ in _COLUMNS:
                d = g[name]
                d.resize(old + n, axis=0)
                d[old:old + n] = columns[name][sel]
            g.attrs["n_rows"] = np.int64(old + n)
            rows += n
        return rows


def read_corrections(path) -> dict[int, dict[str, np.ndarray]]:
    """Node id → ``{"sample_index", "session", "seq", "t", "q"}`` of a recording's committed corrections (in order).

    A recording without corrections gives ``{}``.
    """
    out: dict[int, dict[str, np.ndarray]] = {}
    with open_recording_file(Path(path)) as f:
        g = f.get(CORRECTIONS_GROUP)
        if g is None:
            return out
        for key in g:
            node = g[key]
            n = int(node.attrs.get("n_rows", 0))
            out[int(key)] = {name: node[name][:n] for name, _, _ in _COLUMNS}
    return out


def correction_columns(corrections) -> dict[str, np.ndarray]:
    """The columns :func:`read_corrections` gives for one node (plus ``node``), from :class:`CorrectionUpdate` s in order."""
    cs = list(corrections)
    if not cs:
        return {"node": np.empty(0, np.int64), "sample_index": np.empty(0, np.int64), "session": np.empty(0, np.int64),
                "seq": np.empty(0, np.int64), "t": np.empty(0), "q": np.empty((0, 4))}
    return {"node": np.concatenate([np.full(len(c), c.node_id, np.int64) for c in cs]),
            "sample_index": np.concatenate([c.sample_index for c in cs]).astype(np.int64),
            "session": np.concatenate([np.full(len(c), c.session, np.int64) for c in cs]),
            "seq": np.concatenate([np.full(len(c), c.seq, np.int64) for c in cs]),
            "t": np.concatenate([c.t for c in cs]).astype(np.float64),
            "q": np.concatenate([c.q for c in cs]).astype(np.float64).reshape(-1, 4)}


def apply_corrections(sample_index, session, q, corrections: dict[str, np.ndarray]) -> np.ndarray:
    """``q`` ``(n, 4)`` (rows named by ``sample_index`` and ``session``) with the corrected rows replaced.

    ``corrections`` one node's columns (:func:`read_corrections`); later rows
    win where two name the same sample. Rows the timeline does not have are
    ignored. Quaternions scalar first, sensor→ENU.
    """
    idx = np.asarray(sample_index, dtype=np.int64)
    ses = np.broadcast_to(np.asarray(session, dtype=np.int64), idx.shape)
    out = np.array(q, dtype=np.float64, copy=True)
    if not len(corrections.get("t", ())) or not idx.size:
        return out
    where = {(int(s), int(i)): k for k, (s, i) in enumerate(zip(ses.tolist(), idx.tolist()))}
    for s, i, row in zip(corrections["session"].tolist(), corrections["sample_index"].tolist(), corrections["q"]):
        k = where.get((int(s), int(i)))
        if k is not None:
            out[k] = row
    return out
