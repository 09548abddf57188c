"""Packet-loss models: which of ``n_packets`` consecutive packets arrive.

Every model is a frozen dataclass with

* ``sample(n_packets, seed, *, samples_per_packet=6) -> (n_packets,) bool``,
  ``True`` = packet received. ``seed`` is a non-negative int (same int, same
  realisation), a ``numpy.random.SeedSequence`` or a ``numpy.random.Generator``
  (consumed). Deterministic models validate and ignore it.
  ``samples_per_packet`` only matters to models placed in samples
  (:class:`BurstLoss`).
* ``to_string()``: the canonical profile text, parsed back by
  :func:`wsnmocap.loss.parse_profile` to an equal model.

Parameters are validated on construction; a bad one raises ``ValueError``
naming it.
"""

from __future__ import annotations

import abc
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from ._parse import format_float, parse_float, parse_int_list, split_params
from ._validate import check_int, check_probability, check_real, make_rng
from .packets import DEFAULT_SAMPLES_PER_PACKET

__all__ = [
    "LossModel",
    "NoLoss",
    "BernoulliLoss",
    "GilbertElliottLoss",
    "BurstLoss",
    "LognormalLoss",
]


class LossModel(abc.ABC):
    """Base of all packet-loss models (see the module docstring for the protocol)."""

    #: Model name as written in profile strings.
    name: ClassVar[str]

    def sample(
        self,
        n_packets: int,
        seed,
        *,
        samples_per_packet: int = DEFAULT_SAMPLES_PER_PACKET,
    ) -> np.ndarray:
        """Received flags ``(n_packets,)`` bool for packets ``0 .. n_packets-1``."""
        n = check_int(n_packets, "n_packets", 0)
        spp = check_int(samples_per_packet, "samples_per_packet", 1)
        rng = make_rng(seed)
        received = np.asarray(self._sample(n, rng, spp), dtype=bool)
        assert received.shape == (n,)
        return received

    @abc.abstractmethod
    def _sample(self, n: int, rng: np.random.Generator, samples_per_packet: int) -> np.ndarray:
        """Model-specific draw; arguments already validated."""

    @abc.abstractmethod
    def to_string(self) -> str:
        """Canonical profile string of this model."""

    @classmethod
    @abc.abstractmethod
    def from_params(cls, body: str) -> LossModel:
        """Model from the text after ``name:`` in a profile string (``""`` if none)."""

    def __str__(self) -> str:
        return self.to_string()


@dataclass(frozen=True)
class NoLoss(LossModel):
    """Every packet arrives. Profile: ``none``."""

    name: ClassVar[str] = "none"

    def _sample(self, n, rng, samples_per_packet):
        return np.ones(n, dtype=bool)

    def to_string(self) -> str:
        return "none"

    @classmethod
    def from_params(cls, body: str) -> NoLoss:
        if body.strip():
            raise ValueError(f"none: takes no parameters, got {body.strip()!r}")
        return cls()


@dataclass(frozen=True)
class BernoulliLoss(LossModel):
    """Each packet lost independently with probability ``p`` (in ``[0, 1]``).

    Profile: ``bernoulli:P`` or ``bernoulli:p=P``. Loss bursts are geometric
    with mean ``1 / (1 - p)`` packets.
    """

    p: float

    name: ClassVar[str] = "bernoulli"

    def __post_init__(self):
        object.__setattr__(self, "p", check_probability(self.p, "p"))

    def _sample(self, n, rng, samples_per_packet):
        # random() is in [0, 1): p = 1 loses everything, p = 0 nothing.
        return rng.random(n) >= self.p

    def to_string(self) -> str:
        return f"bernoulli:{format_float(self.p)}"

    @classmethod
    def from_params(cls, body: str) -> BernoulliLoss:
        kv = split_params(body, cls.name, ("p",), required=("p",), positional="p")
        return cls(parse_float(kv["p"], "p", cls.name))


# Durations above this are "longer than any recording"; keeps int64 sums safe.
_DURATION_CAP = 2**52


def _alternating_states(
    n: int,
    first_off: bool,
    first_length: int,
    draw: Callable[[bool, int, int], np.ndarray],
    mean_cycle: float,
) -> np.ndarray:
    """Per-packet state (``True`` = off/bad) of an alternating on/off renewal process.

    The first sojourn has state ``first_off`` and ``first_length`` packets;
    later sojourns alternate and come from ``draw(off, k, cap) -> (k,) int64 >= 1``.
    """
    chunks = [np.array([first_length], dtype=np.int64)]
    total = int(first_length)
    cap = n + 1  # a sojourn this long already covers the rest of the window
    while total < n:
        pairs = int(min(math.ceil((n - total) / max(mean_cycle, 1.0)) + 8, 1_000_000))
        a = draw(not first_off, pairs, cap)
        b = draw(first_off, pairs, cap)
        chunk = np.empty(2 * pairs, dtype=np.int64)
        chunk[0::2] = a
        chunk[1::2] = b
        chunks.append(chunk)
        total += int(chunk.sum())
    lengths = np.concatenate(chunks)
    ends = np.cumsum(lengths)
    m = int(np.searchsorted(ends, n, side="left")) + 1 if n > 0 else 0
    lengths = lengths[:m].copy()
    if m:
        lengths[-1] -= ends[m - 1] - n
    states = (np.arange(m) % 2 == 0) == first_off
    return np.repeat(states, lengths)


@dataclass(frozen=True)
class GilbertElliottLoss(LossModel):
    """Two-state Markov (Gilbert–Elliott) channel, one step per packet.

    Parameters
    ----------
    p : float
        ``P(good -> bad)`` per packet, in ``[0, 1]``.
    r : float
        ``P(bad -> good)`` per packet, in ``(0, 1]`` (``r = 0`` would make the
        bad state absorbing: bursts that never end).
    loss_good, loss_bad : float
        Probability that a packet sent in the good / bad state is lost
        (defaults 0 and 1: the original Gilbert model).

    The state of packet 0 is drawn from the stationary distribution
    ``P(bad) = p / (p + r)``, so realisations are stationary from the start.
    Stationary loss rate: ``p/(p+r) · loss_bad + r/(p+r) · loss_good``.
    With ``loss_good = 0`` and ``loss_bad = 1`` the loss bursts are the bad
    sojourns, geometric with mean ``1 / r`` packets.

    Profile: ``ge:p=P,r=R[,loss_good=G][,loss_bad=B]``.
    """

    p: float
    r: float
    loss_good: float = 0.0
    loss_bad: float = 1.0

    name: ClassVar[str] = "ge"

    def __post_init__(self):
        object.__setattr__(self, "p", check_probability(self.p, "p"))
        object.__setattr__(self, "r", check_probability(self.r, "r", allow_zero=False))
        object.__setattr__(self, "loss_good", check_probability(self.loss_good, "loss_good"))
        object.__setattr__(self, "loss_bad", check_probability(self.loss_bad, "loss_bad"))

    @property
    def stationary_bad(self) -> float:
        """Stationary probability of the bad state, ``p / (p + r)``."""
        return self.p / (self.p + self.r)

    @property
    def stationary_loss_rate(self) -> float:
        """Long-run fraction of lost packets."""
        b = self.stationary_bad
        return b * self.loss_bad + (1.0 - b) * self.loss_good

    @property
    def mean_bad_sojourn(self) -> float:
        """Mean bad-state sojourn ``1 / r`` packets (= mean loss burst when loss_bad=1, loss_good=0)."""
        return 1.0 / self.r

    def _sample(self, n, rng, samples_per_packet):
        def draw(bad: bool, k: int, cap: int) -> np.ndarray:
            prob = self.r if bad else self.p
            if prob == 0.0:
                return np.full(k, cap, dtype=np.int64)
            return np.minimum(rng.geometric(prob, k).astype(np.int64), cap)

        # Geometric sojourns are memoryless, so the residual first sojourn has
        # the same law as a full one and the stationary start is exact.
        first_bad = bool(rng.random() < self.stationary_bad)
        first = int(draw(first_bad, 1, n + 1)[0])
        mean_cycle = min((1.0 / self.p if self.p else math.inf) + 1.0 / self.r, n + 1.0)
        bad = _alternating_states(n, first_bad, first, draw, mean_cycle)
        loss_prob = np.where(bad, self.loss_bad, self.loss_good)
        return rng.random(n) >= loss_prob

    def to_string(self) -> str:
        s = f"ge:p={format_float(self.p)},r={format_float(self.r)}"
        if self.loss_good != 0.0:
            s += f",loss_good={format_float(self.loss_good)}"
        if self.loss_bad != 1.0:
            s += f",loss_bad={format_float(self.loss_bad)}"
        return s

    @classmethod
    def from_params(cls, body: str) -> GilbertElliottLoss:
        keys = ("p", "r", "loss_good", "loss_bad")
        kv = split_params(body, cls.name, keys, required=("p", "r"))
        return cls(**{k: parse_float(v, k, cls.name) for k, v in kv.items()})


@dataclass(frozen=True)
class BurstLoss(LossModel):
    """Fixed bursts: ``packets[i]`` consecutive packets lost from sample ``at[i]`` on.

    Placement rule: the first lost packet of a burst is the first packet whose
    first sample index is ``>= at``, i.e. packet ``ceil(at / P)`` with ``P``
    samples per packet. Samples ``0 .. at-1`` are therefore never lost by that
    burst ("a loss of four packets right after 80 samples": with ``P = 6``,
    ``at=80, packets=4`` loses packets 14..17 = samples 84..107; samples 80..83
    ride in packet 13, which also carries 78 and 79, and arrive). When ``at`` is
    a multiple of ``P`` the gap starts exactly at sample ``at``.

    ``at`` and ``packets`` may be single ints or equal-length sequences (several
    bursts); a single ``packets`` applies to every burst. Overlapping bursts
    merge; packets beyond the end of the recording are ignored.

    Profile: ``burst:at=A[;A...],packets=K[;K...]``.
    """

    at: tuple[int, ...]
    packets: tuple[int, ...]

    name: ClassVar[str] = "burst"

    def __post_init__(self):
        at = self.at if isinstance(self.at, (tuple, list, np.ndarray)) else (self.at,)
        at = tuple(check_int(a, "at", 0) for a in at)
        if not at:
            raise ValueError("at must list at least one burst position")
        pk = self.packets
        pk = pk if isinstance(pk, (tuple, list, np.ndarray)) else (pk,)
        pk = tuple(check_int(k, "packets", 1) for k in pk)
        if len(pk) == 1:
            pk = pk * len(at)
        if len(pk) != len(at):
            raise ValueError(
                f"packets must be one value or one per burst: {len(at)} at positions, "
                f"{len(pk)} packets values"
            )
        object.__setattr__(self, "at", at)
        object.__setattr__(self, "packets", pk)

    def first_lost_packets(self, samples_per_packet: int = DEFAULT_SAMPLES_PER_PACKET) -> tuple[int, ...]:
        """Sequence number of the first lost packet of each burst, ``ceil(at / P)``."""
        p = check_int(samples_per_packet, "samples_per_packet", 1)
        return tuple(-(-a // p) for a in self.at)

    def _sample(self, n, rng, samples_per_packet):
        received = np.ones(n, dtype=bool)
        for first, k in zip(self.first_lost_packets(samples_per_packet), self.packets):
            received[first : first + k] = False
        return received

    def to_string(self) -> str:
        at = ";".join(str(a) for a in self.at)
        if len(set(self.packets)) == 1:
            pk = str(self.packets[0])
        else:
            pk = ";".join(str(k) for k in self.packets)
        return f"burst:at={at},packets={pk}"

    @classmethod
    def from_params(cls, body: str) -> BurstLoss:
        kv = split_params(body, cls.name, ("at", "packets"), required=("at", "packets"))
        return cls(
            parse_int_list(kv["at"], "at", cls.name),
            parse_int_list(kv["packets"], "packets", cls.name),
        )


@dataclass(frozen=True)
class LognormalLoss(LossModel):
    """Semi-Markov on/off channel with lognormal sojourn durations, in packets.

    The link alternates between *on* periods (every packet arrives) and *off*
    periods (outages: every packet lost). Each duration is ``ceil(X)`` packets
    with ``ln X ~ Normal(mu, sigma²)`` — so at least 1 packet, and
    ``P(duration <= k) = P(X <= k)`` for integer ``k``. On-body 2.4 GHz channel
    measurements find fade durations fit a lognormal better than the geometric
    law a Markov chain implies.

    Parameters (natural log of durations counted in **packets**; use
    :meth:`from_seconds` for measurements in seconds)
    ----------
    mu_on, sigma_on : float
        Mean and standard deviation of ``ln X`` for on (received) periods.
    mu_off, sigma_off : float
        The same for off (outage) periods.

    Median durations are ``exp(mu)``; means before rounding ``exp(mu + sigma²/2)``.
    The phase at packet 0 is drawn close to the stationary law: one of 256
    candidate on/off cycles is picked with probability proportional to its
    length, and packet 0 falls uniformly inside it (sampling-importance
    resampling of the length-biased cycle).

    Profile: ``lognormal:mu_on=..,sigma_on=..,mu_off=..,sigma_off=..``.
    """

    mu_on: float
    sigma_on: float
    mu_off: float
    sigma_off: float

    name: ClassVar[str] = "lognormal"
    _KEYS: ClassVar[tuple[str, ...]] = ("mu_on", "sigma_on", "mu_off", "sigma_off")
    _START_CANDIDATES: ClassVar[int] = 256

    def __post_init__(self):
        for key in self._KEYS:
            v = check_real(getattr(self, key), key)
            if key.startswith("sigma") and v < 0.0:
                raise ValueError(f"{key} must be >= 0, got {v!r}")
            object.__setattr__(self, key, v)

    @classmethod
    def from_seconds(
        cls,
        mu_on: float,
        sigma_on: float,
        mu_off: float,
        sigma_off: float,
        packet_period: float = DEFAULT_SAMPLES_PER_PACKET / 50.0,
    ) -> LognormalLoss:
        """Model from log-duration parameters measured in seconds.

        ``packet_period`` is seconds per packet (default 6 samples at 50 Hz =
        0.12 s); scaling a lognormal only shifts ``mu`` by ``-ln(packet_period)``.
        """
        period = check_real(packet_period, "packet_period")
        if period <= 0.0:
            raise ValueError(f"packet_period must be > 0, got {period!r}")
        shift = math.log(period)
        return cls(mu_on - shift, sigma_on, mu_off - shift, sigma_off)

    def _draw_with(self, rng: np.random.Generator) -> Callable[[bool, int, int], np.ndarray]:
        def draw(off: bool, k: int, cap: int) -> np.ndarray:
            mu, sigma = (self.mu_off, self.sigma_off) if off else (self.mu_on, self.sigma_on)
            x = np.minimum(rng.lognormal(mu, sigma, k), float(cap))
            return np.maximum(np.ceil(x), 1.0).astype(np.int64)

        return draw

    def _sample(self, n, rng, samples_per_packet):
        draw = self._draw_with(rng)
        k = self._START_CANDIDATES
        on = draw(False, k, _DURATION_CAP)
        off = draw(True, k, _DURATION_CAP)
        cycle = (on + off).astype(np.float64)
        j = int(rng.choice(k, p=cycle / cycle.sum()))
        u = int(rng.integers(on[j] + off[j]))
        # Given packet 0 falls in the on part of cycle j, off[j] is an ordinary
        # draw, so later sojourns can all be fresh.
        if u < on[j]:
            first_off, first = False, int(on[j] - u)
        else:
            first_off, first = True, int(on[j] + off[j] - u)
        mean_cycle = min(float(cycle.mean()), n + 1.0)
        off_state = _alternating_states(n, first_off, first, draw, mean_cycle)
        return ~off_state

    def to_string(self) -> str:
        body = ",".join(f"{k}={format_float(getattr(self, k))}" for k in self._KEYS)
        return f"lognormal:{body}"

    @classmethod
    def from_params(cls, body: str) -> LognormalLoss:
        kv = split_params(body, cls.name, cls._KEYS, required=cls._KEYS)
        return cls(**{k: parse_float(v, k, cls.name) for k, v in kv.items()})
