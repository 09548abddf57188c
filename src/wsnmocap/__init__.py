"""wsnmocap: real-time IMU motion tracking over lossy wireless sensor networks.

Quaternions are Hamilton, scalar first ``[w, x, y, z]``, and rotate sensor-frame
vectors into the earth frame (ENU by default). SI units throughout.
"""

__version__ = "0.1.0"
