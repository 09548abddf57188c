"""Measured loss rate and burst-length histogram of any received-flags array."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ._validate import as_mask, false_runs

__all__ = ["LossStatistics", "loss_statistics"]


@dataclass(frozen=True)
class LossStatistics:
    """Loss measured on one received-flags array.

    Units are those of the array's elements: packets for per-packet flags
    (model output, traces), samples for a per-sample mask.

    Attributes
    ----------
    n_packets : int
        Length of the array.
    n_lost : int
        Number of lost (``False``) entries.
    loss_rate : float
        ``n_lost / n_packets``, a fraction in ``[0, 1]``; NaN for an empty array.
    bursts : dict[int, int]
        Burst length -> number of bursts of that length, keys ascending. A burst
        is a maximal run of consecutive losses, including runs cut by either end.
    n_bursts : int
        Number of bursts, ``sum(bursts.values())``.
    mean_burst_length : float
        ``n_lost / n_bursts``; NaN when nothing was lost.
    max_burst_length : int
        Longest burst, 0 when nothing was lost.
    """

    n_packets: int
    n_lost: int
    loss_rate: float
    bursts: dict[int, int]
    n_bursts: int
    mean_burst_length: float
    max_burst_length: int

    def summary(self) -> str:
        """One-line human-readable summary."""
        if self.n_bursts == 0:
            return f"{self.n_lost}/{self.n_packets} lost (loss rate {self.loss_rate:.4g}), no bursts"
        return (
            f"{self.n_lost}/{self.n_packets} lost (loss rate {self.loss_rate:.4g}), "
            f"{self.n_bursts} bursts, mean {self.mean_burst_length:.4g}, max {self.max_burst_length}"
        )


def loss_statistics(received) -> LossStatistics:
    """Loss rate and burst histogram of a 1-D received array (bool or 0/1)."""
    mask = as_mask(received, "received")
    n = int(mask.size)
    _, lengths = false_runs(mask)
    n_lost = int(lengths.sum())
    values, counts = np.unique(lengths, return_counts=True)
    bursts = {int(v): int(c) for v, c in zip(values, counts)}
    n_bursts = int(lengths.size)
    return LossStatistics(
        n_packets=n,
        n_lost=n_lost,
        loss_rate=n_lost / n if n else math.nan,
        bursts=bursts,
        n_bursts=n_bursts,
        mean_burst_length=n_lost / n_bursts if n_bursts else math.nan,
        max_burst_length=int(lengths.max()) if n_bursts else 0,
    )
