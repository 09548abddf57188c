"""Memory layout shared by every fusion filter's compiled kernels.

All filters keep their state in one float64 vector and their settings in
another, so one compiled entry point (``dispatch.step_any``) and the loss-recovery
strategies can drive any of them, read the state and re-seed it.

State vector (``STATE_SIZE`` floats):

========  =======================================================  =========
slice     meaning                                                  unit
========  =======================================================  =========
0:4       orientation q, Hamilton, scalar first, sensor→ENU        –
4:7       gyroscope bias estimate (Mahony: -integral term)         rad/s
7:16      error-state covariance P (EKF, 3×3 row-major, ENU)       rad²
========  =======================================================  =========
"""

STATE_SIZE = 16
PARAM_SIZE = 8

Q = slice(0, 4)
BIAS = slice(4, 7)
COV = slice(7, 16)

# Filter kinds understood by dispatch.step_any.
MADGWICK = 0
MAHONY = 1
EKF = 2

# Index of the "gain" parameter that adaptive-gain strategies scale (β for
# Madgwick, Kp for Mahony). The EKF has no scalar gain; its analogue is P.
GAIN = 0
# Index of the flag "use the magnetometer" (1.0) or IMU-only (0.0).
USE_MAG = 7

# Longest time step a sample may carry, s. A larger one is no IMU sampling
# interval but a broken timestamp (or a resync), and integrating over it would
# overflow the state; such samples are skipped like missing ones.
MAX_DT = 10.0
