"""Applying a loss model to a recording: one call from profile to per-sample masks."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._validate import check_int
from .models import LossModel
from .packets import (
    DEFAULT_SAMPLES_PER_PACKET,
    LossEvent,
    loss_events,
    lost_run_lengths,
    n_packets,
    received_mask,
)
from .profile import parse_profile
from .statistics import LossStatistics, loss_statistics

__all__ = ["LossRealisation", "inject"]


@dataclass(frozen=True, eq=False)
class LossRealisation:
    """One realisation of packet loss over a recording.

    Attributes
    ----------
    model : LossModel
        The model that drew it (``model.to_string()`` gives its profile).
    n_samples : int
        Samples in the recording.
    samples_per_packet : int
        Samples per packet ``P``.
    packet_received : ndarray, (n_packets,) bool
        ``True`` where packet ``k`` (samples ``k*P .. k*P+P-1``) arrived.
    sample_received : ndarray, (n_samples,) bool
        ``True`` where the sample arrived.
    lost_run_lengths : ndarray, (n_samples,) int64
        λ, in samples: for each received sample, how many consecutive samples
        were lost just before it; 0 for lost samples (see
        :func:`~wsnmocap.loss.lost_run_lengths`). Divide by the sample rate for
        seconds.
    events : tuple of LossEvent
        Gaps in the sample stream, in samples (start, length, next received sample).
    statistics : LossStatistics
        Measured on ``packet_received``, so rates and bursts are in packets.
    """

    model: LossModel
    n_samples: int
    samples_per_packet: int
    packet_received: np.ndarray
    sample_received: np.ndarray
    lost_run_lengths: np.ndarray
    events: tuple[LossEvent, ...]
    statistics: LossStatistics

    @property
    def n_packets(self) -> int:
        """Packets carrying the recording, ``ceil(n_samples / samples_per_packet)``."""
        return int(self.packet_received.size)


def inject(
    n_samples: int,
    model: LossModel | str,
    seed,
    samples_per_packet: int = DEFAULT_SAMPLES_PER_PACKET,
) -> LossRealisation:
    """Draw packet loss for a recording of ``n_samples`` samples.

    ``model`` is a :class:`LossModel` or a profile string (see
    :func:`parse_profile`); ``seed`` as for :meth:`LossModel.sample`.
    """
    n = check_int(n_samples, "n_samples", 0)
    spp = check_int(samples_per_packet, "samples_per_packet", 1)
    if isinstance(model, str):
        model = parse_profile(model)
    if not isinstance(model, LossModel):
        raise ValueError(f"model must be a LossModel or a profile string, got {model!r}")
    packets = model.sample(n_packets(n, spp), seed, samples_per_packet=spp)
    samples = received_mask(packets, n, spp)
    return LossRealisation(
        model=model,
        n_samples=n,
        samples_per_packet=spp,
        packet_received=packets,
        sample_received=samples,
        lost_run_lengths=lost_run_lengths(samples),
        events=tuple(loss_events(samples)),
        statistics=loss_statistics(packets),
    )
