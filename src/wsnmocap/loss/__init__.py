"""Packets and packet-loss models for lossy wireless sensor networks.

A node streams samples (50 Hz) in packets of ``P`` samples (default 6); lost
packets are never retransmitted. This package cuts recordings into packets
(:mod:`.packets`), draws which packets arrive from seeded loss models
(:mod:`.models`, :mod:`.trace`) described by short profile strings
(:mod:`.profile`), measures loss (:mod:`.statistics`) and turns it into
per-sample masks and gap lengths λ (:func:`inject`).

Example::

    >>> from wsnmocap.loss import inject
    >>> real = inject(1000, "ge:p=0.028,r=0.25", seed=1)
    >>> real.sample_received.shape, real.lost_run_lengths.dtype
    ((1000,), dtype('int64'))
"""

from .inject import LossRealisation, inject
from .models import (
    BernoulliLoss,
    BurstLoss,
    GilbertElliottLoss,
    LognormalLoss,
    LossModel,
    NoLoss,
)
from .packets import (
    DEFAULT_SAMPLES_PER_PACKET,
    LossEvent,
    loss_events,
    lost_run_lengths,
    n_packets,
    packetize,
    received_mask,
)
from .profile import MODELS, parse_profile
from .statistics import LossStatistics, loss_statistics
from .trace import TRACE_KINDS, TraceLoss, read_trace, write_trace

__all__ = [
    "DEFAULT_SAMPLES_PER_PACKET",
    "LossEvent",
    "n_packets",
    "packetize",
    "received_mask",
    "lost_run_lengths",
    "loss_events",
    "LossModel",
    "NoLoss",
    "BernoulliLoss",
    "GilbertElliottLoss",
    "BurstLoss",
    "LognormalLoss",
    "TraceLoss",
    "TRACE_KINDS",
    "read_trace",
    "write_trace",
    "MODELS",
    "parse_profile",
    "LossStatistics",
    "loss_statistics",
    "LossRealisation",
    "inject",
]
