"""wsnmocap's own recording format (HDF5): raw packets of every node, estimates, joint angles.

A recording keeps what a live session received, as it arrived, so any
recovery strategy can be re-run offline on exactly the same input
(:func:`recording_to_node_data`), together with what the live session
estimated and its statistics.

File layout (format version 2)
------------------------------
Root attributes: ``format`` = ``"wsnmocap-recording"``, ``format_version``,
``wsnmocap_version``, ``created`` (ISO 8601, UTC), ``closed`` (True once the
writer closed the file cleanly), ``metadata`` and ``statistics`` (JSON text).

``/nodes/<node_id>``: one group of attributes per node — ``segment``,
``sensor_config`` (JSON), ``rate`` (Hz), ``t0`` (s), ``raw`` (bool),
``has_mag`` (bool) and ``index``, the node's number in the tables below.

The rows of all nodes are in one table of each kind, each with a column
``node`` (that ``index``); a node's rows are those with its index, in the
order they were written:

* ``/packets``: one row per received packet, in arrival order —
  ``arrival_time`` (s, recorder clock), ``seq`` and ``counter`` (as sent;
  counter −1 when the node sends none), ``first_index`` (the sample index of
  its first sample after unwrapping the counter, −1 if rejected),
  ``n_samples``, ``status`` (:data:`PACKET_IN_ORDER`, :data:`PACKET_LATE`,
  :data:`PACKET_REJECTED`);
* ``/samples``: one row per received sample, in arrival order — ``index``
  (sample index on the node's clock, 0 = first sample of the first packet,
  −1 if its packet was rejected), ``packet`` (the node's row in ``packets``,
  counting that node's rows only), and ``gyr``, ``acc``, ``mag`` in SI (rad/s,
  m/s², µT; ``(S, 3)`` float64); ``/samples_raw`` the same for nodes
  configured with a ``scale``, with ``gyr_raw``, ``acc_raw``, ``mag_raw``
  (int16 counts; SI = counts × ``sensor_config["scale"][q]``) instead;
* ``/estimates``: ``t`` (s), ``q`` (scalar first ``[w, x, y, z]``, sensor to
  ENU), ``in_gap`` (bool), ``lam`` (int, gap length at the first sample after
  a gap).

``/joints/<name>``: ``t`` (s) and ``angle`` (rad, ``(K,)`` or ``(K, d)``).

Every table group has an attribute ``n_rows``: the number of rows committed
by the last flush. Datasets may be longer (a process killed in the middle of
a flush); readers use the first ``n_rows`` rows only. ``/packets`` is written
before the sample tables, so no committed sample names an uncommitted packet.

Format version 1 (written until session 9) had the same columns in three
tables per node, ``/nodes/<node_id>/packets``, ``samples`` (SI or raw columns
by the node's ``raw``) and ``estimates``, without ``node`` columns or
``index``. :func:`read_recording` reads both; the writers write version 2.
HDF5's cost is per dataset and write, so one table per kind (about 20
datasets) instead of three per node (3,750 for 250 nodes) is what lets a
live recording of many nodes keep up.

Per-sample view
---------------
A lost packet leaves no rows. The node's timeline is rebuilt on read
(:meth:`NodeData.timeline`): sample ``i`` is at ``t0 + i / rate`` (the
node's sample clock, anchored so that the last sample of the first packet is
at that packet's arrival time), ``received[i]`` is True when any packet
carried it (the first arrival wins), and lost samples are NaN rows.

Crash safety
------------
:class:`RecordingWriter` keeps appended rows in memory and touches the file
only in :meth:`RecordingWriter.flush`, which it calls on its own from an
append when ``flush_interval`` (1 s) has passed since the last flush. A
process killed between flushes therefore leaves the file as the last flush
wrote it and loses at most the rows of the last interval; a kill during the
(millisecond) flush itself can still corrupt HDF5 metadata. SWMR mode would
close that window but forbids creating nodes or joints after it starts, which
a live session needs, so it is not used. While the writer is open the file
can be read from another process with :func:`read_recording` (opened without
HDF5 file locking); such a read sees the data of the last flush, and a read
that overlaps a flush may fail with ``ValueError`` and should be retried.

This module depends only on numpy, h5py and the standard library.
"""

from __future__ import annotations

from .reader import open_recording_file, read_recording
from .schema import (
    FORMAT_NAME,
    FORMAT_VERSION,
    PACKET_IN_ORDER,
    PACKET_LATE,
    PACKET_REJECTED,
    Estimates,
    JointTrack,
    NodeData,
    PacketLog,
    Recording,
    SampleLog,
    Timeline,
    recording_to_node_data,
)
from .writer import RecordingWriter, write_recording

__all__ = [
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "PACKET_IN_ORDER",
    "PACKET_LATE",
    "PACKET_REJECTED",
    "PacketLog",
    "SampleLog",
    "Estimates",
    "JointTrack",
    "Timeline",
    "NodeData",
    "Recording",
    "RecordingWriter",
    "write_recording",
    "read_recording",
    "recording_to_node_data",
]
