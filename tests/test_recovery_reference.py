"""The recovery kernel gives bit for bit the outputs recorded before its restructuring.

``tests/data/recovery_reference.npz`` holds seeded inputs (a rotating node with
body acceleration, magnetic disturbance, a few bad rows and lost bursts of 1 to
30 samples) and, for each case below, the ``(q, in_gap, lam, mu)`` that
:class:`~wsnmocap.hybrid.LossTolerantEstimator` returned for them. The file was
written by the code of commit edebff9 (main), the kernel with 23 positional arguments,
before ``run_recovery`` was rebuilt from named steps::

    python tests/test_recovery_reference.py --write

Do not regenerate it to make this test pass: a difference means the kernel's
arithmetic changed. Quaternions: scalar first, sensor→ENU.

The EKF's model changed on purpose in session 7 (issue 15: earth-frame error, tilt update in
2-D, heading-only magnetometer update; re-validated on BROAD, docs/evaluation.md): its four
cases were re-recorded then, alone, as ``*-s7`` (every other case's bytes kept; the old
EKF cases are still in the file but no longer run). Every case is bit for bit, and a chunked
run still equals a batch run bit for bit.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from wsnmocap.hybrid import LossTolerantEstimator, RecoverySettings

REFERENCE = Path(__file__).parent / "data" / "recovery_reference.npz"
N = 320
DT = 0.02
FIELDS = ("q", "in_gap", "lam", "mu")

# (name, filter, strategy, RecoverySettings overrides): every strategy flag, the combinations the
# evaluation uses, and the settings that switch kernel branches (predict, interp_accmag, ρ and τ).
CASES = [
    ("madgwick-hold", "madgwick", "hold", {}),
    ("madgwick-hold-predict", "madgwick", "hold", {"gap_output": "predict"}),
    ("madgwick-slerp", "madgwick", "slerp", {}),
    ("madgwick-slerp-rho2-tau3", "madgwick", "slerp", {"rho": 2, "tau": 3}),
    ("madgwick-slerp-output", "madgwick", "slerp-output", {}),
    ("madgwick-dt-stretch", "madgwick", "dt-stretch", {}),
    ("madgwick-interp", "madgwick", "interp", {}),
    ("madgwick-interp-accmag", "madgwick", "interp", {"interp_accmag": True}),
    ("madgwick-interp+slerp", "madgwick", "interp+slerp", {}),
    ("madgwick-adaptive-gain", "madgwick", "adaptive-gain", {}),
    # gated changed on purpose in session 7 (issue 15, for speed; BROAD re-validated, docs/evaluation.md "gated at
    # filter speed"): its statistics and references move every LEARN_STRIDE-th sample and a correction ends once the
    # filter's own is faster. The five cases that run gated (the window runs it too) were re-recorded then, alone,
    # as ``*-s7g`` (``--record``; the older ones are still in the file but no longer run). Their independent checks:
    # tests/test_gated_step_reference.py and tests/test_gated_learn_reference.py (NumPy statements of the step and
    # of the learning).
    # Re-recorded again in session 8 as ``*-s8g`` (issue 15): gated's two turns are composed and applied once (one
    # normalisation instead of two), the field's innovation is turned by the tilt turn instead of re-rotated by the
    # tilted state, and the small-angle sin/cos is the EKF's series (quaternion.kernels.cos_sinc_series_s). The same
    # formulas: outputs move at round-off only (BROAD, README's raw-sample command: every per-run figure within
    # 1e-13 deg; max |Δq| against *-s7g 1.6e-15; docs/evaluation.md "gated at filter speed"); test_gated_step_reference
    # holds them to the NumPy form.
    # Re-recorded again in session 9 as ``*-s9g`` (issue 15, gspeed): the tilt angle by the arcsine series of
    # |v × z| (no division), the dip's offset from its reference by the arcsine series of the difference's sine (no
    # arcsin), the reference's sine, cosine and |tan| carried through its small steps (no tan), the turns'
    # normalisation without square root near 1, atan2's series to t^13. The same formulas at round-off: max |Δq|
    # against *-s8g 5.6e-16 (the window's case 5.4e-15); tests/test_gated_cheaper_steps.py checks each step
    # against the exact one; BROAD re-run (docs/evaluation.md, "Session 9").
    ("madgwick-gated-s9g", "madgwick", "gated", {}),
    ("madgwick-interp+gated-s9g", "madgwick", "interp+gated", {}),
    # "madgwick-dt-stretch+gated-wmin" ({"gate_wmin": 0.2, "gate_sigma": 0.0}) is still in the record but no longer
    # run: gate_wmin was removed (issue 12: switched on it only made BROAD worse).
    ("mahony-adaptive-gain+slerp", "mahony", "adaptive-gain+slerp", {"rho": 1, "tau": 2}),
    ("mahony-interp+gated-s9g", "mahony", "interp+gated", {"gap_output": "predict"}),
    ("ekf-hold-s7", "ekf", "hold", {}),
    ("ekf-ekf-s7", "ekf", "ekf", {}),
    ("ekf-ekf+interp+slerp-s7", "ekf", "ekf+interp+slerp", {}),
    ("ekf-gated-s9g", "ekf", "gated", {}),
    # The window's estimate changed on purpose in session 4 (mean of acc vectors, TRIAD start, the carried
    # magnet's field; issue 12): this case was re-recorded then, alone (every other case's bytes kept); again in
    # session 7 and 8 with gated's changes (above); again in session 8 (issue 15, for speed; wspeed): the window's
    # small turns by quaternion.kernels.cos_sinc_series_s instead of libm's sin/cos, the second Gauss–Newton step
    # only after a first of more than 1e-4 rad, the dip deviation without arcsin near its reference, normalisations
    # by one division (BROAD re-validated, docs/evaluation.md "interp+window at less cost"); again in session 9
    # (``-s9g``) with gated's cheaper steps (above; the window's own code unchanged); and on top of those as ``-s9w``
    # (issue 15, for speed; wspeed): the window's noise terms share their norms and reciprocals, the dip's cosine
    # comes from the cross product of the sums, the prior enters by its precisions, and the products of unit
    # quaternions (q_base, the magnet's gyro orientation, the output) are renormalised by one Newton step
    # (quaternion.kernels.renormalize_s). The same formulas: outputs move at round-off (BROAD re-validated,
    # docs/evaluation.md "interp+window: shorter chains"). Re-recorded as ``-s10w`` (issue 15, for speed; wspeed):
    # the magnet's tracker learns in q_base's frame (the same normal equations), acc and mag are rotated by q_base's
    # matrix built once, TRIAD's heading turn by the half-angle formula: round-off (max |Δq| against -s9w 2.8e-15);
    # and the second Gauss–Newton step only after a first of more than 1e-3 rad (was 1e-4): max |Δq| 1.5e-4 here,
    # BROAD post-gap the same to 1e-5° (docs/evaluation.md, "Session 10"). tests/test_window_shared_frame.py.
    # Then re-recorded in place with the noise terms' 1/n shared and the evidence factor by one division: round-off
    # (max |Δq| 2.7e-15 against the first -s10w; BROAD's 55 runs within 7.8e-12°).
    ("madgwick-window-s10w", "madgwick", "window", {"window_noise": 0.05, "window_smooth": 0.0}),
]


def make_inputs(seed: int = 20261216) -> dict[str, np.ndarray]:
    """A rotating node with body acceleration, magnetic disturbance, bad rows and lost bursts."""
    from wsnmocap import frames
    from wsnmocap import quaternion as qt

    rng = np.random.default_rng(seed)
    t = np.arange(N + 1) * DT
    rv = np.stack([1.1 * np.sin(1.3 * t), 0.7 * np.sin(2.1 * t + 1.0), 1.6 * np.sin(0.6 * t + 2.0)], axis=1)
    q = qt.from_rotvec(rv)
    gyr = qt.as_rotvec(qt.multiply(qt.conjugate(q[:-1]), q[1:])) / DT + rng.normal(0, 0.02, (N, 3))
    q_inv = qt.conjugate(q[1:])
    body = np.where((np.arange(N) % 90 < 25)[:, None], rng.normal(0, 3.0, (N, 3)), 0.0)
    acc = qt.rotate(q_inv, np.tile(frames.gravity_reference(g=9.81), (N, 1))) + body + rng.normal(0, 0.1, (N, 3))
    field = np.tile(frames.magnetic_reference(np.radians(60), magnitude=48.0), (N, 1))
    field[200:230] += [8.0, -5.0, 3.0]  # a magnetic disturbance
    mag = qt.rotate(q_inv, field) + rng.normal(0, 0.5, (N, 3))
    dt = np.full(N, DT) * (1.0 + rng.uniform(-0.05, 0.05, N))
    received = np.ones(N, dtype=bool)
    for start, length in [(5, 2), (62, 1), (80, 3), (140, 7), (205, 30), (262, 2), (300, 12)]:
        received[start:start + length] = False
    acc[100] = np.nan  # a received row whose accelerometer is unusable
    mag[110] = 0.0  # and one whose magnetometer is
    gyr[170] = np.nan  # an unusable gyro row counts as lost
    dt[180] = np.nan  # so does an unusable time step
    return {"gyr": gyr, "acc": acc, "mag": mag, "dt": dt, "received": received}


def run_case(inputs, filt, strategy, overrides):
    est = LossTolerantEstimator(filt, strategy, settings=RecoverySettings(**overrides))
    r = est.run(inputs["gyr"], inputs["acc"], inputs["mag"], dt=inputs["dt"], received=inputs["received"])
    return {f: getattr(r, f) for f in FIELDS}


def write_reference() -> None:
    inputs = make_inputs()
    arrays = {f"input_{k}": v for k, v in inputs.items()}
    for name, filt, strategy, overrides in CASES:
        for f, v in run_case(inputs, filt, strategy, overrides).items():
            arrays[f"{name}/{f}"] = v
    REFERENCE.parent.mkdir(exist_ok=True)
    np.savez_compressed(REFERENCE, **arrays)


@pytest.fixture(scope="module")
def reference():
    with np.load(REFERENCE) as z:
        return {k: z[k] for k in z.files}


@pytest.fixture(scope="module")
def inputs(reference):
    return {k[len("input_"):]: v for k, v in reference.items() if k.startswith("input_")}


def assert_identical(got, reference, name):
    """``got`` equals the record bit for bit, NaNs included."""
    for f in FIELDS:
        want = reference[f"{name}/{f}"]
        assert got[f].dtype == want.dtype and got[f].shape == want.shape, (name, f)
        # Bitwise, NaNs included: the same arithmetic gives the same bits.
        assert np.array_equal(got[f].view(np.uint8), want.view(np.uint8)), f"{name}: {f} differs from the recorded output"


@pytest.mark.parametrize("name, filt, strategy, overrides", CASES, ids=[c[0] for c in CASES])
def test_batch_run_matches_recorded_output(reference, inputs, name, filt, strategy, overrides):
    assert_identical(run_case(inputs, filt, strategy, overrides), reference, name)


@pytest.mark.parametrize("name", ["madgwick-interp+gated-s9g", "ekf-ekf+interp+slerp-s7", "mahony-adaptive-gain+slerp"])
def test_chunked_run_matches_recorded_output(reference, inputs, name):
    """The carry vector makes 3 chunks (gaps cut in the middle) give the recorded batch output."""
    _, filt, strategy, overrides = next(c for c in CASES if c[0] == name)
    est = LossTolerantEstimator(filt, strategy, settings=RecoverySettings(**overrides))
    parts = []
    for sl in (slice(0, 84), slice(84, 215), slice(215, N)):
        r = est.run(inputs["gyr"][sl], inputs["acc"][sl], inputs["mag"][sl], dt=inputs["dt"][sl],
                    received=inputs["received"][sl])
        parts.append({f: getattr(r, f) for f in FIELDS})
    chunked = {f: np.concatenate([p[f] for p in parts]) for f in FIELDS}
    assert_identical(chunked, reference, name)
    batch = run_case(inputs, filt, strategy, overrides)
    for f in FIELDS:
        assert np.array_equal(chunked[f].view(np.uint8), batch[f].view(np.uint8)), f"{name}: chunked {f} differs from the batch run"


def test_reference_cases_exercise_every_branch(reference):
    """The recorded outputs see gaps of several lengths, blends with μ < 1 and gated corrections."""
    lam = reference["madgwick-slerp/lam"]
    assert set(lam[lam > 0]) >= {1, 2, 3, 7, 12, 30}
    mu = reference["madgwick-slerp-rho2-tau3/mu"]
    assert np.any((mu > 0) & (mu < 1))
    # Each strategy changes the output after a gap, so each of its branches is in the record.
    for name in ("madgwick-hold-predict", "madgwick-slerp", "madgwick-dt-stretch", "madgwick-interp",
                 "madgwick-interp-accmag", "madgwick-adaptive-gain", "madgwick-gated-s9g", "ekf-ekf-s7", "ekf-gated-s9g"):
        hold = reference["ekf-hold-s7/q" if name.startswith("ekf") else "madgwick-hold/q"]
        assert not np.array_equal(reference[f"{name}/q"], hold, equal_nan=True), name

def record_cases(names) -> None:
    """Add (or replace) the named cases in the record, computed by this checkout; every other key's bytes kept."""
    with np.load(REFERENCE) as z:
        arrays = {k: z[k] for k in z.files}
    inputs = {k[len("input_"):]: v for k, v in arrays.items() if k.startswith("input_")}
    for name, filt, strategy, overrides in CASES:
        if name in names:
            for f, v in run_case(inputs, filt, strategy, overrides).items():
                arrays[f"{name}/{f}"] = v
    np.savez_compressed(REFERENCE, **arrays)


if __name__ == "__main__":
    if sys.argv[1:2] == ["--write"] and len(sys.argv) == 2:
        write_reference()  # only with the pre-refactor kernel
    elif sys.argv[1:2] == ["--record"] and len(sys.argv) > 2:
        record_cases(sys.argv[2:])  # only for a case whose output changed on purpose (say why in CASES)
    else:
        sys.exit("usage: python tests/test_recovery_reference.py --write | --record CASE...")
    print(f"wrote {REFERENCE}")
