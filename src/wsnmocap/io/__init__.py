"""Readers and writers of recorded data (numpy/h5py/json only; no imports from the rest of wsnmocap).

* :mod:`.broad`: BROAD benchmark trials (:func:`load_broad_trial` -> :class:`BroadTrial`).
* :mod:`.csv`: :class:`ImuRecording`, the general one-IMU type with BroadTrial's
  attribute names, and :func:`load_csv`.
* :mod:`.recording`: wsnmocap's own HDF5 recording format
  (:class:`RecordingWriter`, :func:`write_recording`, :func:`read_recording`).
* :mod:`.fetch`: download of the BROAD trials with checksums (:func:`fetch_broad`; needs pooch).
"""

from .broad import BroadTrial, broad_data_dir, list_broad_trials, load_broad_trial
from .csv import ImuRecording, load_csv
from .fetch import BROAD_FILES, BROAD_REGISTRY, DEFAULT_BROAD_URL, FetchResult, default_cache_dir, fetch_broad
from .recording import (
    Estimates,
    JointTrack,
    NodeData,
    PacketLog,
    Recording,
    RecordingWriter,
    SampleLog,
    Timeline,
    read_recording,
    recording_to_node_data,
    write_recording,
)

__all__ = [
    "BroadTrial",
    "broad_data_dir",
    "list_broad_trials",
    "load_broad_trial",
    "ImuRecording",
    "load_csv",
    "Recording",
    "RecordingWriter",
    "NodeData",
    "PacketLog",
    "SampleLog",
    "Estimates",
    "JointTrack",
    "Timeline",
    "read_recording",
    "write_recording",
    "recording_to_node_data",
    "fetch_broad",
    "FetchResult",
    "BROAD_REGISTRY",
    "BROAD_FILES",
    "DEFAULT_BROAD_URL",
    "default_cache_dir",
]
