"""Which part of VQF's state after a bridged gap makes ``bridge+fill@vqf`` exceed VQF lossless: per-component oracles.

    nice -n 10 .venv/bin/python benchmarks/vqf_gap_state.py [--trials all] [--seeds 5] [--variants a,b,...] \
        [--gap-velocity-window S]

One process, the real v2 path (``evaluation.packet_v2``), BROAD at 50 Hz,
6-sample packets, ``ge:p=0.028,r=0.25``, VQF with the package's defaults.
Each variant runs ``hybrid.run_bridged`` (the built ``bridge``) with a VQF
filter that, at every gap, right after the bridge set its orientation and
before the first sample after the gap is fused, is given something a
receiver does not have:

* ``built`` — nothing (the built ``bridge+fill@vqf``); ``no-velocity`` — not even
  the built gap-velocity correction (``gap_velocity_window=0``);
* ``lossless-all`` — the lossless run's whole VQF state at that sample;
  ``lossless-all-but-q`` — the same with the bridged orientation put back
  (through ``gyrQuat``); ``lossless-q`` — only the lossless orientation;
* ``lossless-acclp`` / ``-bias`` / ``-rest`` / ``-mag`` — only that group of
  the lossless state (:data:`GROUPS`; the acc low-pass turned into the
  bridged run's gyro frame), the bridged orientation kept;
* ``node-velocity`` — the acc low-pass stepped through the gap with the
  gap's mean specific force in the gyro frame, as the node could send it:
  its specific force integrated in its own frame over the gap (the node's
  orientation), turned into VQF's gyro frame at the gap's end; the velocity
  correction off. ``node-velocity-S``: that integral sent as a cumulative
  value rounded to S mm/s per axis at every packet end (what a wire field
  would carry; the first packet after the gap takes its own share off
  unrounded, as the receiver computes it from its samples);
* ``true-dv`` — the gap's true horizontal velocity change given at the gap's
  end (the built correction's formula with a perfect estimate);
  ``true-dv-late`` — the same through the built path, once the window after
  the gap has been fused.

Reported per BROAD group (mean of per-trial RMSE, each the mean over seeds,
movement mask, as ``eval``): total RMSE over VQF's lossless total with the
built fill (``FILL_PACKETS`` packets) in the gaps, and with the node's own
orientation at every lost sample (``true-node``: no interpolation error, so
what is left over lossless is the filter state).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np

from wsnmocap import metrics
from wsnmocap import quaternion as qt
from wsnmocap.evaluation.packet_v2 import v2_trial
from wsnmocap.evaluation.runner import loss_seed
from wsnmocap.evaluation.trials import group_order, load, resolve_trials
from wsnmocap.filters.vqf import VQFFilter
from wsnmocap.hybrid import LossTolerantEstimator, run_bridged
from wsnmocap.loss import inject
from wsnmocap.node import node_stream
from wsnmocap.node.ranges import EVAL_FULL_SCALE

sys.path.insert(0, str(Path(__file__).resolve().parent))
from v2_fill import PROFILE, P, VARIANTS as FILLS, _apply, _gaps  # noqa: E402  (one home for the fills)

#: VQF state entries by what they belong to (``vqf.VQF().state`` keys).
GROUPS = {
    "acclp": ("accLpState", "lastAccLp"),
    "bias": ("bias", "biasP", "motionBiasEstRLpState", "motionBiasEstBiasLpState"),
    "rest": ("restDetected", "restLastSquaredDeviations", "restT", "restLastGyrLp", "restGyrLpState",
             "restLastAccLp", "restAccLpState"),
    "mag": ("magDistDetected", "kMagInit", "lastMagDisAngle", "lastMagCorrAngularRate", "magRefNorm", "magRefDip",
            "magUndisturbedT", "magRejectT", "magCandidateNorm", "magCandidateDip", "magCandidateT", "magNormDip",
            "magNormDipLpState"),
}
VARIANTS = ("built", "no-velocity", "lossless-all", "lossless-all-but-q", "lossless-q", "lossless-acclp",
            "lossless-bias", "lossless-rest", "lossless-mag", "node-velocity", "node-velocity-10", "node-velocity-50",
            "node-velocity-100", "true-dv", "true-dv-late")
GRAVITY = 9.81


@dataclasses.dataclass
class Truth:
    """What the oracles know of one trial and loss pattern: gap sample ranges, lossless states at their ends."""

    gaps: list          # (first lost sample, first sample after the gap), in the bridge's order
    states: list        # the lossless VQF state right before each gap's first received sample
    acc: np.ndarray     # (N, 3) m/s², sensor frame
    quat_ref: np.ndarray  # (N, 4) reference orientation, scalar first, sensor → ENU
    node_q: np.ndarray  # (N, 4) the node's orientation (node frame)
    node_v: np.ndarray  # (N + 1, 3) m/s, the node's specific force integrated in its frame up to each sample


class OracleVQF(VQFFilter):
    """VQF whose bridged gaps get one of :data:`VARIANTS`' oracles (the bridge's orientation setter is the hook)."""

    def __init__(self, variant: str, truth: Truth, **kw):
        super().__init__(**kw)
        self.variant, self.truth, self.gap = variant, truth, -1

    @VQFFilter.q.setter
    def q(self, value):
        VQFFilter.q.fset(self, value)
        self.gap += 1
        v = self.variant
        if v.startswith("lossless-"):
            self._lossless(v[len("lossless-"):])
        elif v.startswith("node-velocity"):
            self.give_missed_specific_force(self._node_velocity(float(v.split("-")[2]) * 1e-3 if v.count("-") == 2 else 0.0),
                                            self._lost())
        elif v == "true-dv":
            super().give_missed_velocity(self._true_dv(), self._lost(), 0)
        if v.startswith(("lossless-all", "lossless-acclp", "node-velocity", "true-dv")) and v != "true-dv-late":
            self.orientation_given = False  # the built velocity correction would come on top

    def give_missed_velocity(self, dv, lost: int, after: int) -> bool:
        # Called for the last gap bridged (the bridge runs whole packets: a gap's velocity is given before the next).
        return super().give_missed_velocity(self._true_dv() if self.variant == "true-dv-late" else dv, lost, after)

    def _lost(self) -> int:
        s0, s1 = self.truth.gaps[self.gap]
        return s1 - s0

    def _lossless(self, what: str) -> None:
        st_l, st = self.truth.states[self.gap], self.vqf.state
        q_bridged = self._q_enu().copy()
        if what == "q":
            heading = qt.from_rotvec(np.array([0.0, 0.0, float(st_l["delta"])]))
            self._set_q_enu(qt.normalize(qt.multiply(heading, qt.multiply(st_l["accQuat"], st_l["gyrQuat"]))))
            return
        if what.startswith("all"):
            self.vqf.state = st_l
            if what == "all":
                return
        else:
            # Vectors of the lossless gyro frame into this run's: both gyro quaternions map the same sensor.
            to_here = qt.multiply(np.asarray(st["gyrQuat"]), qt.conjugate(np.asarray(st_l["gyrQuat"])))
            for k in GROUPS[what]:
                x = np.array(st_l[k], dtype=np.float64)
                if k == "accLpState":
                    x = qt.rotate(to_here, x.reshape(3, 2).T).T.reshape(-1)
                elif k == "lastAccLp":
                    x = qt.rotate(to_here, x)
                st[k] = x if x.shape else float(x)
            self.vqf.state = st
        self._set_q_enu(q_bridged)

    def _node_velocity(self, step: float) -> np.ndarray:
        """The gap's specific force integral (m/s, ENU) from the node's cumulative one (rounded to ``step`` m/s)."""
        s0, s1 = self.truth.gaps[self.gap]
        v = self.truth.node_v
        e = min(s1 + P, v.shape[0] - 1)
        r = (lambda x: np.round(x / step) * step) if step else (lambda x: x)
        dv_node = r(v[e]) - (v[e] - v[s1]) - r(v[s0])
        # Node frame → earth: the bridged orientation and the node's describe the gap's last sample.
        return qt.rotate(qt.multiply(self._q_enu(), qt.conjugate(self.truth.node_q[s1 - 1])), dv_node)

    def _true_dv(self) -> np.ndarray:
        """The gap's horizontal velocity change (m/s) from the reference orientation, in VQF's 6D earth frame."""
        s0, s1 = self.truth.gaps[self.gap]
        q_ref, acc = self.truth.quat_ref[s0:s1], self.truth.acc[s0:s1]
        ok = np.all(np.isfinite(q_ref), axis=1)
        if not ok.any():
            return np.zeros(3)
        dv = (qt.rotate(q_ref[ok], acc[ok]).mean(axis=0) - [0.0, 0.0, GRAVITY]) * (s1 - s0) * self.ts
        dv[2] = 0.0
        return qt.rotate(qt.from_rotvec(np.array([0.0, 0.0, -float(self.vqf.state["delta"])])), dv)


def lossless_states(f: VQFFilter, tr, gaps) -> tuple[np.ndarray, list]:
    """The lossless VQF run's output (N, 4) and its state right before each gap's first received sample."""
    out, states, pos = [], [], 0
    for _, s1 in gaps:
        out.append(f.run(tr.gyr[pos:s1], tr.acc[pos:s1], tr.mag[pos:s1], dt=f.ts).q)
        states.append(f.vqf_state)
        pos = s1
    out.append(f.run(tr.gyr[pos:], tr.acc[pos:], tr.mag[pos:], dt=f.ts).q)
    return np.concatenate(out), states


def bridge_gaps(rec_pk) -> list:
    """(first lost sample, first received sample after) of every gap the bridge bridges (one after a received packet)."""
    starts = np.flatnonzero(rec_pk[1:] & ~rec_pk[:-1]) + 1
    first = int(np.argmax(rec_pk)) if rec_pk.any() else rec_pk.size
    out = []
    for k in starts[starts > first]:
        j = k - 1
        while not rec_pk[j]:
            j -= 1
        out.append(((j + 1) * P, int(k) * P))
    return out


def one_trial(src, variants, seeds, window: float | None = None) -> tuple[dict, float]:
    """Per variant: mean over seeds of (total° with the built fill, total° with the node's orientation in the gaps)."""
    v2 = v2_trial(src, 50.0, P)
    tr, native, full = v2.trial, src.read(), load(src, 50.0)
    ns = node_stream(native.gyr, float(native.rate), float(full.rate), full.acc, full.mag, EVAL_FULL_SCALE)
    n, dt, mask = len(tr.gyr), 1.0 / float(tr.rate), np.asarray(tr.movement, dtype=bool)
    rows = {v: [] for v in variants}
    lossless = []
    for seed in seeds:
        rec_pk = inject(n, PROFILE, seed=loss_seed(seed, src.name, PROFILE), samples_per_packet=P).sample_received
        rec_pk = rec_pk.reshape(-1, P).all(axis=1)
        pk = dataclasses.replace(v2.packets, received=rec_pk)
        gaps = bridge_gaps(rec_pk)
        q_ll, states = lossless_states(VQFFilter(dt), tr, gaps)
        lossless.append(metrics.rmse_deg(metrics.orientation_error(q_ll, tr.quat_ref).total, mask))
        node_v = np.concatenate([np.zeros((1, 3)), np.cumsum(qt.rotate(ns.q[:n], tr.acc) * dt, axis=0)])
        truth = Truth(gaps, states, tr.acc, tr.quat_ref, ns.q[:n], node_v)
        ctx = {"packets": pk, "gyr": tr.gyr, "dt": dt, "rec_pk": rec_pk, "node_q": ns.q[:n]}
        for v in variants:
            opts = {} if window is None else {"gap_velocity_window": window}
            f = OracleVQF(v, truth, ts=dt, **({"gap_velocity_window": 0.0} if v == "no-velocity" else opts))
            res, _ = run_bridged(LossTolerantEstimator(f, "hold"), tr.gyr, tr.acc, tr.mag, dt, pk, P)
            assert f.gap + 1 == len(gaps), (src.name, v, f.gap + 1, len(gaps))
            fill_gaps = _gaps(rec_pk, res.q)
            rows[v].append([metrics.rmse_deg(metrics.orientation_error(_apply(ctx, res.q, fill_gaps, FILLS[k]),
                                                                       tr.quat_ref).total, mask)
                            for k in ("fill4", "true-node")])
    return {v: np.mean(r, axis=0) for v, r in rows.items()}, float(np.mean(lossless))


def print_table(per: dict, variants) -> None:
    """Markdown rows per BROAD group (``trials.json``'s order): lossless°, then each variant's two ratios."""
    present = {g for gs, _, _ in per.values() for g in gs}
    print("| group | lossless° | " + " | ".join(variants) + " |")
    print("|:---|---:|" + "---:|" * len(variants))
    for grp in [g for g in group_order() if g in present]:
        mem = [v for v in per.values() if grp in v[0]]
        ll = np.mean([m[2] for m in mem])
        cells = [np.mean([m[1][v] for m in mem], axis=0) / ll for v in variants]
        print(f"| {grp} | {ll:.2f} | " + " | ".join(f"{c[0]:.3f} ({c[1]:.3f})" for c in cells) + " |")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--trials", default="all")
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--gap-velocity-window", type=float, default=None, help="s; VQF's setting (default: its own)")
    a = ap.parse_args()
    variants = a.variants.split(",")
    bad = sorted(set(variants) - set(VARIANTS))
    if bad:
        ap.error(f"unknown variants {bad}; choose from {', '.join(VARIANTS)}")
    per, t0 = {}, time.time()
    for src in resolve_trials(a.trials):
        r, ll = one_trial(src, variants, range(a.seeds), a.gap_velocity_window)
        per[src.name] = (src.groups, r, ll)
        print(f"{src.name:38s} lossless {ll:5.2f} | " + " ".join(f"{v} {x[0]:.2f}/{x[1]:.2f}" for v, x in r.items()),
              flush=True)
    print(f"\ntotal over VQF lossless, built fill (node's orientation in the gaps); {a.seeds} seeds, {PROFILE}")
    print_table(per, variants)
    print(f"elapsed {time.time() - t0:.0f} s")


if __name__ == "__main__":
    main()
