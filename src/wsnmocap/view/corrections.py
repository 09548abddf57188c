"""Late corrections (wire v2) on the view feed: the segment rows they replace, and the joint rows that change.

A v2 node's history lets the receiver rebuild the rows it had held during a
gap; it publishes them as a correction (``on_correction``, right after the
post-gap packet's ``on_segment``; fields: ``node_id``, ``segment``,
``session``, ``seq``, ``sample_index``, ``t``, ``q``). The page's strip chart
shows joint angles, which the receiver does not republish, so the view feed
keeps a copy of each segment's recent rows (:class:`RecentRows`), applies the
correction to it and recomputes the angle (relative rotation angle, as the
receiver's joint rows: at the child's sample times, the parent's latest row at
that time) of every joint whose rows used a corrected row
(:func:`corrected_joint_rows`).

Quaternions are Hamilton, scalar first ``[w, x, y, z]``, sensor → ENU.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from ..joints import relative_rotation_angle_rows

__all__ = ["RecentRows", "corrected_joint_rows", "joints_touching", "rebuilt_joint_rows"]


class RecentRows:
    """The latest rows (``t``, ``q``, ``index``) of one segment's current session, at most about ``keep`` of them.

    Rows arrive packet by packet (:meth:`append`, O(1)); :meth:`view` joins
    them (only when a correction needs them).
    """

    def __init__(self, keep: int) -> None:
        if isinstance(keep, bool) or not isinstance(keep, int) or keep < 1:
            raise ValueError(f"keep must be a positive number of rows, got {keep!r}")
        self.keep = keep
        self.session: int | None = None
        self._chunks: deque = deque()
        self._rows = 0
        self._owned = False

    def append(self, session: int, t, q, index) -> None:
        if session != self.session:  # a restart numbers samples afresh: older rows cannot be corrected any more
            self._chunks.clear()
            self._rows = 0
            self.session = session
        # No copies here (this runs for every packet): the receiver's update arrays are its own and never change;
        # view() makes the writable copy a correction needs.
        chunk = (np.asarray(t, dtype=np.float64), np.asarray(q, dtype=np.float64).reshape(-1, 4),
                 np.asarray(index, dtype=np.int64))
        self._chunks.append(chunk)
        self._owned = False
        self._rows += len(chunk[0])
        while self._rows - len(self._chunks[0][0]) >= self.keep:
            self._rows -= len(self._chunks.popleft()[0])

    def view(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(t, q, index)`` of the kept rows, oldest first (one array each: the chunks are joined)."""
        if not self._chunks:
            return np.empty(0), np.empty((0, 4)), np.empty(0, dtype=np.int64)
        if len(self._chunks) > 1 or not self._owned:  # join into arrays of our own (concatenate copies)
            joined = tuple(np.concatenate(parts) for parts in zip(*self._chunks))
            self._chunks = deque([joined])
            self._owned = True
        return self._chunks[0]

    def apply(self, session: int, index, q) -> np.ndarray:
        """Replace the rows of sample ``index`` with ``q``; returns the positions replaced (rows not kept are skipped)."""
        if session != self.session:
            return np.empty(0, dtype=np.intp)
        _, rows_q, rows_index = self.view()
        index = np.asarray(index, dtype=np.int64)
        pos = np.searchsorted(rows_index, index)
        ok = (pos < len(rows_index)) & (rows_index[np.minimum(pos, len(rows_index) - 1)] == index)
        rows_q[pos[ok]] = np.asarray(q, dtype=np.float64).reshape(-1, 4)[ok]
        return pos[ok]


def corrected_joint_rows(parent: RecentRows, child: RecentRows, *, parent_changed=(), child_changed=()):
    """``(t, angle)`` of the joint rows that use a changed row: child rows ``child_changed`` (positions in
    ``child.view()``) and the child rows whose held parent row is one of ``parent_changed``.

    Angles in rad (relative rotation angle ``‖q_parent⁻¹ ⊗ q_child‖``, NaN where
    either is unknown); ``t`` on the receiver clock, increasing.
    """
    tp, qp, _ = parent.view()
    tc, qc, _ = child.view()
    if len(tp) == 0 or len(tc) == 0:
        return np.empty(0), np.empty(0)
    held = np.searchsorted(tp, tc, side="right") - 1  # the parent's latest row at each child time
    use = np.zeros(len(tc), dtype=bool)
    use[np.asarray(child_changed, dtype=np.intp)] = True
    if len(parent_changed):
        use |= np.isin(held, np.asarray(parent_changed, dtype=np.intp))
    use &= held >= 0
    rows = np.flatnonzero(use)
    angle = np.empty(len(rows))
    relative_rotation_angle_rows(np.ascontiguousarray(qp[held[rows]]), np.ascontiguousarray(qc[rows]), angle)
    return tc[rows], angle


def joints_touching(layout: dict) -> dict[str, list[dict]]:
    """Segment name → the layout's joints (``{name, parent, child}``) it is the parent or child of."""
    return {s["name"]: [j for j in layout["joints"] if s["name"] in (j["parent"], j["child"])] for s in layout["segments"]}


def rebuilt_joint_rows(recent: dict[str, RecentRows], joints: list[dict], segment: str, changed) -> list:
    """``[(joint name, t, angle)]``: the rows of ``joints`` (those touching ``segment``) that used the rows at
    positions ``changed`` of ``recent[segment]``, recomputed (:func:`corrected_joint_rows`); joints with none left out.
    """
    out = []
    for j in joints:
        mine = "child_changed" if j["child"] == segment else "parent_changed"
        t, angle = corrected_joint_rows(recent[j["parent"]], recent[j["child"]], **{mine: changed})
        if len(t):
            out.append((j["name"], t, angle))
    return out
