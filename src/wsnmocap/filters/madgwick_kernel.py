"""Compiled update of Madgwick's gradient-descent filter (MARG and IMU).

Equations are those of the paper (Madgwick, Harrison, Vaidyanathan 2011,
eqs. 25-34 of the 2010 report), not of the widely copied C code: the C code's
``_2bx = sqrt(hx*hx + hy*hy)`` is bx, not 2·bx, so its magnetic reference is
half the size the paper prescribes. Here ``bx = sqrt(hx² + hy²)``, ``bz = hz``.

The paper's earth frame has x towards magnetic north and z up (NWU). The
filter's public state is ENU; the gradient step is computed on the NWU form
``q_nwu = r ⊗ q`` and rotated back (``r`` is a constant 90° turn about z),
which is exactly equivalent because the objective is frame-equivariant.

Speed (the update is one long chain of dependent operations, so its latency
is the cost): the gradient is factored as ``s = J_gᵀ u + J_cᵀ v`` (``J_c`` the
Jacobian of Rᵀ's north column), and, because the field error is affine in
``bx = √(hx²+hy²)``, as ``s = S0 + bx·S1`` with S0 and S1 computed while the
square root is in flight; the norm of the corrected quaternion comes from
``|p|² - 2k p·∇ + (β dt)²`` instead of after the correction. Multiply-adds may
be fused (``fastmath={"contract"}``; NaN/inf semantics unchanged). These are
reorderings of the paper's arithmetic, not approximations: against the
straightforward form the quaternions differ in the last bits (≤ 3e-15 over
100,000 samples of benchmarks/run.py's sequence).
"""

import platform

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.extending import intrinsic

# r = frames.frame_rotation("ENU", "NWU") = -90° about z: x_nwu = y_enu, y_nwu = -x_enu.
_RW = np.sqrt(0.5)
_RZ = -np.sqrt(0.5)
FASTMATH = {"contract"}  # fused multiply-add allowed; no change to NaN/inf handling


@njit(cache=True, inline="always")
def _gravity_jt(q1, q2, q3, q4, u1, u2, u3):
    """½ J_gᵀ u: J_g the Jacobian of Rᵀ's up column (paper eq. 26)."""
    return (q2 * u2 - q3 * u1, (q4 * u1 + q1 * u2) - 2.0 * q2 * u3,
            (q4 * u2 - q1 * u1) - 2.0 * q3 * u3, q2 * u1 + q3 * u2)


@njit(cache=True, inline="always")
def _north_jt(q1, q2, q3, q4, v1, v2, v3):
    """½ J_cᵀ v: J_c the Jacobian of Rᵀ's north column [1-2(q3²+q4²), 2(q2q3-q1q4), 2(q1q3+q2q4)]."""
    return (q3 * v3 - q4 * v2, q3 * v2 + q4 * v3,
            (q2 * v2 + q1 * v3) - 2.0 * q3 * v1, (q2 * v3 - q1 * v2) - 2.0 * q4 * v1)


@njit(cache=True, inline="always", fastmath=FASTMATH)
def _marg_gradient(q1, q2, q3, q4, f1, f2, f3, g1, g2, g3, mx, my, mz):
    """½ (J_gᵀ f_g + J_bᵀ f_b) for the NWU state q and the unit field m (paper eqs. 25-34).

    ``f`` is the gravity error, ``g`` Rᵀ's up column (f = g - â). With the
    reference b = [bx, 0, bz] and c Rᵀ's north column, f_b = bx·c + (bz·g - m̂),
    affine in bx, so the gradient is S0 + bx·S1 (the square root runs alongside).
    """
    # Earth-frame field h = q ⊗ m ⊗ q* (NWU); reference b = [√(hx²+hy²), 0, hz].
    tx = 2.0 * (q3 * mz - q4 * my)
    ty = 2.0 * (q4 * mx - q2 * mz)
    tz = 2.0 * (q2 * my - q3 * mx)
    hx = (mx + q1 * tx) + (q3 * tz - q4 * ty)
    hy = (my + q1 * ty) + (q4 * tx - q2 * tz)
    bz = (mz + q1 * tz) + (q2 * ty - q3 * tx)
    bx2 = hx * hx + hy * hy
    c1 = 1.0 - 2.0 * (q3 * q3 + q4 * q4)
    c2 = 2.0 * (q2 * q3 - q1 * q4)
    c3 = 2.0 * (q1 * q3 + q2 * q4)
    r1 = bz * g1 - mx
    r2 = bz * g2 - my
    r3 = bz * g3 - mz
    a1, a2, a3, a4 = _gravity_jt(q1, q2, q3, q4, f1 + bz * r1, f2 + bz * r2, f3 + bz * r3)
    c1j, c2j, c3j, c4j = _north_jt(q1, q2, q3, q4, c1, c2, c3)
    b1, b2, b3, b4 = _gravity_jt(q1, q2, q3, q4, bz * c1, bz * c2, bz * c3)
    d1, d2, d3, d4 = _north_jt(q1, q2, q3, q4, r1, r2, r3)
    bx = np.sqrt(bx2)
    return ((a1 + bx2 * c1j) + bx * (b1 + d1), (a2 + bx2 * c2j) + bx * (b2 + d2),
            (a3 + bx2 * c3j) + bx * (b3 + d3), (a4 + bx2 * c4j) + bx * (b4 + d4))


@njit(cache=True, inline="always", fastmath=FASTMATH)
def _gyro_prediction(w0, w1, w2, w3, gx, gy, gz, dt):
    """p = q + ½ q ⊗ [0, ω] dt (not normalised)."""
    hdt = 0.5 * dt
    return (w0 + hdt * ((-w1 * gx - w2 * gy) - w3 * gz), w1 + hdt * ((w0 * gx + w2 * gz) - w3 * gy),
            w2 + hdt * ((w0 * gy - w1 * gz) + w3 * gx), w3 + hdt * ((w0 * gz + w1 * gy) - w2 * gx))


@njit(cache=True, inline="always", fastmath=FASTMATH)
def _nwu(w0, w1, w2, w3):
    """The NWU form r ⊗ q of the ENU state: q1..q4 in the paper's notation."""
    return _RW * w0 - _RZ * w3, _RW * w1 - _RZ * w2, _RW * w2 + _RZ * w1, _RW * w3 + _RZ * w0


@njit(cache=True, inline="always", fastmath=FASTMATH)
def _corrected(gx, gy, gz, ax, ay, az, mx, my, mz, dt, beta, use_mag, w0, w1, w2, w3):
    """The step before its normalisation: the corrected quaternion p (4 floats) and |p|², 5 floats."""
    p0, p1, p2, p3 = _gyro_prediction(w0, w1, w2, w3, gx, gy, gz, dt)
    n2 = (p0 * p0 + p1 * p1) + (p2 * p2 + p3 * p3)
    an = np.sqrt(ax * ax + ay * ay + az * az)
    if an > 0.0 and np.isfinite(an):
        ia = 1.0 / an
        q1, q2, q3, q4 = _nwu(w0, w1, w2, w3)
        # Rᵀ's up column g and the gravity objective f_g = g - â (paper eq. 25).
        g1 = 2.0 * (q2 * q4 - q1 * q3)
        g2 = 2.0 * (q1 * q2 + q3 * q4)
        g3 = 1.0 - 2.0 * (q2 * q2 + q3 * q3)
        f1 = g1 - ax * ia
        f2 = g2 - ay * ia
        f3 = g3 - az * ia
        mn = np.sqrt(mx * mx + my * my + mz * mz)
        if use_mag and mn > 0.0 and np.isfinite(mn):
            im = 1.0 / mn
            s1, s2, s3, s4 = _marg_gradient(q1, q2, q3, q4, f1, f2, f3, g1, g2, g3, mx * im, my * im, mz * im)
        else:
            s1, s2, s3, s4 = _gravity_jt(q1, q2, q3, q4, f1, f2, f3)
        sn = np.sqrt((s1 * s1 + s2 * s2) + (s3 * s3 + s4 * s4))
        if sn > 0.0:
            # Back to the ENU form, e = r* ⊗ s, and the step p -= β dt e/|e|.
            e0 = _RW * s1 + _RZ * s4
            ex = _RW * s2 + _RZ * s3
            ey = _RW * s3 - _RZ * s2
            ez = _RW * s4 - _RZ * s1
            bdt = beta * dt
            k = bdt / sn
            pe = (p0 * e0 + p1 * ex) + (p2 * ey + p3 * ez)
            n2 = (n2 + bdt * bdt) - 2.0 * k * pe
            p0 -= k * e0
            p1 -= k * ex
            p2 -= k * ey
            p3 -= k * ez
    return p0, p1, p2, p3, n2


@njit(cache=True, inline="always", fastmath=FASTMATH)
def madgwick_step(gx, gy, gz, ax, ay, az, mx, my, mz, dt, beta, use_mag, w0, w1, w2, w3):
    """One Madgwick step from the scalar-first sensor→ENU quaternion ``(w0, w1, w2, w3)``: the next one, 4 floats.

    gyro in rad/s (sensor frame), acc and mag in any unit (normalised here),
    ``dt`` in s, ``beta`` in rad/s. An accelerometer row of zero norm or NaN
    gives a gyro-only step; a magnetometer row of zero norm or NaN (or
    ``use_mag`` false) gives the IMU update; a step that overflows returns the
    quaternion it was given. Inlined, so it takes its caller's fastmath flags:
    call it from :func:`madgwick_update` or :func:`madgwick_row`.
    """
    p0, p1, p2, p3, n2 = _corrected(gx, gy, gz, ax, ay, az, mx, my, mz, dt, beta, use_mag, w0, w1, w2, w3)
    if not (n2 > 0.0 and np.isfinite(n2)):
        # An absurd gyro value overflowed the step: keep the last good state.
        return w0, w1, w2, w3
    n = 1.0 / np.sqrt(n2)
    return p0 * n, p1 * n, p2 * n, p3 * n


@njit(cache=True, fastmath=FASTMATH)
def madgwick_update(state, gx, gy, gz, ax, ay, az, mx, my, mz, dt, beta, use_mag):
    """One Madgwick step on ``state[0:4]`` (scalar-first sensor→ENU quaternion), in place (:func:`madgwick_step`).

    Its own compiled function (the recovery loop, compiled without fastmath, calls it). A step that
    overflows leaves ``state`` as it was and stores nothing: returning the old quaternion to store
    (:func:`madgwick_step`'s form) keeps the four inputs alive through the whole step, spills them
    and cost ``hold`` 1-4 % (session 14, against 1d7c2e2's machine code).
    """
    p0, p1, p2, p3, n2 = _corrected(gx, gy, gz, ax, ay, az, mx, my, mz, dt, beta, use_mag,
                                    state[0], state[1], state[2], state[3])
    if not (n2 > 0.0 and np.isfinite(n2)):
        return
    n = 1.0 / np.sqrt(n2)
    state[0] = p0 * n
    state[1] = p1 * n
    state[2] = p2 * n
    state[3] = p3 * n


# The register class of a float64 in an inline-asm constraint, per target (None: no such pin, see _pin).
# platform.machine() spells a target differently per system (x86_64, AMD64, amd64; aarch64, arm64, ARM64).
_FLOAT_REG = {"x86_64": "x", "amd64": "x", "aarch64": "w", "arm64": "w"}.get(platform.machine().lower())


@intrinsic
def _pin(typingctx, x):
    """``x`` itself, through an empty inline-asm statement that LLVM must keep in place.

    LLVM's Reassociate pass orders the operands of each sum by rank: arguments by
    position, then instructions that read memory (loads, calls it cannot see
    into) by their place in the code, everything else by its operands' highest
    rank. The order decides which of two products a multiply-add fuses, so the
    same step fused in another function can differ in the last bit. A pin gives
    its value the rank of its place, as a load has. On a target without a known
    float register class (``_FLOAT_REG`` None) it is ``x`` with no statement:
    the batch is then the same step within the last bits, not bit for bit.
    """
    sig = types.float64(types.float64)

    def codegen(context, builder, signature, args):
        if _FLOAT_REG is None:
            return args[0]
        fn = ir.InlineAsm(ir.FunctionType(ir.DoubleType(), [ir.DoubleType()]), "", f"={_FLOAT_REG},0")
        return builder.call(fn, args)

    return sig, codegen


@njit(cache=True, inline="always")
def madgwick_row(gyr, acc, mag, dt, k, beta, use_mag, w0, w1, w2, w3):
    """:func:`madgwick_step` on row ``k`` of ``(N, 3)`` gyr, acc, mag and ``(N,)`` dt, for loops that keep the quaternion in registers.

    Gives the bits :func:`madgwick_update` gives: the caller must be compiled with
    ``fastmath=FASTMATH`` (an inlined function takes its caller's flags), and the
    inputs are pinned (:func:`_pin`) in the order :func:`madgwick_update` ranks
    them: the sample (gyr, acc, mag, dt) as its arguments, then β, then the state's four loads.
    """
    gx, gy, gz = gyr[k, 0], gyr[k, 1], gyr[k, 2]
    ax, ay, az = acc[k, 0], acc[k, 1], acc[k, 2]
    mx, my, mz = mag[k, 0], mag[k, 1], mag[k, 2]
    h = _pin(dt[k])
    b = _pin(beta)
    return madgwick_step(gx, gy, gz, ax, ay, az, mx, my, mz, h, b, use_mag, _pin(w0), _pin(w1), _pin(w2), _pin(w3))
