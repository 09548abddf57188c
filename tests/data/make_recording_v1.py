"""How tests/data/recording_v1.h5 was made, with format 1's writer: ``git checkout ef41099``, then
``PYTHONPATH=src python tests/data/make_recording_v1.py tests/data/recording_v1.h5`` (today's writer writes format 2).

test_io_recording's sample recording of 36 samples (node h1, 9-axis, with estimates and a lost packet; node f1,
6-axis; joints elbow (K,) and elbow_euler (K, 3)), then node r of raw int16 counts with an in-order, a late and a
rejected packet (appended one by one) and two estimates.
"""
import sys
from pathlib import Path
import numpy as np
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from test_io_recording import _sample_recording, RATE
from wsnmocap.io import RecordingWriter

out = sys.argv[1]
rec, _ = _sample_recording(36)
scale = {"gyr": 0.001, "acc": 0.01, "mag": 0.15}
counts = np.arange(18, dtype=np.int16).reshape(6, 3)
with RecordingWriter(out, rec.metadata, overwrite=True, chunk_rows=16, created="2026-12-16T20:00:00+00:00") as w:
    for nid, node in rec.nodes.items():
        w.add_node(nid, node.segment, node.sensor_config)
        w._add_logged(node)
    for name, jt in rec.joints.items():
        w.append_joint(name, jt.t, jt.angle)
    w.add_node("r", "hand", {"rate": RATE, "scale": scale, "samples_per_packet": 6, "max_jump_s": 1.0})
    w.append_packet("r", 10.0, 0, 0, counts, -counts, 2 * counts)
    w.append_packet("r", 10.2, 2, 12, counts + 1, counts, counts)
    w.append_packet("r", 10.3, 1, 6, counts + 2, counts, counts)  # late
    w.append_packet("r", 10.4, 3, 60000, counts + 3, counts, counts)  # rejected (counter jump)
    w.append_estimates("r", [10.0, 10.1], [[1.0, 0, 0, 0], [0.0, 1, 0, 0]], [False, True], [0, 6])
    w.set_statistics(dict(rec.statistics))
