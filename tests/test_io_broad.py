"""Tests for wsnmocap.io.broad: real trials (skipped without the data) and malformed files."""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
import pytest

from wsnmocap.io import BroadTrial, broad_data_dir, list_broad_trials, load_broad_trial
from wsnmocap.io import broad as broad_mod

BROAD_RATE = 2000.0 / 7.0  # 285.714… Hz


@pytest.fixture(scope="module")
def broad_dir() -> Path:
    d = broad_data_dir()
    if d is None or not list_broad_trials(d):
        pytest.skip(
            "BROAD data not found: set WSNMOCAP_BROAD or put the trials in ../shared/data/broad beside the repo"
        )
    return d


# ------------------------------------------------------------------ real data
@pytest.mark.broad
def test_reads_real_trial(broad_dir):
    path = broad_dir / "02_undisturbed_slow_rotation_B.hdf5"
    if not path.is_file():
        path = list_broad_trials(broad_dir)[0]
    t = load_broad_trial(path)
    assert isinstance(t, BroadTrial)
    assert t.name == path.stem and t.path == path
    n = len(t)
    assert n > 1000
    for arr, width in ((t.gyr, 3), (t.acc, 3), (t.mag, 3), (t.quat_ref, 4), (t.pos, 3)):
        assert arr.shape == (n, width) and arr.dtype == np.float64
    assert t.movement.shape == (n,) and t.movement.dtype == bool
    assert 0 < t.movement.sum() < n
    assert t.rate == pytest.approx(BROAD_RATE, rel=1e-6)
    assert t.dt == pytest.approx(1 / BROAD_RATE)
    assert t.time.shape == (n,) and t.time[1] == pytest.approx(t.dt)
    assert "BROAD" in t.info
    # Ground truth: unit quaternions where present, NaN rows (whole rows) elsewhere.
    good = np.isfinite(t.quat_ref).all(axis=1)
    assert good.mean() > 0.5
    assert np.isnan(t.quat_ref[~good]).all()
    np.testing.assert_allclose(np.linalg.norm(t.quat_ref[good], axis=1), 1.0, atol=1e-6)
    # Physical sanity: gravity magnitude at rest-ish, earth field tens of µT.
    assert np.median(np.linalg.norm(t.acc, axis=1)) == pytest.approx(9.81, abs=0.5)
    assert 10 < np.median(np.linalg.norm(t.mag, axis=1)) < 100
    if (broad_dir / "trials.json").is_file():
        assert "all_trials" in t.groups
        assert t.description


@pytest.mark.broad
def test_lists_and_loads_by_name(broad_dir):
    files = list_broad_trials(broad_dir)
    assert files == sorted(files) and all(p.suffix == ".hdf5" for p in files)
    assert list_broad_trials() == files
    t = load_broad_trial(files[-1].stem)
    assert t.path == files[-1]


# ------------------------------------------------------------------ data directory lookup
def test_env_var_overrides_lookup(tmp_path, monkeypatch):
    monkeypatch.setenv(broad_mod.BROAD_ENV_VAR, str(tmp_path))
    assert broad_data_dir() == tmp_path
    assert list_broad_trials() == []
    monkeypatch.setenv(broad_mod.BROAD_ENV_VAR, str(tmp_path / "missing"))
    assert broad_data_dir() is None
    assert list_broad_trials() == []


def test_lookup_walks_up_from_cwd(tmp_path, monkeypatch):
    monkeypatch.delenv(broad_mod.BROAD_ENV_VAR, raising=False)
    target = tmp_path / "shared" / "data" / "broad"
    target.mkdir(parents=True)
    repo = tmp_path / "repo" / "sub"
    repo.mkdir(parents=True)
    monkeypatch.chdir(repo)
    # Pretend the package lives somewhere without data so only the cwd walk can succeed.
    elsewhere = tmp_path / "other" / "src" / "wsnmocap" / "io"
    elsewhere.mkdir(parents=True)
    monkeypatch.setattr(broad_mod, "__file__", str(elsewhere / "broad.py"))
    assert broad_data_dir() == target
    # Found next to the package's repository too (../shared/data/broad from the repo root).
    monkeypatch.chdir(elsewhere)
    assert broad_data_dir() == target
    (tmp_path / "shared").rename(tmp_path / "unshared")
    assert broad_data_dir() is None


def test_list_rejects_non_folder(tmp_path):
    with pytest.raises(ValueError, match="directory"):
        list_broad_trials(tmp_path / "nope")


# ------------------------------------------------------------------ synthetic files
N = 50


def good_fields(n=N):
    rng = np.random.default_rng(0)
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[3] = np.nan
    return {
        "imu_gyr": rng.normal(size=(n, 3)),
        "imu_acc": rng.normal(size=(n, 3)) + [0, 0, 9.81],
        "imu_mag": rng.normal(size=(n, 3)) * 40,
        "opt_quat": q,
        "opt_pos": rng.normal(size=(n, 3)),
        "movement": np.arange(n) % 2 == 0,
    }


def write_trial(path: Path, fields=None, attrs=None, drop=(), replace=None):
    fields = dict(good_fields() if fields is None else fields)
    fields.update(replace or {})
    attrs = {"sampling_rate": BROAD_RATE, "info": "synthetic trial"} if attrs is None else attrs
    with h5py.File(path, "w") as f:
        for k, v in fields.items():
            if k not in drop:
                f.create_dataset(k, data=v)
        for k, v in attrs.items():
            f.attrs[k] = v
    return path


def test_reads_synthetic_trial_and_groups(tmp_path):
    fields = good_fields()
    p = write_trial(tmp_path / "99_synthetic.hdf5", fields)
    (tmp_path / "trials.json").write_text(
        json.dumps(
            {"groups": [], "trials": {"99_synthetic": {"description": "made up", "groups": ["all_trials", "x"]}}}
        )
    )
    t = load_broad_trial(p)
    assert t.name == "99_synthetic"
    assert t.groups == ["all_trials", "x"] and t.description == "made up"
    assert t.info == "synthetic trial"
    assert t.rate == pytest.approx(BROAD_RATE)
    np.testing.assert_array_equal(t.gyr, fields["imu_gyr"])
    np.testing.assert_array_equal(t.quat_ref, fields["opt_quat"])
    np.testing.assert_array_equal(t.movement, fields["movement"])


def test_float32_and_uint8_movement_are_accepted(tmp_path):
    f = good_fields()
    f["imu_acc"] = f["imu_acc"].astype(np.float32)
    f["movement"] = f["movement"].astype(np.uint8)
    t = load_broad_trial(write_trial(tmp_path / "t.hdf5", f))
    assert t.acc.dtype == np.float64 and t.movement.dtype == bool
    # No trials.json beside it: no groups; no info attribute: empty text.
    t2 = load_broad_trial(write_trial(tmp_path / "u.hdf5", attrs={"sampling_rate": 100.0}))
    assert t2.groups == [] and t2.info == ""


@pytest.mark.parametrize("field", ["imu_gyr", "imu_acc", "imu_mag", "opt_quat", "opt_pos", "movement"])
def test_missing_field_names_field_and_file(tmp_path, field):
    p = write_trial(tmp_path / "bad.hdf5", drop=(field,))
    with pytest.raises(ValueError, match=field) as ei:
        load_broad_trial(p)
    assert "bad.hdf5" in str(ei.value)


@pytest.mark.parametrize(
    "field,value,shape_text",
    [
        ("imu_gyr", np.zeros((N, 4)), "(50, 4)"),
        ("imu_mag", np.zeros(N), "(50,)"),
        ("opt_quat", np.zeros((N, 3)), "(50, 3)"),
        ("opt_pos", np.zeros((N, 3, 1)), "(50, 3, 1)"),
        ("movement", np.zeros((N, 1), bool), "(50, 1)"),
    ],
)
def test_wrong_shape_names_field_and_shape(tmp_path, field, value, shape_text):
    p = write_trial(tmp_path / "bad.hdf5", replace={field: value})
    with pytest.raises(ValueError, match=field) as ei:
        load_broad_trial(p)
    assert shape_text in str(ei.value)


def test_length_mismatch_names_field(tmp_path):
    p = write_trial(tmp_path / "bad.hdf5", replace={"opt_pos": np.zeros((N - 1, 3))})
    with pytest.raises(ValueError, match="opt_pos") as ei:
        load_broad_trial(p)
    assert "(49, 3)" in str(ei.value)


@pytest.mark.parametrize(
    "field,value",
    [
        ("imu_gyr", np.zeros((N, 3), dtype=np.int64)),
        ("opt_quat", np.array([[b"a"] * 4] * N)),
        ("movement", np.zeros(N)),
        ("movement", np.full(N, 2, dtype=np.uint8)),
    ],
)
def test_wrong_dtype_names_field(tmp_path, field, value):
    p = write_trial(tmp_path / "bad.hdf5", replace={field: value})
    with pytest.raises(ValueError, match=field):
        load_broad_trial(p)


def test_group_instead_of_dataset(tmp_path):
    p = write_trial(tmp_path / "bad.hdf5", drop=("imu_mag",))
    with h5py.File(p, "a") as f:
        f.create_group("imu_mag")
    with pytest.raises(ValueError, match="imu_mag"):
        load_broad_trial(p)


@pytest.mark.parametrize(
    "attrs", [{}, {"sampling_rate": -1.0}, {"sampling_rate": "fast"}, {"sampling_rate": [1.0, 2.0]}]
)
def test_bad_sampling_rate(tmp_path, attrs):
    p = write_trial(tmp_path / "bad.hdf5", attrs=attrs)
    with pytest.raises(ValueError, match="sampling_rate"):
        load_broad_trial(p)


def test_not_hdf5_and_missing_file(tmp_path):
    p = tmp_path / "junk.hdf5"
    p.write_bytes(b"not an hdf5 file at all")
    with pytest.raises(ValueError, match="junk.hdf5"):
        load_broad_trial(p)
    with pytest.raises(FileNotFoundError):
        load_broad_trial(tmp_path / "absent.hdf5")


def test_malformed_trials_json(tmp_path):
    p = write_trial(tmp_path / "t.hdf5")
    (tmp_path / "trials.json").write_text("{not json")
    with pytest.raises(ValueError, match="trials.json"):
        load_broad_trial(p)
