"""Readers for recorded data sets (numpy/h5py/json only; no imports from the rest of wsnmocap)."""

from .broad import BroadTrial, broad_data_dir, list_broad_trials, load_broad_trial

__all__ = ["BroadTrial", "broad_data_dir", "list_broad_trials", "load_broad_trial"]
