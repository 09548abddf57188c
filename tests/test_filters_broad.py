"""Fusion filters against optical ground truth on the BROAD trials, and against peers.

Needs the BROAD trials (``../shared/data/broad`` or ``$WSNMOCAP_BROAD``); skips
with a message when they are absent.
"""

import json

import numpy as np
import pytest

from wsnmocap import frames
from wsnmocap.filters import Madgwick
from wsnmocap.io import broad_data_dir, list_broad_trials, load_broad_trial
from wsnmocap.metrics import orientation_error, rmse_deg

DATA = broad_data_dir()
pytestmark = pytest.mark.skipif(DATA is None, reason="BROAD trials not found: set WSNMOCAP_BROAD or place them in ../shared/data/broad")

# The BROAD authors' published mean total RMSE of their (buggy-C) Madgwick, β = 0.12,
# over the eleven trials shipped in ../shared/data/broad (reference_madgwick_rmse.json).
PUBLISHED_MEAN_DEG = 6.4


def _madgwick_rmse(trial):
    q = Madgwick(0.12).run(trial.gyr, trial.acc, trial.mag, dt=trial.dt).q
    e = orientation_error(q, trial.quat_ref)
    return rmse_deg(e.total, trial.movement), rmse_deg(e.heading, trial.movement), rmse_deg(e.inclination, trial.movement)


def test_madgwick_broad_mean_rmse_within_15_percent_of_published(capsys):
    paths = list_broad_trials(DATA)
    assert len(paths) >= 11
    ref = json.loads((DATA / "reference_madgwick_rmse.json").read_text())["trials"]
    rows = []
    for p in paths:
        tr = load_broad_trial(p)
        total, heading, incl = _madgwick_rmse(tr)
        rows.append((tr.name, total, heading, incl, ref[tr.name]["tagp_parameters"]["total_rmse_deg"]))
    mean = float(np.mean([r[1] for r in rows]))
    with capsys.disabled():
        print("\nMadgwick MARG (paper equations), beta = 0.12, native rate, RMSE over movement samples [deg]")
        print(f"{'trial':36s} {'total':>7s} {'heading':>8s} {'incl.':>7s} {'BROAD C':>8s}")
        for name, total, heading, incl, pub in rows:
            print(f"{name:36s} {total:7.2f} {heading:8.2f} {incl:7.2f} {pub:8.2f}")
        print(f"{'mean':36s} {mean:7.2f} {'':8s} {'':7s} {np.mean([r[4] for r in rows]):8.2f}")
    assert abs(mean - PUBLISHED_MEAN_DEG) <= 0.15 * PUBLISHED_MEAN_DEG
    # Every trial should be finite and the rotation-only trials good (< 3 deg).
    assert all(np.isfinite(r[1]) for r in rows)
    assert all(r[1] < 3.0 for r in rows if "slow_rotation" in r[0])


@pytest.fixture(scope="module")
def trial02():
    return load_broad_trial("02_undisturbed_slow_rotation_B")


def test_madgwick_within_a_band_of_vqf_and_imufusion_on_trial_02(trial02):
    """Sanity band, not equality: the peers are different algorithms.

    VQF (Laidig & Seel 2023) and x-io's Fusion (a revised Madgwick/Mahony
    complementary filter with rejection logic) both reach 1.3-2.3 deg on this
    trial; our Madgwick at beta = 0.12 must land within 1 deg of each and the
    per-sample angle between ours and each peer must have a median under 2 deg.
    """
    import imufusion
    import vqf

    tr = trial02
    ours = Madgwick(0.12).run(tr.gyr, tr.acc, tr.mag, dt=tr.dt).q
    ours_rmse = rmse_deg(orientation_error(ours, tr.quat_ref).total, tr.movement)

    peers = {}
    # vqf: ENU, scalar first, sensor-to-earth, same as wsnmocap.
    g, a, m = (np.ascontiguousarray(x) for x in (tr.gyr, tr.acc, tr.mag))
    peers["VQF"] = vqf.VQF(tr.dt).updateBatch(g, a, m)["quat9D"]
    peers["BasicVQF"] = vqf.BasicVQF(tr.dt).updateBatch(g, a, m)["quat9D"]
    # imufusion: its default NWU convention (deg/s and g in), converted to ENU.
    ahrs = imufusion.Ahrs()
    ahrs.set_sample_period(tr.dt)
    gyr_deg = np.degrees(tr.gyr)
    acc_g = tr.acc / frames.STANDARD_GRAVITY
    q_fus = np.empty((len(tr), 4))
    for k in range(len(tr)):
        ahrs.update(gyr_deg[k], acc_g[k], tr.mag[k])
        q_fus[k] = ahrs.get_quaternion()
    peers["imufusion"] = frames.convert(q_fus, "NWU", "ENU")

    for name, q in peers.items():
        peer_rmse = rmse_deg(orientation_error(q, tr.quat_ref).total, tr.movement)
        diff = np.degrees(orientation_error(ours, q).total[tr.movement])
        assert abs(peer_rmse - ours_rmse) < 1.0, name
        assert np.nanmedian(diff) < 2.0, name
