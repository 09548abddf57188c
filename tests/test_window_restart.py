"""The window's TRIAD restart skips work by two lower bounds on TRIAD's cost; its choice must stay the full rule's.

``_restart_from_triad`` moves δ to TRIAD of the two mean directions when TRIAD's MAP cost is lower. It
skips TRIAD altogether when δ costs less than a lower bound of TRIAD's prior term (``_triad_prior_bound``:
TRIAD turns ua onto up, so its rotation vector's tilt part is at least 2 sin(α/2), α the angle between them),
skips TRIAD's logarithm when δ costs no more than four times its quaternion's vector part's prior term (an
angle is no less than its sine), and skips rotating by TRIAD when δ costs no more than TRIAD's prior
term. Here every case is also decided by the full rule (TRIAD, both costs, the lower one wins), computed
with the module's own cost and rotation, and the two must agree exactly, on cases built so that both
shortcuts are taken many times (δ near TRIAD, strong and weak priors and weights).
"""

import numpy as np

from wsnmocap.hybrid import window as W


def _unit(v):
    return v / np.linalg.norm(v)


def _full_rule(d, i_t, i_h, ua, wa, use_m, um, north, wm):
    """TRIAD, both costs, the cheaper start: (δ, mean directions rotated by it)."""
    t = W._log_s(*W._triad_s(ua, use_m, um))
    ta, tm = W._rotated(*t, ua, use_m, um)
    da, dm = W._rotated(*d, ua, use_m, um)
    if W._cost(*t, i_t, i_h, ta, wa, use_m, tm, north, wm) < W._cost(*d, i_t, i_h, da, wa, use_m, dm, north, wm):
        return t, ta, tm
    return d, da, dm


def _cases(n, seed):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        tilt = rng.choice([1e-9, 1e-5, 1e-3, 0.05, 0.5, 2.0, 3.1])  # angle of ua from up, rad
        axis = _unit(np.array([*rng.normal(size=2), 0.0]))
        ua = np.cos(tilt) * np.array([0.0, 0.0, 1.0]) + np.sin(tilt) * np.cross(axis, [0.0, 0.0, 1.0])
        dip = rng.uniform(-1.2, 1.2)
        north = (0.0, np.cos(dip), -np.sin(dip))
        um = _unit(np.array(north) + rng.normal(0.0, rng.choice([1e-4, 0.05, 0.5]), 3))
        use_m = bool(rng.random() < 0.8)
        p_t, p_h = 10.0 ** rng.uniform(-6, 1, 2)
        wa, wm = 10.0 ** rng.uniform(-4, 6, 2)
        t = np.array(W._log_s(*W._triad_s(tuple(ua), use_m, tuple(um))))
        # δ near TRIAD (where the bounds decide) or anywhere.
        d = t * rng.uniform(0.0, 1.2) + rng.normal(0.0, rng.choice([0.0, 1e-6, 1e-3, 0.1, 1.0]), 3)
        yield tuple(d), 1.0 / p_t, 1.0 / p_h, tuple(ua), wa, use_m, tuple(um), north, wm  # the prior's precisions


def test_the_shortcuts_choose_what_the_full_rule_chooses():
    skipped_triad = skipped_log = skipped_rotation = moved = 0
    for d, i_t, i_h, ua, wa, use_m, um, north, wm in _cases(4000, seed=3):
        wc = np.zeros(W.W_SIZE)
        wc[W.W_D:W.W_D + 3] = d
        ra, rm = W._restart_from_triad(wc, i_t, i_h, ua, wa, use_m, um, north, wm)
        want_d, want_a, want_m = _full_rule(d, i_t, i_h, ua, wa, use_m, um, north, wm)
        assert tuple(wc[W.W_D:W.W_D + 3]) == tuple(want_d)
        assert ra == want_a and rm == want_m
        # Which path was taken (the same tests as the kernel's), so the check above is not vacuous.
        da, dm = W._rotated(*d, ua, use_m, um)
        j_d = W._cost(*d, i_t, i_h, da, wa, use_m, dm, north, wm)
        t = W._log_s(*W._triad_s(ua, use_m, um))
        v = W._triad_s(ua, use_m, um)[1:]
        if j_d < W._triad_prior_bound(ua, i_t, i_h):
            skipped_triad += 1
        elif not 4.0 * (1.0 - 1e-10) * ((v[0] ** 2 + v[1] ** 2) * i_t + v[2] ** 2 * i_h) < j_d:
            skipped_log += 1
        elif not ((t[0] ** 2 + t[1] ** 2) * i_t + t[2] ** 2 * i_h < j_d):
            skipped_rotation += 1
        moved += tuple(want_d) != tuple(d)
    assert skipped_triad > 50 and skipped_log > 300 and skipped_rotation > 30 and moved > 300, (
        skipped_triad, skipped_log, skipped_rotation, moved)


def _triad_prior(ua, um, use_m, p_t, p_h):
    t = W._log_s(*W._triad_s(ua, use_m, um))
    return (t[0] ** 2 + t[1] ** 2) / p_t + t[2] ** 2 / p_h


def test_the_triad_bound_is_below_triads_prior_and_tight_without_a_heading_turn():
    rng = np.random.default_rng(11)
    ratios = []
    for _ in range(4000):
        # Tilts from 1e-12 rad to upside down, both branches of the bound and the half-turn fallback.
        tilt = 10.0 ** rng.uniform(-12, np.log10(np.pi))
        axis = _unit(np.array([*rng.normal(size=2), 0.0]))
        ua = tuple(np.cos(tilt) * np.array([0.0, 0.0, 1.0]) + np.sin(tilt) * np.cross(axis, [0.0, 0.0, 1.0]))
        um = tuple(_unit(rng.normal(size=3)))
        use_m = bool(rng.random() < 0.7)
        p_t, p_h = 10.0 ** rng.uniform(-12, 2, 2)
        bound = W._triad_prior_bound(ua, 1.0 / p_t, 1.0 / p_h)
        assert 0.0 <= bound <= _triad_prior(ua, um, use_m, p_t, p_h), (tilt, use_m, p_t, p_h)
        if not use_m and 1e-6 < tilt < 0.1:
            # No heading turn: TRIAD's prior is |t_xy|²/p_t with |t_xy| = α, and the bound 4 sin²(α/2)/p_t.
            ratios.append(bound / _triad_prior(ua, um, use_m, p_t, p_h))
    assert len(ratios) > 300 and min(ratios) > 0.997, (len(ratios), min(ratios))
