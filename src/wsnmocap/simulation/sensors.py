"""Error models of the paper's sensor platform (ST L3GD20 + ST LSM303DLHC).

Each :class:`SensorSpec` holds one triaxial sensor's parameters in SI units
(rad/s, m/s², µT), converted from the datasheet units noted beside them. A
measurement is::

    counts = clip(round((true + bias(t) + noise) / lsb), count_min, count_max)
    value  = counts · lsb

* ``bias(t)``: a constant per-axis offset drawn uniformly in
  ``±bias_range`` plus a random walk of ``bias_random_walk`` per √s;
* ``noise``: white Gaussian, standard deviation
  ``noise_density · √bandwidth``, the bandwidth defaulting to the output
  Nyquist frequency ``rate/2``;
* quantisation to the LSB and saturation at the register limits given by
  ``bits`` (two's complement). Datasheet *nominal* full scales are kept in
  ``full_scale``; ST parts keep converting a little past them, up to the
  register limit, which is where outputs clamp here.

Datasheet sources
-----------------
* **ST L3GD20** three-axis gyroscope, datasheet DocID022116 Rev 2 (Feb 2013),
  Table 4 "Mechanical characteristics", FS = ±250 dps: sensitivity So =
  8.75 mdps/digit; rate noise density Rn = 0.03 dps/√Hz; zero-rate level
  DVoff = ±10 dps (typ.); zero-rate change vs temperature ±0.03 dps/°C;
  16-bit two's complement output; ODR 95–760 Hz (at 95 Hz the low-pass cut-off
  is 12.5 or 25 Hz, so the 50 Hz platform sees ≈ 25 Hz of noise bandwidth).
* **ST LSM303DLHC** e-compass, datasheet Doc ID 018771 Rev 1 (Apr 2011),
  Table 3 "Sensor characteristics":
  accelerometer FS = ±2 g, sensitivity LA_So = 1 mg/LSB (12-bit,
  left-justified in the 16-bit register), typical zero-g offset LA_TyOff =
  ±60 mg, acceleration noise density An = 220 µg/√Hz (normal mode);
  magnetometer FS = ±1.3 gauss, gain GN = 1100 LSB/gauss (x, y) and
  980 LSB/gauss (z), output range −2048…2047 (12 bit). The datasheet gives no
  magnetometer noise figure; 0.3 µT RMS (≈ 3 LSB, typical of AMR sensors of
  that class) at 25 Hz is assumed.

Bias defaults are *residuals after a start-up calibration*, not the raw
datasheet offsets (±10 dps and ±60 mg would dominate every experiment):
gyroscope ±0.3 dps constant plus a 0.005 dps/√s random walk (within the
±0.03 dps/°C thermal drift for slow temperature changes), accelerometer
±10 mg, magnetometer ±0.5 µT (residual hard iron). These are assumptions,
documented as such; set them to 0 for an unbiased sensor.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from ..frames import STANDARD_GRAVITY

__all__ = [
    "SensorSpec",
    "SensorSet",
    "L3GD20_GYRO",
    "LSM303DLHC_ACC",
    "LSM303DLHC_MAG",
    "PAPER_PLATFORM",
    "Measurement",
    "measure",
]

_DPS = np.pi / 180.0  # rad/s per degree per second
_MG = 1e-3 * STANDARD_GRAVITY  # m/s² per milli-g
_GAUSS = 100.0  # µT per gauss


@dataclass(frozen=True)
class SensorSpec:
    """Parameters of one triaxial sensor, SI units (``unit`` names them).

    ``lsb`` is the value of one count per axis; ``bits`` the two's-complement
    output width (saturation at ``-2**(bits-1)`` … ``2**(bits-1) - 1``
    counts); ``full_scale`` the datasheet's nominal range (informative);
    ``noise_density`` in unit/√Hz; ``bandwidth`` in Hz (``None``: half the
    output rate); ``bias_range`` the half-width of the uniform constant bias;
    ``bias_random_walk`` in unit/√s.
    """

    name: str
    unit: str
    lsb: tuple[float, float, float]
    bits: int
    full_scale: float
    noise_density: float
    bandwidth: float | None = None
    bias_range: float = 0.0
    bias_random_walk: float = 0.0
    datasheet: str = ""

    def __post_init__(self):
        lsb = tuple(float(v) for v in np.broadcast_to(np.asarray(self.lsb, dtype=np.float64), (3,)))
        object.__setattr__(self, "lsb", lsb)
        if not all(np.isfinite(v) and v > 0 for v in lsb):
            raise ValueError(f"lsb must be positive and finite, got {self.lsb}")
        if int(self.bits) != self.bits or not 2 <= self.bits <= 16:
            raise ValueError(f"bits must be an integer in [2, 16] (stored as int16), got {self.bits}")
        for name in ("full_scale", "noise_density", "bias_range", "bias_random_walk"):
            v = getattr(self, name)
            if not np.isfinite(v) or v < 0:
                raise ValueError(f"{name} must be finite and >= 0, got {v}")
        if self.bandwidth is not None and not (np.isfinite(self.bandwidth) and self.bandwidth > 0):
            raise ValueError(f"bandwidth must be None or > 0, got {self.bandwidth}")

    @property
    def count_range(self) -> tuple[int, int]:
        """Lowest and highest output count."""
        return -(2 ** (self.bits - 1)), 2 ** (self.bits - 1) - 1

    @property
    def saturation(self) -> tuple[np.ndarray, np.ndarray]:
        """Lowest and highest representable value per axis, SI ``(3,)`` each."""
        lo, hi = self.count_range
        lsb = np.asarray(self.lsb)
        return lo * lsb, hi * lsb

    def noise_std(self, rate: float) -> float:
        """White-noise standard deviation (SI) of samples taken at ``rate`` Hz."""
        bw = 0.5 * rate if self.bandwidth is None else self.bandwidth
        return self.noise_density * np.sqrt(bw)

    def noiseless(self) -> "SensorSpec":
        """The same sensor without noise and bias (quantisation and saturation kept)."""
        return replace(self, noise_density=0.0, bias_range=0.0, bias_random_walk=0.0)


#: ST L3GD20 at ±250 dps (DocID022116 Rev 2, Table 4).
L3GD20_GYRO = SensorSpec(
    name="ST L3GD20, FS ±250 dps",
    unit="rad/s",
    lsb=(8.75e-3 * _DPS,) * 3,  # So = 8.75 mdps/digit
    bits=16,
    full_scale=250.0 * _DPS,
    noise_density=0.03 * _DPS,  # Rn = 0.03 dps/√Hz
    bias_range=0.3 * _DPS,  # residual after calibration (raw DVoff ±10 dps typ.)
    bias_random_walk=0.005 * _DPS,  # assumed, dps/√s
    datasheet="ST L3GD20 datasheet DocID022116 Rev 2, Table 4",
)

#: ST LSM303DLHC accelerometer at ±2 g, 12-bit high-resolution output (Doc ID 018771, Table 3).
LSM303DLHC_ACC = SensorSpec(
    name="ST LSM303DLHC accelerometer, FS ±2 g",
    unit="m/s^2",
    lsb=(1.0 * _MG,) * 3,  # LA_So = 1 mg/LSB
    bits=12,
    full_scale=2.0 * STANDARD_GRAVITY,
    noise_density=220e-6 * STANDARD_GRAVITY,  # An = 220 µg/√Hz
    bias_range=10.0 * _MG,  # residual after calibration (raw LA_TyOff ±60 mg typ.)
    datasheet="ST LSM303DLHC datasheet Doc ID 018771 Rev 1, Table 3",
)

#: ST LSM303DLHC magnetometer at ±1.3 gauss (Doc ID 018771, Table 3); noise assumed.
LSM303DLHC_MAG = SensorSpec(
    name="ST LSM303DLHC magnetometer, FS ±1.3 gauss",
    unit="uT",
    lsb=(_GAUSS / 1100.0, _GAUSS / 1100.0, _GAUSS / 980.0),  # GN = 1100 (xy), 980 (z) LSB/gauss
    bits=12,
    full_scale=1.3 * _GAUSS,
    noise_density=0.3 / np.sqrt(25.0),  # assumed 0.3 µT RMS over 25 Hz
    bias_range=0.5,  # residual hard iron, assumed
    datasheet="ST LSM303DLHC datasheet Doc ID 018771 Rev 1, Table 3 (noise assumed)",
)


@dataclass(frozen=True)
class SensorSet:
    """The three sensors of one IMU node."""

    gyr: SensorSpec = L3GD20_GYRO
    acc: SensorSpec = LSM303DLHC_ACC
    mag: SensorSpec = LSM303DLHC_MAG

    def noiseless(self) -> "SensorSet":
        """All three sensors without noise and bias (quantisation and saturation kept)."""
        return SensorSet(self.gyr.noiseless(), self.acc.noiseless(), self.mag.noiseless())


#: The paper's 9-DoF node: L3GD20 gyroscope and LSM303DLHC accelerometer/magnetometer.
PAPER_PLATFORM = SensorSet()


@dataclass
class Measurement:
    """Output of :func:`measure`: values (SI), raw counts (int16) and the bias applied (SI)."""

    values: np.ndarray
    counts: np.ndarray
    bias: np.ndarray = field(repr=False)


def measure(spec: SensorSpec, true, rate: float, rng: np.random.Generator) -> Measurement:
    """Corrupt a true signal ``(N, 3)`` (SI) with ``spec``'s bias, noise, quantisation and saturation.

    Random draws, in this order, from ``rng``: constant bias ``(3,)``, bias
    random-walk increments ``(N, 3)``, white noise ``(N, 3)``; the draw
    shapes do not depend on the parameter values, so a seed fixes the
    realisation whatever the spec.
    """
    true = np.asarray(true, dtype=np.float64)
    if true.ndim != 2 or true.shape[1] != 3:
        raise ValueError(f"true must have shape (N, 3), got {true.shape}")
    if not np.all(np.isfinite(true)):
        raise ValueError("true must contain only finite values")
    if not (np.isfinite(rate) and rate > 0):
        raise ValueError(f"rate must be > 0, got {rate}")
    n = true.shape[0]
    bias0 = rng.uniform(-1.0, 1.0, 3) * spec.bias_range
    steps = rng.standard_normal((n, 3)) * (spec.bias_random_walk * np.sqrt(1.0 / rate))
    steps[0] = 0.0
    bias = bias0 + np.cumsum(steps, axis=0)
    noise = rng.standard_normal((n, 3)) * spec.noise_std(rate)
    lsb = np.asarray(spec.lsb)
    lo, hi = spec.count_range
    counts = np.clip(np.rint((true + bias + noise) / lsb), lo, hi).astype(np.int16)
    return Measurement(values=counts * lsb, counts=counts, bias=bias)
