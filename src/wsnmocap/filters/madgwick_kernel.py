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
``|p|² - 2k p·∇ + (β dt)²`` instead of after the correction. These are
reorderings of the paper's arithmetic, not approximations: against the
straightforward form the quaternions differ in the last bits (≤ 3e-15 over
100,000 samples of benchmarks/run.py's sequence).

Fused multiply-adds are written out (:func:`fma`, rounded once) where LLVM fused them
when the step was compiled with ``fastmath={"contract"}`` (up to session 13), and the
step is compiled without fastmath, so every caller it is inlined into computes the
same bits: which product LLVM fuses depends on the order its Reassociate pass gives
a sum's operands, which differs from function to function. A caller compiled with
``contract`` would fuse more products and change them: inline the step only into
functions compiled without fastmath (tests/test_madgwick_batch_bits.py holds the bits).
"""

from llvmlite import ir
import numpy as np
from numba import njit, types
from numba.extending import intrinsic

# r = frames.frame_rotation("ENU", "NWU") = -90° about z: x_nwu = y_enu, y_nwu = -x_enu.
_RW = np.sqrt(0.5)
_RZ = -np.sqrt(0.5)


@intrinsic
def fma(typingctx, a, b, c):
    """``a·b + c`` rounded once (LLVM's ``llvm.fma.f64``: one instruction on x86-64 with FMA, libm's ``fma`` elsewhere)."""
    sig = types.float64(types.float64, types.float64, types.float64)

    def codegen(context, builder, signature, args):
        f64 = ir.DoubleType()
        fn = builder.module.declare_intrinsic("llvm.fma", [f64], ir.FunctionType(f64, [f64, f64, f64]))
        return builder.call(fn, args)

    return sig, codegen


@njit(cache=True, inline="always")
def _gravity_jt(q1, q2, q3, q4, u1, u2, u3):
    """½ J_gᵀ u: J_g the Jacobian of Rᵀ's up column (paper eq. 26)."""
    return (fma(q2, u2, -(q3 * u1)), fma(-2.0 * q2, u3, fma(q4, u1, q1 * u2)),
            fma(-2.0 * q3, u3, fma(q4, u2, -(q1 * u1))), fma(q2, u1, q3 * u2))


@njit(cache=True, inline="always")
def _north_jt(q1, q2, q3, q4, v1, v2, v3):
    """½ J_cᵀ v: J_c the Jacobian of Rᵀ's north column [1-2(q3²+q4²), 2(q2q3-q1q4), 2(q1q3+q2q4)]."""
    return (fma(q3, v3, -(q4 * v2)), fma(q3, v2, q4 * v3),
            fma(-2.0 * q3, v1, fma(q2, v2, q1 * v3)), fma(-2.0 * q4, v1, fma(q2, v3, -(q1 * v2))))


@njit(cache=True, inline="always")
def _marg_gradient(q1, q2, q3, q4, f1, f2, f3, g1, g2, g3, mx, my, mz):
    """½ (J_gᵀ f_g + J_bᵀ f_b) for the NWU state q and the unit field m (paper eqs. 25-34).

    ``f`` is the gravity error, ``g`` Rᵀ's up column (f = g - â). With the
    reference b = [bx, 0, bz] and c Rᵀ's north column, f_b = bx·c + (bz·g - m̂),
    affine in bx, so the gradient is S0 + bx·S1 (the square root runs alongside).
    """
    # Earth-frame field h = q ⊗ m ⊗ q* (NWU); reference b = [√(hx²+hy²), 0, hz].
    tx = 2.0 * fma(q3, mz, -(q4 * my))
    ty = 2.0 * fma(q4, mx, -(q2 * mz))
    tz = 2.0 * fma(q2, my, -(q3 * mx))
    hx = fma(q1, tx, mx) + fma(q3, tz, -(q4 * ty))
    hy = fma(q1, ty, my) + fma(q4, tx, -(q2 * tz))
    bz = fma(q1, tz, mz) + fma(q2, ty, -(q3 * tx))
    bx2 = fma(hx, hx, hy * hy)
    c1 = 1.0 - 2.0 * fma(q4, q4, q3 * q3)
    c2 = 2.0 * fma(q2, q3, -(q1 * q4))
    c3 = 2.0 * (q1 * q3 + q2 * q4)
    r1 = fma(bz, g1, -mx)
    r2 = fma(bz, g2, -my)
    r3 = fma(bz, g3, -mz)
    a1, a2, a3, a4 = _gravity_jt(q1, q2, q3, q4, fma(bz, r1, f1), fma(bz, r2, f2), fma(bz, r3, f3))
    c1j, c2j, c3j, c4j = _north_jt(q1, q2, q3, q4, c1, c2, c3)
    b1, b2, b3, b4 = _gravity_jt(q1, q2, q3, q4, bz * c1, bz * c2, bz * c3)
    d1, d2, d3, d4 = _north_jt(q1, q2, q3, q4, r1, r2, r3)
    bx = np.sqrt(bx2)
    return (fma(bx, b1 + d1, fma(bx2, c1j, a1)), fma(bx, b2 + d2, fma(bx2, c2j, a2)),
            fma(bx, b3 + d3, fma(bx2, c3j, a3)), fma(bx, b4 + d4, fma(bx2, c4j, a4)))


@njit(cache=True, inline="always")
def _gyro_prediction(w0, w1, w2, w3, gx, gy, gz, dt):
    """p = q + ½ q ⊗ [0, ω] dt (not normalised)."""
    hdt = 0.5 * dt
    return (fma(hdt, fma(-w3, gz, fma(-w1, gx, -(w2 * gy))), w0), fma(hdt, fma(-w3, gy, fma(w0, gx, w2 * gz)), w1),
            fma(hdt, fma(w3, gx, fma(w0, gy, -(w1 * gz))), w2), fma(hdt, fma(-w2, gx, fma(w0, gz, w1 * gy)), w3))


@njit(cache=True, inline="always")
def _nwu(w0, w1, w2, w3):
    """The NWU form r ⊗ q of the ENU state: q1..q4 in the paper's notation."""
    return _RW * w0 - _RZ * w3, _RW * w1 - _RZ * w2, _RW * w2 + _RZ * w1, _RW * w3 + _RZ * w0


@njit(cache=True, inline="always")
def acc_mag_terms(ax, ay, az, mx, my, mz, use_mag):
    """The step's terms that do not depend on the state: ``(1/|a|, m̂x, m̂y, m̂z, mag_ok)``.

    ``1/|a|`` is 0 where the accelerometer row has zero norm or is not finite (a gyro-only
    step); ``mag_ok`` is false where the magnetometer row has zero norm, is not finite or
    ``use_mag`` is false (the IMU update), and m̂ is then NaN.
    """
    an = np.sqrt(fma(az, az, fma(ax, ax, ay * ay)))
    ia = 1.0 / an if an > 0.0 and np.isfinite(an) else 0.0
    mn = np.sqrt(fma(mz, mz, fma(mx, mx, my * my)))
    if use_mag and mn > 0.0 and np.isfinite(mn):
        im = 1.0 / mn
        return ia, mx * im, my * im, mz * im, True
    return ia, np.nan, np.nan, np.nan, False


@njit(cache=True, inline="always")
def _corrected(gx, gy, gz, ax, ay, az, ia, mx, my, mz, mag_ok, dt, beta, w0, w1, w2, w3):
    """The step before its normalisation, given :func:`acc_mag_terms` (m the unit field), from ``w`` (Hamilton,
    scalar first ``[w, x, y, z]``, sensor→ENU): p (4 floats, the same form, not normalised) and |p|²."""
    p0, p1, p2, p3 = _gyro_prediction(w0, w1, w2, w3, gx, gy, gz, dt)
    n2 = fma(p0, p0, p1 * p1) + fma(p3, p3, p2 * p2)
    if ia > 0.0:
        q1, q2, q3, q4 = _nwu(w0, w1, w2, w3)
        # Rᵀ's up column g and the gravity objective f_g = g - â (paper eq. 25).
        g1 = 2.0 * (q2 * q4 - q1 * q3)
        g2 = 2.0 * fma(q1, q2, q3 * q4)
        g3 = 1.0 - 2.0 * fma(q2, q2, q3 * q3)
        f1 = fma(-ax, ia, g1)
        f2 = fma(-ay, ia, g2)
        f3 = fma(-az, ia, g3)
        if mag_ok:
            s1, s2, s3, s4 = _marg_gradient(q1, q2, q3, q4, f1, f2, f3, g1, g2, g3, mx, my, mz)
        else:
            s1, s2, s3, s4 = _gravity_jt(q1, q2, q3, q4, f1, f2, f3)
        sn = np.sqrt(fma(s1, s1, s2 * s2) + fma(s3, s3, s4 * s4))
        if sn > 0.0:
            # Back to the ENU form, e = r* ⊗ s, and the step p -= β dt e/|e|.
            e0 = _RW * s1 + _RZ * s4
            ex = _RW * s2 + _RZ * s3
            ey = _RW * s3 - _RZ * s2
            ez = _RW * s4 - _RZ * s1
            bdt = beta * dt
            k = bdt / sn
            pe = fma(p1, ex, p0 * e0) + fma(p2, ey, p3 * ez)
            n2 = fma(-2.0 * k, pe, fma(bdt, bdt, n2))
            p0 = fma(-k, e0, p0)
            p1 = fma(-k, ex, p1)
            p2 = fma(-k, ey, p2)
            p3 = fma(-k, ez, p3)
    return p0, p1, p2, p3, n2


@njit(cache=True, inline="always")
def normalised(p0, p1, p2, p3, n2, w0, w1, w2, w3):
    """``p / |p|`` from ``n2 = |p|²``, or ``w`` where the step overflowed (n2 not a positive finite number); both
    quaternions Hamilton, scalar first ``[w, x, y, z]``, sensor→ENU."""
    if not (n2 > 0.0 and np.isfinite(n2)):
        return w0, w1, w2, w3
    n = 1.0 / np.sqrt(n2)
    return p0 * n, p1 * n, p2 * n, p3 * n


@njit(cache=True)
def madgwick_update(state, gx, gy, gz, ax, ay, az, mx, my, mz, dt, beta, use_mag):
    """One Madgwick step on ``state[0:4]`` (Hamilton, scalar-first ``[w, x, y, z]``, sensor→ENU), in place.

    gyro in rad/s (sensor frame), acc and mag in any unit (normalised here), ``dt`` in s, ``beta`` in rad/s. An
    accelerometer row of zero norm or NaN gives a gyro-only step; a magnetometer row of zero norm or NaN (or
    ``use_mag`` false) gives the IMU update. A step that overflows leaves ``state`` as it was and stores nothing:
    returning the old quaternion to store keeps the four inputs alive through the whole step, spills them
    and cost ``hold`` 1-4 % (session 14, against 1d7c2e2's machine code).
    """
    ia, mhx, mhy, mhz, mag_ok = acc_mag_terms(ax, ay, az, mx, my, mz, use_mag)
    p0, p1, p2, p3, n2 = _corrected(gx, gy, gz, ax, ay, az, ia, mhx, mhy, mhz, mag_ok, dt, beta,
                                    state[0], state[1], state[2], state[3])
    if not (n2 > 0.0 and np.isfinite(n2)):
        return
    n = 1.0 / np.sqrt(n2)
    state[0] = p0 * n
    state[1] = p1 * n
    state[2] = p2 * n
    state[3] = p3 * n


@njit(cache=True, inline="always")
def madgwick_terms_row(gyr, acc, dt, k, ia, mx, my, mz, mag_ok, beta, w0, w1, w2, w3):
    """:func:`madgwick_update`'s step on row ``k`` of ``(N, 3)`` gyr, acc and ``(N,)`` dt given the row's
    :func:`acc_mag_terms`, from ``(w0, w1, w2, w3)`` (Hamilton, scalar first, sensor→ENU): the next quaternion, 4
    floats (``w`` where the step overflowed)."""
    ax, ay, az = acc[k, 0], acc[k, 1], acc[k, 2]
    p0, p1, p2, p3, n2 = _corrected(gyr[k, 0], gyr[k, 1], gyr[k, 2], ax, ay, az, ia, mx, my, mz, mag_ok, dt[k], beta,
                                    w0, w1, w2, w3)
    return normalised(p0, p1, p2, p3, n2, w0, w1, w2, w3)
