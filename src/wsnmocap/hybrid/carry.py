"""Layout of the recovery loop's ``carry`` vector: everything it remembers between calls.

Running a recording in one call or packet by packet in many calls gives
identical results because the loop keeps nothing else (:mod:`.kernel`).
Quaternions in it are scalar first, sensor→ENU; angles rad, times s.
"""

import numpy as np

# Virtual gaps (samples) whose prediction error ``gated`` learns from received data, and the
# ring of recent samples that measures them: the learning reads only every LEARN_STRIDE-th sample of a run (the
# 1st, 7th, 13th, ...: a window's start), so only those are kept, the longest gap's 48/6 + 1 of them.
VGAPS = np.array([6.0, 12.0, 24.0, 48.0])
N_VG = 4
RING = 9
# The statistics (and the references of |acc|, |mag| and the dip) are updated every LEARN_STRIDE-th
# received sample, not every one: the shortest virtual gap, so each sample still lies in a measured window of
# every length, and every length is first measured as early as before (a window of L fits after L + 2 samples).
LEARN_STRIDE = 6

C_GYR = 0  # 0:3 last received gyro, rad/s
C_ACC = 3  # 3:6 last received acc
C_MAG = 6  # 6:9 last received mag
C_HAVE = 9  # 1.0 once a sample was received
C_BOOST = 10  # current extra gain factor (adaptive-gain)
C_GAPQ = 11  # 11:15 output orientation during an open gap
C_LAM = 15  # samples lost so far in the open gap
C_GAPT = 16  # time lost so far in the open gap, s
C_PT = 17  # gated: inclination uncertainty left by gaps, rad²
C_PH = 18  # gated: heading uncertainty left by gaps, rad²
C_GREF = 19  # gated: running reference of |acc|
C_MREF = 20  # gated: running reference of |mag|
C_DREF = 21  # gated: running reference of the dip angle, rad
C_REFOK = 22  # gated: 1.0 once the references were set
C_RUN = 23  # gated: consecutive received samples since the last gap
C_HEAD = 24  # gated: ring index of the newest kept sample
C_VN = 25  # gated: 25:29 running-mean normaliser per virtual gap length
C_VUU = 29  # gated: 29:33 running mean of |u|², u = interp's rotation over the virtual gap, rad²
C_VUY = 33  # gated: 33:37 running mean of u·y, y = the true (gyro-integrated) rotation over it
C_VYY = 37  # gated: 37:41 running mean of |y|²
C_GSUM = 41  # gated: 41:44 running sum of gyro·dt over the run, through the newest sample, rad
C_RINGS = 44  # gated: RING rows of (gyro xyz, that running sum xyz) of the kept samples
C_ABAR = C_RINGS + 6 * RING  # gated: 3 floats, running mean of the measured up direction in the earth frame
C_AVAR = C_ABAR + 3  # gated: its running variance (rad², about the spread angle squared)
C_ACNT = C_ABAR + 4  # gated: samples since the last gap in that running mean
C_LASTQ = C_ABAR + 5  # 4 floats: the last orientation emitted at a received sample
C_TREF = C_LASTQ + 4  # gated: |tan| of the dip reference C_DREF, capped at 5 (kept with it: no tan per sample)
C_DSIN = C_TREF + 1  # gated: sin of C_DREF, kept with it (0 with C_DCOS: not computed yet)
C_DCOS = C_TREF + 2  # gated: cos of C_DREF
C_DTURNS = C_TREF + 3  # gated: reference steps C_DSIN and C_DCOS were carried through since computed afresh
CARRY_SIZE = C_DTURNS + 1
