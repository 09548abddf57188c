"""Mutation review (session 7) of the carried-magnet removal's noise estimate (offline/magnet.py).

The noise of ``|mag|`` is the median over the samples of the smallest of three deviations: the reading's own and
its two candidates' (without the forward / backward estimate of the magnet). Leaving the reading's own deviation
out of that minimum left the suite green (session 6's review, a gap it named). Here the two estimates are given
(``carried_field`` replaced), so the rule of the module docstring has a known answer: the samples it changes and
the values they get. µT, sensor frame.
"""

import numpy as np

from wsnmocap.offline import magnet


def _with_norms(directions, norms):
    return directions * np.asarray(norms, dtype=np.float64)[:, None]


def _scene(n=101, special=(7, 30, 55, 80, 99)):
    """Readings near the earth's 50 µT (own deviation 0.1) whose two candidates are 1 µT off (one high, one low),
    and a few samples whose reading is 1.5 µT off and whose forward candidate is 0.8 µT off: a real gain of 0.7,
    more than the 0.1 of noise but less than the candidates' 1.0."""
    rng = np.random.default_rng(3)
    u = rng.normal(size=(n, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    v = rng.normal(size=(n, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    sign = np.where(np.arange(n) % 2 == 0, 1.0, -1.0)
    raw = 50.0 + 0.1 * sign
    fwd_c = 50.0 + 1.0 * sign
    bwd_c = 50.0 - 1.0 * sign
    s = np.array(special)
    raw[s] = 50.0 + 1.5 * sign[s]
    fwd_c[s] = 50.0 + 0.8 * sign[s]
    bwd_c[s] = 50.0 - 1.3 * sign[s]
    mag = _with_norms(u, raw)
    cand_f = _with_norms(v, fwd_c)
    cand_b = _with_norms(-v, bwd_c)
    return mag, cand_f, cand_b, s


def test_the_noise_is_the_median_smallest_of_the_three_deviations_own_reading_included(monkeypatch):
    mag, cand_f, cand_b, special = _scene()
    n = len(mag)
    monkeypatch.setattr(magnet, "carried_field", lambda *a, **k: (mag - cand_f, mag - cand_b))
    out, changed = magnet.without_carried_magnet(np.zeros((n, 3)), mag, np.full(n, 0.01), np.ones(n, bool), 5.0, 1.0)
    # Candidates' norms pool symmetrically about 50 µT (the reference); the noise is then the readings' own 0.1 µT,
    # so exactly the samples whose forward candidate is 0.7 µT nearer change, and take that candidate.
    assert np.flatnonzero(changed).tolist() == special.tolist()
    np.testing.assert_allclose(out[special], cand_f[special], rtol=0, atol=1e-12)  # mag − (mag − c)
    keep = np.setdiff1d(np.arange(n), special)
    np.testing.assert_array_equal(out[keep], mag[keep])


def test_a_gain_below_the_noise_changes_nothing(monkeypatch):
    """The same scene with the readings' own deviation 0.75 µT: the 0.7 µT gains are within the noise."""
    mag, cand_f, cand_b, special = _scene()
    n = len(mag)
    sign = np.where(np.arange(n) % 2 == 0, 1.0, -1.0)
    keep = np.setdiff1d(np.arange(n), special)
    norm = np.linalg.norm(mag, axis=1)
    norm[keep] = 50.0 + 0.75 * sign[keep]
    mag2 = mag / np.linalg.norm(mag, axis=1, keepdims=True) * norm[:, None]
    monkeypatch.setattr(magnet, "carried_field", lambda *a, **k: (mag2 - cand_f, mag2 - cand_b))
    out, changed = magnet.without_carried_magnet(np.zeros((n, 3)), mag2, np.full(n, 0.01), np.ones(n, bool), 5.0, 1.0)
    assert not changed.any()
    np.testing.assert_array_equal(out, mag2)
