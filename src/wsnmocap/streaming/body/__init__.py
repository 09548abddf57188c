"""Body configuration: which node sits on which segment, joints, sensor scaling, estimators.

A body file is TOML (read with :mod:`tomllib`); ``docs/body-arm.toml`` is a
complete example. Layout (every key optional except ``nodes``)::

    name = "right arm"
    rate = 50.0                 # Hz, every node's sample rate
    samples_per_packet = 6      # 1..6, what the nodes put in one packet

    [estimator]                 # default for every node
    filter = "madgwick"         # madgwick | mahony | ekf | vqf | basicvqf (vqf: pip install wsnmocap[vqf])
    strategy = "slerp"          # see wsnmocap.hybrid.strategy ("interp+slerp", "hold", ...)
    single_frame = "triad"
    [estimator.filter_options]  # keyword settings of the filter (beta = 0.1, use_mag = true, ...)
    [estimator.recovery]        # RecoverySettings fields: rho, tau, gap_output, ...

    [sensors]                   # default scaling for every node (defaults: the paper's platform)
    gyr_full_scale_dps = 250    # or gyr_full_scale (rad/s)
    gyr_lsb_mdps = 8.75         # or gyr_lsb (rad/s per count; one number or [x, y, z])
    acc_full_scale_g = 2        # or acc_full_scale (m/s²)
    acc_lsb_mg = 1              # or acc_lsb (m/s²)
    mag_full_scale_gauss = 1.3  # or mag_full_scale (µT)
    mag_gain_lsb_per_gauss = [1100, 1100, 980]   # or mag_lsb (µT per count)

    [receiver]                  # ReceiverSettings fields (jitter buffer, restart detection)

    [wire]                      # what the nodes send: format = "v1" (default) or "v2" (docs/wire-format.md);
                                # history = 5, the v2 layout's entries (emulate sends this format by default)

    [[nodes]]
    id = 1                      # the node id byte of its packets, 0..255
    segment = "humerus"
    source = "udp:10.0.0.5"     # optional: accept this node's id only from there (udp:HOST[:PORT], serial:NAME)
    [nodes.sensors]             # overrides of [sensors], quantity by quantity
    # or, instead of [nodes.sensors], the node's datasheet settings (wsnmocap.node.ranges.FullScale):
    # full_scale = { gyro = 2000, acc = 16, mag = 1.3 }    # dps (250|500|2000), g (2|4|8|16), gauss (1.3 ... 8.1)
    [nodes.estimator]           # overrides of [estimator]; recovery merges key by key,
                                # filter_options only when the filter is not changed

    [[joints]]
    name = "elbow"
    parent = "humerus"          # the proximal segment
    child = "forearm"

    [body_model]                # optional: body model, [segment_lengths], [calibration];
                                # see wsnmocap.calibration.bodyfile

Errors are :class:`BodyConfigError` (a ``ValueError``) naming the file and
the key, e.g. ``body.toml: nodes[1].segment: ...``.

Two concepts, two modules: :mod:`.config` holds the types and their checks
(:class:`BodyConfig`, :class:`NodeConfig`, :class:`EstimatorConfig`,
:class:`ReceiverSettings`, :class:`Limit`); :mod:`.tables` turns TOML tables
into them and back (:func:`body_from_dict`, :func:`body_to_dict`,
:func:`parse_body`, :func:`load_body`). Every name is importable from here.
"""

from .config import (
    BODY_LIMITS,
    MAX_RATE,
    MAX_TRACK_SAMPLES,
    BodyConfig,
    BodyConfigError,
    EstimatorConfig,
    Limit,
    NodeConfig,
    ReceiverSettings,
    arm_body,
)
from .tables import body_from_dict, body_to_dict, load_body, parse_body, sensor_table

__all__ = [
    "BodyConfigError",
    "EstimatorConfig",
    "NodeConfig",
    "ReceiverSettings",
    "BodyConfig",
    "load_body",
    "parse_body",
    "body_from_dict",
    "body_to_dict",
    "sensor_table",
    "arm_body",
    "Limit",
    "BODY_LIMITS",
    "MAX_RATE",
    "MAX_TRACK_SAMPLES",
]
