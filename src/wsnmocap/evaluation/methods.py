"""What an evaluation runs: a fusion filter, its settings, a recovery strategy and its settings.

A :class:`Method` is a frozen, hashable, JSON-able description of one
estimator configuration; :meth:`Method.build` turns it into a fresh
:class:`~wsnmocap.hybrid.LossTolerantEstimator`. Method strings on the command
line are ``STRATEGY`` or ``STRATEGY@FILTER`` (``slerp``, ``interp+slerp``,
``ekf+slerp@ekf``, ``slerp@mahony``).

Which filter a strategy runs on: the one after ``@`` if given; otherwise a
strategy containing the ``ekf`` part (covariance growth) runs on the EKF, and
every other strategy on the default filter (``--filter``).

Two further kinds of row: ``bound:true-reseed`` and ``bound:true-fill`` use
the ground truth (:mod:`.bounds`; reference rows, never methods), and
``offline`` / ``offline:STRATEGY`` smooths each run with
:func:`wsnmocap.offline.smooth` on the filter ``STRATEGY`` runs on (default
:data:`OFFLINE_STRATEGY`; the smoother restarts the filter itself, so the
strategy only picks the filter, e.g. ``offline:ekf`` the EKF).

Orientations produced by the built estimators are Hamilton quaternions,
scalar first ``[w, x, y, z]``, rotating sensor vectors into ENU.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

from ..arrays import check_real
from ..filters import FILTERS
from ..filters.ekf import EKFSettings
from ..filters.madgwick import MadgwickSettings
from ..filters.mahony import MahonySettings
from ..filters.vqf import BasicVQFSettings, VQFSettings
from ..hybrid import LossTolerantEstimator, RecoverySettings, parse_strategy, strategy_name
from ..hybrid.strategy import ADAPTIVE_GAIN, COV_INFLATE
from ..node import DEFAULT_EXP_BITS, DEFAULT_SPANS, mantissa_bits
from ..node.history import check_spans, history_entries, layout_cycle, predict_bit_free
from .bounds import BOUNDS, is_bound

__all__ = [
    "FILTER_PARAMS",
    "SETTINGS_PARAMS",
    "HISTORY_PARAMS",
    "parse_spans",
    "Method",
    "parse_method",
    "parse_methods",
    "default_strategies",
    "settings_to_dict",
    "OFFLINE_STRATEGY",
    "row_kind",
]

#: The causal strategy ``offline`` smooths when none is named.
OFFLINE_STRATEGY = "interp+window"


def row_kind(strategy: str) -> str:
    """``"bound"``, ``"offline"`` or ``"causal"`` for a strategy text."""
    t = str(strategy).strip().lower()
    if is_bound(t):
        return "bound"
    return "offline" if t == "offline" or t.startswith("offline:") else "causal"


def _causal_part(strategy: str) -> str:
    """The causal strategy a row runs (``hold`` for a bound, the smoothed one for ``offline``)."""
    kind = row_kind(strategy)
    if kind == "bound":
        return "hold"
    if kind == "offline":
        return strategy.partition(":")[2] or OFFLINE_STRATEGY
    return strategy


_FILTER_SETTINGS = {"madgwick": MadgwickSettings, "mahony": MahonySettings, "ekf": EKFSettings, "vqf": VQFSettings,
                    "basicvqf": BasicVQFSettings}

#: Filter parameter name -> (filter name, python type). Units as in the filters' settings. BasicVQF's two
#: parameters share VQF's names, so a bare ``tau_acc`` means VQF's (BasicVQF takes them through filter_options).
FILTER_PARAMS: dict[str, tuple[str, type]] = {
    f.name: (fname, bool if f.type in ("bool", bool) else float)
    for fname, cls in _FILTER_SETTINGS.items() if fname != "basicvqf" for f in dataclasses.fields(cls)
}

#: RecoverySettings field name -> python type (int, float, bool or str).
SETTINGS_PARAMS: dict[str, type] = {
    f.name: {"int": int, "float": float, "bool": bool, "str": str}.get(str(f.type), type(f.default))
    for f in dataclasses.fields(RecoverySettings)
}


#: The v2 history layout (``--packet-format v2``, :mod:`wsnmocap.node.history`) as method parameters:
#: ``history_spans`` packets per entry (``1/1/2/2/4``; the entry count K is their number) and
#: ``history_exp_bits`` per-entry exponent bits.
HISTORY_PARAMS: dict[str, type] = {"history_spans": tuple, "history_exp_bits": int}


def parse_spans(text) -> tuple[int, ...]:
    """``"1/1/2/2/4"`` (or a sequence of ints) → ``(1, 1, 2, 2, 4)``; ValueError naming ``history_spans``."""
    parts = str(text).replace(" ", "").split("/") if isinstance(text, str) else list(text)
    try:
        spans = tuple(int(p) for p in parts)
    except (TypeError, ValueError):
        raise ValueError(f"history_spans must be packet counts joined by '/', e.g. 1/1/2/2/4, got {text!r}") from None
    if not spans or any(s < 1 for s in spans):
        raise ValueError(f"history_spans must be positive packet counts joined by '/', e.g. 1/1/2/2/4, got {text!r}")
    return spans


def _check_layout(spans: tuple, exp_bits) -> None:
    """ValueError naming the history parameter a v2 history word cannot hold."""
    k = len(spans) if spans else history_entries(DEFAULT_SPANS)
    e = DEFAULT_EXP_BITS if exp_bits is None else exp_bits
    try:
        if spans:
            check_spans(spans, k)
        else:
            layout_cycle(DEFAULT_SPANS)
        mantissa_bits(k, e)
        if not predict_bit_free(k, e):  # never, as the word reserves its last bit; kept as the invariant
            raise ValueError("the history word has no bit left for the node's prediction flag")
    except ValueError as exc:
        raise ValueError(f"history_spans={'/'.join(map(str, spans)) if spans else 'default'} history_exp_bits={e}: {exc}") from None


def settings_to_dict(settings: RecoverySettings) -> dict:
    """The fields of ``settings`` as a plain dict (JSON-able)."""
    return dataclasses.asdict(settings)


def _freeze(d: dict | None) -> tuple:
    return tuple(sorted((d or {}).items()))


@dataclass(frozen=True)
class Method:
    """One estimator configuration.

    strategy : str
        Canonical strategy name (``wsnmocap.hybrid.strategy_name``), e.g. ``"interp+slerp"``.
    filter : str
        ``"madgwick"``, ``"mahony"``, ``"ekf"``, ``"vqf"`` or ``"basicvqf"``.
    filter_options : tuple of (name, value)
        Keyword settings of the filter (``beta`` rad/s; ``kp`` rad/s, ``ki``
        rad/s²; EKF noises), sorted; missing ones take the filter's defaults.
    settings : RecoverySettings
        Recovery parameters (ρ, τ, gap output, gains, ...).
    single_frame : str
        Single-frame estimator of the blend (``"triad"``).
    label : str
        Name shown in tables and files (defaults to the method string).
    point : tuple of (name, value)
        The sweep grid point this method was made for (empty outside sweeps).
    history_spans : tuple of int
        The v2 history's packets per entry (``--packet-format v2``; empty: the
        default layout :data:`~wsnmocap.node.DEFAULT_SPANS`).
    history_exp_bits : int or None
        Its per-entry exponent bits (None: :data:`~wsnmocap.node.DEFAULT_EXP_BITS`).
    """

    strategy: str
    filter: str = "madgwick"
    filter_options: tuple = ()
    settings: RecoverySettings = field(default_factory=RecoverySettings)
    single_frame: str = "triad"
    label: str = ""
    point: tuple = ()
    history_spans: tuple = ()
    history_exp_bits: int | None = None

    def __post_init__(self):
        fname = str(self.filter).lower()
        if fname not in FILTERS:
            raise ValueError(f"unknown filter {self.filter!r}; choose one of {', '.join(FILTERS)}")
        object.__setattr__(self, "filter", fname)
        kind = row_kind(self.strategy)
        if kind == "bound" and str(self.strategy).strip().lower() not in BOUNDS:
            raise ValueError(f"unknown bound {self.strategy!r}; choose one of {', '.join(BOUNDS)}")
        flags = parse_strategy(_causal_part(str(self.strategy).strip().lower()))
        canon = {"bound": str(self.strategy).strip().lower(), "offline": "offline:" + strategy_name(flags)}
        object.__setattr__(self, "strategy", canon.get(kind, strategy_name(flags)))
        if flags & COV_INFLATE and fname != "ekf":
            raise ValueError(f"strategy {self.strategy!r} (covariance growth) needs the ekf filter, not {fname!r}")
        if flags & ADAPTIVE_GAIN and fname == "ekf":
            raise ValueError(f"strategy {self.strategy!r} needs a filter with a gain (madgwick, mahony), not ekf")
        opts = dict(self.filter_options)
        allowed = {f.name for f in dataclasses.fields(_FILTER_SETTINGS[fname])}
        unknown = set(opts) - allowed
        if unknown:
            raise ValueError(
                f"filter {fname!r} has no parameter(s) {', '.join(sorted(unknown))}; it takes {', '.join(sorted(allowed))}"
            )
        flags_opts = {f.name for f in dataclasses.fields(_FILTER_SETTINGS[fname]) if f.type in ("bool", bool)}
        for k, v in opts.items():
            if k in flags_opts:
                if not isinstance(v, bool):
                    raise ValueError(f"filter parameter {k} must be true or false, got {v!r}")
            else:
                check_real(v, f"filter parameter {k}")
        # Validates the values (ValueError naming the parameter).
        _FILTER_SETTINGS[fname](**opts)
        opts = {k: (v if k in flags_opts else float(v)) for k, v in opts.items()}
        object.__setattr__(self, "filter_options", _freeze(opts))
        if not isinstance(self.settings, RecoverySettings):
            raise ValueError(f"settings must be a RecoverySettings, got {self.settings!r}")
        object.__setattr__(self, "point", tuple(self.point))
        object.__setattr__(self, "history_spans", parse_spans(self.history_spans) if self.history_spans else ())
        if self.history_exp_bits is not None:
            object.__setattr__(self, "history_exp_bits", int(self.history_exp_bits))
        _check_layout(self.history_spans, self.history_exp_bits)
        if not self.label:
            object.__setattr__(self, "label", self.default_label())
        # Builds once so a bad single-frame name fails here, not in a worker.
        self.build()

    def default_label(self) -> str:
        """``strategy`` plus ``@filter`` when the strategy's filter is not implied, plus the grid point."""
        implied = "ekf" if parse_strategy(_causal_part(self.strategy)) & COV_INFLATE else None
        base = self.strategy if self.filter in (implied, "madgwick") else f"{self.strategy}@{self.filter}"
        if self.point:
            base += " " + point_text(self.point)
        return base

    def build(self) -> LossTolerantEstimator:
        """A fresh estimator (new filter state) for one run."""
        return LossTolerantEstimator(
            self.filter, _causal_part(self.strategy), single_frame=self.single_frame, settings=self.settings,
            filter_options=dict(self.filter_options),
        )

    @property
    def kind(self) -> str:
        """``"causal"``, ``"bound"`` (uses the ground truth) or ``"offline"``."""
        return row_kind(self.strategy)

    def lossless_key(self) -> tuple:
        """What a lossless run depends on: the filter, its options and the single-frame estimator.

        Without loss every strategy reduces to the plain filter (tested in tests/test_hybrid.py).
        """
        return (self.filter, self.filter_options)

    def history_layout(self) -> tuple[tuple[int, ...], int]:
        """``(spans, exp_bits)`` of the v2 history this method's cells use (the defaults unless swept)."""
        spans = self.history_spans or DEFAULT_SPANS
        return spans, DEFAULT_EXP_BITS if self.history_exp_bits is None else self.history_exp_bits

    def to_dict(self) -> dict:
        """JSON-able description (used in cell keys and result records)."""
        d = {
            "label": self.label,
            "strategy": self.strategy,
            "filter": self.filter,
            "filter_options": dict(self.filter_options),
            "settings": settings_to_dict(self.settings),
            "single_frame": self.single_frame,
            "point": dict(self.point),
        }
        if self.history_spans or self.history_exp_bits is not None:
            # Only a layout other than the default: keys of stored cells stay as they were.
            spans, bits = self.history_layout()
            d["history"] = {"spans": list(spans), "exp_bits": bits}
        return d

    def replace(self, **kw) -> "Method":
        """A copy with some fields changed (label recomputed unless given)."""
        if "label" not in kw:
            kw["label"] = ""
        return dataclasses.replace(self, **kw)


def _fmt(v) -> str:
    if isinstance(v, float):
        return format(v, "g")
    return str(v)


def point_text(point) -> str:
    """``"rho=4 tau=1"`` for a grid point given as a dict or (name, value) pairs."""
    items = point.items() if isinstance(point, dict) else point
    return " ".join(f"{k}={_fmt(v)}" for k, v in items)


def parse_method(
    text: str,
    default_filter: str = "madgwick",
    filter_options: dict[str, dict] | None = None,
    settings: RecoverySettings | None = None,
    single_frame: str = "triad",
) -> Method:
    """Method from ``STRATEGY`` or ``STRATEGY@FILTER``.

    ``filter_options`` maps filter name -> keyword settings used when that
    filter is chosen. Raises ``ValueError`` naming the bad part.
    """
    if not isinstance(text, str) or not text.strip():
        raise ValueError("a strategy must be a non-empty string such as 'slerp' or 'ekf+slerp@ekf'")
    strat, at, filt = text.strip().partition("@")
    if at:
        filt = filt.strip().lower()
        if filt not in FILTERS:
            raise ValueError(f"unknown filter {filt!r} in {text!r}; choose one of {', '.join(FILTERS)}")
    else:
        filt = "ekf" if _implies_ekf(strat) else str(default_filter).lower()
    opts = (filter_options or {}).get(filt, {})
    # Tables show the strategy as written ("interp+slerp"); keys use the canonical flag set.
    spelled = "+".join(p.strip() for p in strat.strip().lower().split("+"))
    m = Method(strat, filt, _freeze(opts), settings or RecoverySettings(), single_frame)
    implied = "ekf" if _implies_ekf(strat) else "madgwick"
    label = spelled if filt == implied else f"{spelled}@{filt}"
    return m.replace(label=label)


def _implies_ekf(strategy: str) -> bool:
    t = str(strategy).strip().lower()
    if row_kind(t) == "bound":
        return False
    return bool(parse_strategy(_causal_part(t)) & COV_INFLATE)


def parse_methods(texts, **kw) -> list[Method]:
    """Methods from a comma-separated string or an iterable of method strings; duplicates rejected."""
    if isinstance(texts, str):
        items = [t.strip() for t in texts.split(",")]
    else:
        items = [str(t).strip() for t in texts]
    items = [t for t in items if t]
    if not items:
        raise ValueError("no strategy given; list at least one, e.g. 'hold,slerp'")
    out, seen = [], {}
    for t in items:
        m = parse_method(t, **kw)
        key = (m.strategy, m.filter)
        if key in seen:
            raise ValueError(f"strategy {t!r} is listed twice (as {seen[key]!r} too)")
        seen[key] = t
        out.append(m)
    return out


def default_strategies(filter_name: str = "madgwick") -> list[str]:
    """The strategies an evaluation compares by default on ``filter_name``.

    Every strategy of :data:`wsnmocap.hybrid.STRATEGIES` (``ekf`` runs on the
    EKF whatever the filter; ``adaptive-gain`` is left out for the EKF), the
    paper's suggested ``interp+slerp``, the confidence-weighted ``gated``
    alone and as ``interp+gated``, and ``interp+window`` (evidence since the
    gap); for the EKF also ``ekf+slerp`` and ``ekf+gated``.
    """
    from ..hybrid import STRATEGIES

    f = str(filter_name).lower()
    if f in ("vqf", "basicvqf"):
        # The VQF backend's strategies (hybrid/vqf_loop.py): no gain, no covariance, no compiled gated loop.
        from ..hybrid.vqf_loop import VQF_FLAGS

        return [s for s in STRATEGIES if not parse_strategy(s) & ~VQF_FLAGS] + ["interp+slerp"]
    names = [s for s in STRATEGIES if not (parse_strategy(s) & ADAPTIVE_GAIN and f == "ekf")]
    names += ["interp+slerp", "gated", "interp+gated", "interp+window"]
    if f == "ekf":
        names += ["ekf+slerp", "ekf+gated"]
    return names
