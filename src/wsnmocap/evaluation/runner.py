"""Evaluation cells: one method on one trial under one loss realisation, and how they are run.

A *cell* is (trial, method, loss profile, seed, rate, samples per packet). It
is computed by :func:`run_cell`: draw the loss, run the method through it,
score the output against the optical ground truth with
:func:`wsnmocap.metrics.summarize` (RMSE over the trial's ``movement``
samples, NaN truth skipped; recovery judged against the same filter run
without loss), and average the error around loss events. Every cell has a
key (:attr:`Cell.key`): a SHA-256 of everything its numbers depend on, so a
store of finished cells can be resumed safely.

Seed derivation
---------------
The loss of a cell is drawn from
``numpy.random.SeedSequence(entropy=seed, spawn_key=(word(trial), word(profile)))``
(:func:`loss_seed`), where ``word(text)`` is the first 8 bytes of
``sha256(text)`` read as a little-endian unsigned integer and ``profile`` is
the canonical profile string. It depends on the seed, the trial name and the
profile only — not on the strategy or its parameters — so every strategy (and
every sweep grid point) sees exactly the same lost packets, and the same
command gives the same numbers on any machine and any number of workers.

Quaternions are Hamilton, scalar first ``[w, x, y, z]``, sensor→ENU.
"""

from __future__ import annotations

import hashlib
import json
import math
import re
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import metrics
from ..arrays import check_int
from ..loss import inject, parse_profile
from ..hybrid.strategy import BRIDGE, parse_strategy
from ..offline import smooth
from .bounds import run_bound
from .methods import Method
from .packet_v2 import PACKET_FORMATS, run_v2, v2_trial
from .trials import TrialSource, load, rate_key

__all__ = [
    "FORMAT",
    "EvalOptions",
    "Cell",
    "Task",
    "loss_seed",
    "parse_profiles",
    "parse_seeds",
    "plan_cells",
    "make_tasks",
    "run_cell",
    "run_task",
    "code_identity",
    "record_key",
]

#: Version of the cell record layout; part of every key.
FORMAT = 1

# Modules whose source decides the numbers of a cell: changing any of them
# changes every key, so a resumed run never mixes results of different code.
_NUMERIC_SOURCES = (
    "quaternion.py", "frames.py", "metrics", "resample.py", "estimators", "filters", "hybrid", "loss", "io",
    "evaluation/runner.py", "evaluation/methods.py", "evaluation/trials.py", "evaluation/packet_v2.py", "node",
    "evaluation/bounds.py", "offline",
)

_CODE_ID: str | None = None


def code_identity() -> str:
    """SHA-256 (hex) of the source files that determine a cell's numbers (computed once per process)."""
    global _CODE_ID
    if _CODE_ID is None:
        root = Path(__file__).resolve().parent.parent
        h = hashlib.sha256()
        for rel in _NUMERIC_SOURCES:
            p = root / rel
            files = sorted(p.rglob("*.py")) if p.is_dir() else ([p] if p.is_file() else [])
            for f in files:
                h.update(str(f.relative_to(root)).encode())
                h.update(f.read_bytes())
        _CODE_ID = h.hexdigest()
    return _CODE_ID


def _word(text: str) -> int:
    return int.from_bytes(hashlib.sha256(text.encode("utf-8")).digest()[:8], "little")


def loss_seed(seed: int, trial: str, profile: str) -> np.random.SeedSequence:
    """The seed sequence of the loss drawn for (``seed``, ``trial`` name, canonical ``profile``).

    See the module docstring; independent of the strategy by construction.
    """
    seed = check_int(seed, "seed", lo=0)
    return np.random.SeedSequence(entropy=seed, spawn_key=(_word(str(trial)), _word(str(profile))))


_PROFILE_START = re.compile(r"^\s*([A-Za-z_-]+)\s*(:|$)")


def parse_profiles(texts) -> list[str]:
    """Canonical profile strings from ``;``-separated text(s) (a string or a list of strings).

    A ``;`` starts a new profile only when what follows begins with a model
    name (``none``, ``ge:``, ...), so list values inside one profile
    (``burst:at=80;400,packets=4;4``) stay together. Duplicates are dropped.
    Raises ``ValueError`` naming the bad profile.
    """
    if isinstance(texts, str):
        texts = [texts]
    out: list[str] = []
    for text in texts:
        parts: list[str] = []
        for piece in str(text).split(";"):
            if parts and _PROFILE_START.match(piece) is None:
                parts[-1] += ";" + piece
            else:
                parts.append(piece)
        for p in parts:
            if not p.strip():
                continue
            try:
                canon = parse_profile(p.strip()).to_string()
            except ValueError as exc:
                raise ValueError(str(exc)) from None
            if canon not in out:
                out.append(canon)
    if not out:
        raise ValueError("no loss profile given, e.g. 'none;ge:p=0.028,r=0.25'")
    return out


def parse_seeds(value) -> list[int]:
    """Seeds from ``N`` (seeds ``0 .. N-1``), ``a,b,c`` (those seeds) or ``a-b`` (``a .. b`` inclusive).

    A list/tuple of integers is taken as the seeds themselves.
    """
    if isinstance(value, (list, tuple)):
        seeds = list(value)
    else:
        text = str(value).strip()
        try:
            if "," in text:
                seeds = [int(s) for s in text.split(",") if s.strip()]
            elif "-" in text.lstrip("-"):
                a, b = text.split("-", 1)
                seeds = list(range(int(a), int(b) + 1))
            else:
                n = int(text)
                if n < 1:
                    raise ValueError(f"seeds: a count must be >= 1, got {n}")
                seeds = list(range(n))
        except ValueError as exc:
            if "seeds" in str(exc):
                raise
            raise ValueError(f"seeds must be N, a comma list or a range a-b of integers >= 0, got {value!r}") from None
    seeds = list(dict.fromkeys(check_int(s, "seeds", lo=0) for s in seeds))
    if not seeds:
        raise ValueError(f"no seed in {value!r}")
    return seeds


@dataclass(frozen=True)
class EvalOptions:
    """How a cell is scored.

    window : float, s
        Post-gap window after each gap (post-gap RMSE, recovery).
    tolerance_deg : float, deg
        Recovered when the error stays within this of the lossless run's error.
    curve_pre, curve_post : float, s
        The event-aligned error curve spans ``[-curve_pre, curve_post)`` around
        each gap's first received sample.
    """

    window: float = 2.0
    tolerance_deg: float = 2.0
    curve_pre: float = 0.75
    curve_post: float = 2.0

    def __post_init__(self):
        for name in ("window", "curve_post"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a positive number of seconds, got {v}")
        for name in ("tolerance_deg", "curve_pre"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be a number >= 0, got {v}")

    def to_dict(self) -> dict:
        return {"window": self.window, "tolerance_deg": self.tolerance_deg,
                "curve_pre": self.curve_pre, "curve_post": self.curve_post}


@dataclass(frozen=True, eq=False)
class Cell:
    """One evaluation run: ``method`` on ``trial`` under ``profile`` drawn with ``seed``."""

    trial: TrialSource
    method: Method
    profile: str
    seed: int
    rate: object = 50.0
    samples_per_packet: int = 6
    options: EvalOptions = EvalOptions()
    code: str = ""
    packet_format: str = "v1"

    def identity(self) -> dict:
        """Everything the cell's numbers depend on (the key is its hash)."""
        m = self.method.to_dict()
        m.pop("label")
        m.pop("point")
        # v1 keys stay as they were before v2 existed, so stored v1 cells are reused.
        v2 = {"packet_format": self.packet_format} if self.packet_format != "v1" else {}
        return {
            **v2,
            "format": FORMAT,
            "code": self.code or code_identity(),
            "trial": self.trial.name,
            "data": self.trial.identity,
            "method": m,
            "profile": self.profile,
            "seed": int(self.seed),
            "rate": rate_key(self.rate),
            "samples_per_packet": int(self.samples_per_packet),
            "options": self.options.to_dict(),
        }

    @property
    def key(self) -> str:
        """SHA-256 (hex, 32 characters) of :meth:`identity`."""
        return record_key(self.identity())

    def describe(self) -> dict:
        """Presentation fields of the cell's record (label, groups, parameters)."""
        m = self.method.to_dict()
        return {
            "key": self.key,
            "trial": self.trial.name,
            "groups": list(self.trial.groups),
            "label": m["label"],
            "strategy": m["strategy"],
            "filter": m["filter"],
            "filter_options": m["filter_options"],
            "settings": m["settings"],
            "single_frame": m["single_frame"],
            "point": m["point"],
            "profile": self.profile,
            "seed": int(self.seed),
            "rate": rate_key(self.rate),
            "samples_per_packet": int(self.samples_per_packet),
            "packet_format": self.packet_format,
        }


def record_key(identity: dict) -> str:
    """Key of a cell identity: SHA-256 of its canonical JSON, first 32 hex digits."""
    text = json.dumps(identity, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:32]


def plan_cells(sources, methods, profiles, seeds, *, rate=50.0, samples_per_packet: int = 6,
               options: EvalOptions | None = None, packet_format: str = "v1") -> list[Cell]:
    """Every cell of trials × profiles × seeds × methods, in that nesting order.

    ``packet_format`` ``"v2"`` runs every cell through the real v2 path
    (:mod:`wsnmocap.evaluation.packet_v2`); ``bridge`` strategies need it.
    """
    if packet_format not in PACKET_FORMATS:
        raise ValueError(f"packet_format must be one of {', '.join(PACKET_FORMATS)}, got {packet_format!r}")
    for m in methods:
        if m.kind == "causal" and parse_strategy(m.strategy) & BRIDGE and packet_format != "v2":
            raise ValueError(f"strategy {m.strategy!r} needs the node's orientation: use packet_format 'v2'")
        if (m.history_spans or m.history_exp_bits is not None) and packet_format != "v2":
            raise ValueError(f"{m.label!r}: history_spans / history_exp_bits are the v2 history layout: use packet_format 'v2'")
    check_int(samples_per_packet, "samples_per_packet", lo=1)
    opts = options or EvalOptions()
    code = code_identity()
    cells = []
    for src in sources:
        if not isinstance(src, TrialSource):
            src = TrialSource.from_trial(src)
        for prof in profiles:
            for seed in seeds:
                for m in methods:
                    cells.append(Cell(src, m, prof, int(seed), rate, int(samples_per_packet), opts, code, packet_format))
    return cells


@dataclass(frozen=True, eq=False)
class Task:
    """A batch of cells sharing one trial and rate: the unit sent to a worker."""

    source: TrialSource
    rate: object
    cells: tuple
    code: str


def make_tasks(cells) -> list[Task]:
    """Cells batched per (trial, profile, seed), so a worker draws each loss once and reuses its trial."""
    groups: dict = {}
    for c in cells:
        groups.setdefault((c.trial.identity, c.trial.name, rate_key(c.rate), c.profile, c.seed), []).append(c)
    return [Task(v[0].trial, v[0].rate, tuple(v), v[0].code) for v in groups.values()]


# Per-process cache of lossless runs: (data identity, rate, filter, options) -> error arrays.
_LOSSLESS: dict = {}
_LOSSLESS_MAX = 16


def _lossless(cell: Cell, trial):
    key = (cell.trial.identity, rate_key(cell.rate), cell.packet_format, cell.samples_per_packet, cell.method.lossless_key())
    hit = _LOSSLESS.get(key)
    if hit is None:
        est = cell.method.replace(strategy="hold", settings=cell.method.settings).build()
        q = est.run(trial.gyr, trial.acc, trial.mag, dt=1.0 / trial.rate).q
        hit = (q, metrics.orientation_error(q, trial.quat_ref))
        if len(_LOSSLESS) >= _LOSSLESS_MAX:
            _LOSSLESS.pop(next(iter(_LOSSLESS)))
        _LOSSLESS[key] = hit
    return hit


def _num(x):
    """JSON-safe float: NaN/inf become None."""
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def _event_curve(err_deg, err_ll_deg, events, n, rate, opts: EvalOptions) -> dict:
    """Sums and counts of the error at each offset from every gap's first received sample."""
    pre = int(round(opts.curve_pre * rate))
    post = max(1, int(round(opts.curve_post * rate)))
    offsets = np.arange(-pre, post)
    s = np.zeros(offsets.size)
    s_ll = np.zeros(offsets.size)
    cnt = np.zeros(offsets.size, dtype=np.int64)
    evs = metrics.as_loss_events(events)
    both = np.isfinite(err_deg) & np.isfinite(err_ll_deg)
    for k, ev in enumerate(evs):
        if ev.end >= n:
            continue
        idx = ev.end + offsets
        ok = (idx >= 0) & (idx < n)
        if k + 1 < len(evs):
            # Stop at the next gap, as the post-gap windows do.
            ok &= ~((offsets >= 0) & (idx >= evs[k + 1].start))
        ok[ok] &= both[idx[ok]]
        s[ok] += err_deg[idx[ok]]
        s_ll[ok] += err_ll_deg[idx[ok]]
        cnt[ok] += 1
    return {"dt": 1.0 / rate, "pre": pre, "sum": s.tolist(), "lossless_sum": s_ll.tolist(), "count": cnt.tolist()}


def _estimate(cell: Cell, trial, received, q_lossless) -> np.ndarray:
    """The orientation (N, 4) the cell's row produces: a causal run, a bound, or the offline smoother."""
    m = cell.method
    dt = 1.0 / float(trial.rate)
    if m.kind == "bound":
        return run_bound(m.strategy, m.build(), trial, received, q_lossless)
    if m.kind == "offline":
        return smooth(m.build().filter, trial.gyr, trial.acc, trial.mag, dt, received).q
    return m.build().run(trial.gyr, trial.acc, trial.mag, dt=dt, received=received).q


def run_cell(cell: Cell, trial) -> dict:
    """Compute one cell on ``trial`` (already at the cell's rate); returns its result record.

    The record holds :meth:`Cell.describe`, every :class:`~wsnmocap.metrics.RunSummary`
    field (degrees, seconds; NaN as ``None``), the lossless run's RMSEs
    (``lossless_*``), the measured loss (``loss_rate`` in packets,
    ``n_lost_samples``), the event-aligned error sums (``curve``) and the
    compute time ``elapsed_s``.
    """
    t0 = time.perf_counter()
    v2 = None
    if cell.packet_format == "v2":
        v2 = v2_trial(cell.trial, cell.rate, cell.samples_per_packet, *cell.method.history_layout())
        trial = v2.trial
    n = len(trial.gyr)
    rate = float(trial.rate)
    dt = 1.0 / rate
    loss = inject(n, cell.profile, seed=loss_seed(cell.seed, cell.trial.name, cell.profile),
                  samples_per_packet=cell.samples_per_packet)
    q_ll, err_ll = _lossless(cell, trial)
    extra = {}
    if v2 is None or cell.method.kind != "causal":
        # Bounds and the offline smoother run on the (decoded) samples of the received packets.
        q_est = _estimate(cell, trial, loss.sample_received, q_ll)
    else:
        res, counts = run_v2(cell.method, v2, loss.sample_received, cell.samples_per_packet)
        q_est = res.q
        extra = {"n_saturated": v2.n_saturated, "native_saturated": v2.native_saturated, "bridge": counts}
    mask = np.asarray(trial.movement, dtype=bool)
    opts = cell.options
    summary = metrics.summarize(
        cell.method.label, q_est, trial.quat_ref, dt, events=loss.events, in_gap=~loss.sample_received,
        q_lossless=q_ll, mask=mask, window=opts.window, tolerance_deg=opts.tolerance_deg,
    )
    rec = cell.describe()
    d = summary.to_dict()
    d.pop("name")
    rec.update({k: (_num(v) if isinstance(v, float) else v) for k, v in d.items()})
    post_ll = math.nan
    if loss.events:
        post_ll = metrics.rmse_deg(err_ll.total, metrics.post_gap_mask(loss.events, n, rate, opts.window) & mask)
    rec.update({
        "lossless_total_rmse_deg": _num(metrics.rmse_deg(err_ll.total, mask)),
        "lossless_heading_rmse_deg": _num(metrics.rmse_deg(err_ll.heading, mask)),
        "lossless_inclination_rmse_deg": _num(metrics.rmse_deg(err_ll.inclination, mask)),
        "lossless_post_gap_rmse_deg": _num(post_ll),
        "loss_rate": _num(loss.statistics.loss_rate),
        "n_lost_samples": int(np.count_nonzero(~loss.sample_received)),
        "n_samples": int(n),
        **extra,
    })
    err = metrics.orientation_error(q_est, trial.quat_ref).total
    err_deg = np.where(mask, np.degrees(err), np.nan)
    err_ll_deg = np.where(mask, np.degrees(err_ll.total), np.nan)
    rec["curve"] = _event_curve(err_deg, err_ll_deg, loss.events, n, rate, opts)
    rec["elapsed_s"] = time.perf_counter() - t0
    return rec


def run_task(task: Task) -> list[dict]:
    """Worker entry point: load the task's trial once (cached per process) and compute its cells."""
    if task.code and task.code != code_identity():
        raise RuntimeError(
            "this worker runs different wsnmocap code than the process that planned the cells "
            f"(code identity {code_identity()[:12]} != {task.code[:12]}); install the same version everywhere"
        )
    trial = load(task.source, task.rate)
    return [run_cell(c, trial) for c in task.cells]
