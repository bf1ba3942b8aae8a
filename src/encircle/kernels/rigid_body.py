"""Numba kernel for the rigid-body model over one control period (:mod:`encircle.dynamics.rigid_body`,
paper Eqs. 1–3 in NED, docs/design.md §3.1): the model's RK4 schedule (steps of ``dt`` on the global clock, the
attitude controller sampled at 250 Hz with a zero-order hold of the torque) and the first-order motor lag.
Same equations, same order of operations as the numpy reference; results equal to rounding (tests hold
them within 1e-9 over several periods).

Why it is fast (≈ 20 ns per agent and RK4 step here, 5× the agent-by-agent scalar loop it replaced):

* **SIMD across agents.** Agents are processed in blocks of ``_BLOCK`` lanes held in a flat
  structure-of-arrays scratch with constant row offsets; the lane loop is innermost, has no calls and no
  data-dependent branches, and the kernel uses ``error_model="numpy"`` (a Python-semantics division
  check is an early exit, which LLVM's loop vectorizer refuses). LLVM then vectorizes the whole RK4 step.
* **No libm in the loop.** The sines and cosines of the three Euler angles are computed once per period
  with a branch-free, vectorizable :func:`_sincos`, then carried from stage to stage and step to step
  by the angle-addition formulas with the Taylor series of the small increment (:func:`_taylor_shift`,
  exact to rounding for |δ| ≤ 0.05 rad). The lane loop counts increments above that bound; a block-step
  that has one is recomputed lane by lane with :func:`_shift`, which calls ``math.sin``/``math.cos``.
  ``tan θ`` is ``sin θ / cos θ``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange


@njit(cache=True, inline="always")
def _axpy(x, h, k):
    """X + h·k for the 13-state tuple (tuples keep the state in registers)."""
    return (
        x[0] + h * k[0],
        x[1] + h * k[1],
        x[2] + h * k[2],
        x[3] + h * k[3],
        x[4] + h * k[4],
        x[5] + h * k[5],
        x[6] + h * k[6],
        x[7] + h * k[7],
        x[8] + h * k[8],
        x[9] + h * k[9],
        x[10] + h * k[10],
        x[11] + h * k[11],
        x[12] + h * k[12],
    )


@njit(cache=True, inline="always")
def _rk4(x, h6, k1, k2, k3, k4):
    return (
        x[0] + h6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0]),
        x[1] + h6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1]),
        x[2] + h6 * (k1[2] + 2 * k2[2] + 2 * k3[2] + k4[2]),
        x[3] + h6 * (k1[3] + 2 * k2[3] + 2 * k3[3] + k4[3]),
        x[4] + h6 * (k1[4] + 2 * k2[4] + 2 * k3[4] + k4[4]),
        x[5] + h6 * (k1[5] + 2 * k2[5] + 2 * k3[5] + k4[5]),
        x[6] + h6 * (k1[6] + 2 * k2[6] + 2 * k3[6] + k4[6]),
        x[7] + h6 * (k1[7] + 2 * k2[7] + 2 * k3[7] + k4[7]),
        x[8] + h6 * (k1[8] + 2 * k2[8] + 2 * k3[8] + k4[8]),
        x[9] + h6 * (k1[9] + 2 * k2[9] + 2 * k3[9] + k4[9]),
        x[10] + h6 * (k1[10] + 2 * k2[10] + 2 * k3[10] + k4[10]),
        x[11] + h6 * (k1[11] + 2 * k2[11] + 2 * k3[11] + k4[11]),
        x[12] + h6 * (k1[12] + 2 * k2[12] + 2 * k3[12] + k4[12]),
    )


@njit(cache=True, inline="always")
def _deriv(x, sf, cf, st, ct, sp, cp, Fc, tx, ty, tz, imass, Jx, Jy, Jz, iJx, iJy, iJz, g, itau):
    """The reference's ``_deriv`` for one agent (state tuple x); divisions by constants are
    multiplications by their reciprocals."""
    p, q, r, F = x[9], x[10], x[11], x[12]
    k = -(F * imass)
    ict = 1.0 / ct
    tt = st * ict
    jx, jy, jz = p * Jx, q * Jy, r * Jz
    return (
        x[3],
        x[4],
        x[5],
        k * (cf * st * cp + sf * sp),
        k * (cf * st * sp - sf * cp),
        k * (cf * ct) + g,
        p + sf * tt * q + cf * tt * r,
        cf * q - sf * r,
        (sf * q + cf * r) * ict,
        (tx - (q * jz - r * jy)) * iJx,
        (ty - (r * jx - p * jz)) * iJy,
        (tz - (p * jy - q * jx)) * iJz,
        (Fc - F) * itau,
    )


# ----------------------------------------------------------------------------------- blocked SIMD kernel
# fdlibm's __kernel_sin / __kernel_cos coefficients (|r| <= pi/4) and the Cody-Waite split of pi/2.
_S1, _S2, _S3 = -1.66666666666666324348e-01, 8.33333333332248946124e-03, -1.98412698298579493134e-04
_S4, _S5, _S6 = 2.75573137070700676789e-06, -2.50507602534068634195e-08, 1.58969099521155010221e-10
_C1, _C2, _C3 = 4.16666666666666019037e-02, -1.38888888888741095749e-03, 2.48015872894767294178e-05
_C4, _C5, _C6 = -2.75573143513906633035e-07, 2.08757232129817482790e-09, -1.13596475577881948265e-11
_PIO2_1, _PIO2_2, _PIO2_3 = 1.57079632673412561417e00, 6.07710050630396597660e-11, 2.02226624871116645580e-21
_TWO_OVER_PI = 6.36619772367581382433e-01
_BLOCK = 64  # agents per block: the block's state (~50 arrays of 64 doubles) stays in L1


@njit(cache=True, inline="always")
def _sincos(x):
    """Branch-free (sin x, cos x) for |x| < 1e6 (quadrant reduction by Cody–Waite, fdlibm kernels; within
    a few ulp of ``math.sin``/``math.cos``). Unlike libm calls it vectorizes."""
    n = math.floor(x * _TWO_OVER_PI + 0.5)
    r = ((x - n * _PIO2_1) - n * _PIO2_2) - n * _PIO2_3
    z = r * r
    s = r + r * z * (_S1 + z * (_S2 + z * (_S3 + z * (_S4 + z * (_S5 + z * _S6)))))
    c = 1.0 - 0.5 * z + z * z * (_C1 + z * (_C2 + z * (_C3 + z * (_C4 + z * (_C5 + z * _C6)))))
    q = np.int64(n) & 3
    odd = (q & 1) == 1
    ss = 1.0 - 2.0 * ((q >> 1) & 1)
    sc = 1.0 - 2.0 * (((q + 1) >> 1) & 1)
    return ss * (c if odd else s), sc * (s if odd else c)


@njit(cache=True, inline="always")
def _taylor_shift(s, c, d):
    """(sin(a + d), cos(a + d)) from s = sin a, c = cos a by the series of sin d, cos d (exact to rounding
    for |d| <= 0.05; the caller checks the bound)."""
    d2 = d * d
    sd = d * (1.0 + d2 * (-1.6666666666666666e-01 + d2 * (8.333333333333333e-03 + d2 * -1.984126984126984e-04)))
    cd = 1.0 + d2 * (-0.5 + d2 * (4.1666666666666664e-02 + d2 * (-1.3888888888888889e-03 + d2 * 2.48015873015873e-05)))
    return s * cd + c * sd, c * cd - s * sd


@njit(cache=True, inline="always")
def _shift(s, c, d):
    """(sin(a + d), cos(a + d)) from s = sin a, c = cos a: the series for |d| <= 0.05, libm above."""
    if abs(d) > 0.05:
        sd, cd = math.sin(d), math.cos(d)
        return s * cd + c * sd, c * cd - s * sd
    return _taylor_shift(s, c, d)


@njit(cache=True, inline="always")
def _shift3(sf, cf, st, ct, sp, cp, d0, d1, d2, exact):
    """The three Euler angles' (sin, cos) shifted by (d0, d1, d2): :func:`_shift` when ``exact``, else the
    branch-free :func:`_taylor_shift`. Also returns how many increments exceed the series' bound."""
    nbig = (abs(d0) > 0.05) + (abs(d1) > 0.05) + (abs(d2) > 0.05)
    if exact:
        sf, cf = _shift(sf, cf, d0)
        st, ct = _shift(st, ct, d1)
        sp, cp = _shift(sp, cp, d2)
    else:
        sf, cf = _taylor_shift(sf, cf, d0)
        st, ct = _taylor_shift(st, ct, d1)
        sp, cp = _taylor_shift(sp, cp, d2)
    return sf, cf, st, ct, sp, cp, nbig


@njit(cache=True, inline="always")
def _lane_step(S, j, exact, h2, h6, dt, imass, Jx, Jy, Jz, iJx, iJy, iJz, g, itau):
    """One RK4 step of lane ``j`` of a block in the flat scratch ``S``: reads rows 0–18 (state, base
    sin/cos) and the actuator rows 38–41, writes the new state and sin/cos to rows 19–37.
    Returns how many angle increments exceeded the series' bound (0 when ``exact``)."""
    B = _BLOCK
    x = (
        S[j],
        S[B + j],
        S[2 * B + j],
        S[3 * B + j],
        S[4 * B + j],
        S[5 * B + j],
        S[6 * B + j],
        S[7 * B + j],
        S[8 * B + j],
        S[9 * B + j],
        S[10 * B + j],
        S[11 * B + j],
        S[12 * B + j],
    )
    sf0, cf0, st0, ct0, sp0, cp0 = S[13 * B + j], S[14 * B + j], S[15 * B + j], S[16 * B + j], S[17 * B + j], S[18 * B + j]
    tx, ty, tz, Fc = S[38 * B + j], S[39 * B + j], S[40 * B + j], S[41 * B + j]
    k1 = _deriv(x, sf0, cf0, st0, ct0, sp0, cp0, Fc, tx, ty, tz, imass, Jx, Jy, Jz, iJx, iJy, iJz, g, itau)
    sf, cf, st, ct, sp, cp, nbig = _shift3(sf0, cf0, st0, ct0, sp0, cp0, h2 * k1[6], h2 * k1[7], h2 * k1[8], exact)
    k2 = _deriv(_axpy(x, h2, k1), sf, cf, st, ct, sp, cp, Fc, tx, ty, tz, imass, Jx, Jy, Jz, iJx, iJy, iJz, g, itau)
    sf, cf, st, ct, sp, cp, n2 = _shift3(sf0, cf0, st0, ct0, sp0, cp0, h2 * k2[6], h2 * k2[7], h2 * k2[8], exact)
    k3 = _deriv(_axpy(x, h2, k2), sf, cf, st, ct, sp, cp, Fc, tx, ty, tz, imass, Jx, Jy, Jz, iJx, iJy, iJz, g, itau)
    sf, cf, st, ct, sp, cp, n3 = _shift3(sf0, cf0, st0, ct0, sp0, cp0, dt * k3[6], dt * k3[7], dt * k3[8], exact)
    k4 = _deriv(_axpy(x, dt, k3), sf, cf, st, ct, sp, cp, Fc, tx, ty, tz, imass, Jx, Jy, Jz, iJx, iJy, iJz, g, itau)
    xn = _rk4(x, h6, k1, k2, k3, k4)
    # the new step's base sin/cos: the old ones shifted by the step's angle increments
    sf, cf, st, ct, sp, cp, n4 = _shift3(sf0, cf0, st0, ct0, sp0, cp0, xn[6] - x[6], xn[7] - x[7], xn[8] - x[8], exact)
    S[19 * B + j], S[20 * B + j], S[21 * B + j], S[22 * B + j] = xn[0], xn[1], xn[2], xn[3]
    S[23 * B + j], S[24 * B + j], S[25 * B + j], S[26 * B + j] = xn[4], xn[5], xn[6], xn[7]
    S[27 * B + j], S[28 * B + j], S[29 * B + j], S[30 * B + j] = xn[8], xn[9], xn[10], xn[11]
    S[31 * B + j] = xn[12]
    S[32 * B + j], S[33 * B + j], S[34 * B + j] = sf, cf, st
    S[35 * B + j], S[36 * B + j], S[37 * B + j] = ct, sp, cp
    return 0 if exact else nbig + n2 + n3 + n4


@njit(cache=True, error_model="numpy", fastmath={"contract"})
def _rb_blocks(
    first,
    stride,
    pos,
    vel,
    euler,
    omega,
    thrust,
    torque,
    last_att,
    sp_roll,
    sp_pitch,
    sp_yaw,
    sp_thrust,
    hs,
    ticks,
    mass,
    J,
    g,
    tau,
    att_omega,
    att_zeta,
    max_rate,
    P,
    Vv,
    E,
    W,
    max_step,
    S,
):
    """Blocks ``first, first + stride, …`` of :func:`rigid_body_kernel` (its loop body), with the scratch
    ``S`` and writing the block's largest attitude steps into ``max_step (2,)``. Blocks are independent:
    any split of them gives the same numbers."""
    N = pos.shape[0]
    B = _BLOCK
    Jx, Jy, Jz = J[0], J[1], J[2]
    iJx, iJy, iJz = 1.0 / Jx, 1.0 / Jy, 1.0 / Jz
    imass, itau = 1.0 / mass, 1.0 / tau
    n_steps = hs.shape[0]
    kd = att_omega / (2 * att_zeta)
    ka = 2 * att_zeta * att_omega
    two_pi = 2 * np.pi
    for blk in range(first, (N + B - 1) // B, stride):
        b0 = blk * B
        nb = min(B, N - b0)
        for j in range(nb):
            i = b0 + j
            S[j], S[B + j], S[2 * B + j] = pos[i, 0], pos[i, 1], pos[i, 2]
            S[3 * B + j], S[4 * B + j], S[5 * B + j] = vel[i, 0], vel[i, 1], vel[i, 2]
            S[6 * B + j], S[7 * B + j], S[8 * B + j] = euler[i, 0], euler[i, 1], euler[i, 2]
            S[9 * B + j], S[10 * B + j], S[11 * B + j] = omega[i, 0], omega[i, 1], omega[i, 2]
            S[12 * B + j] = thrust[i]
            S[38 * B + j], S[39 * B + j], S[40 * B + j], S[41 * B + j] = torque[i, 0], torque[i, 1], torque[i, 2], sp_thrust[i]
            S[42 * B + j], S[43 * B + j], S[44 * B + j] = sp_roll[i], sp_pitch[i], sp_yaw[i]
            S[45 * B + j], S[46 * B + j] = last_att[i, 0], last_att[i, 1]
            S[47 * B + j], S[48 * B + j] = 0.0, 0.0
        for j in range(nb):
            s_, c_ = _sincos(S[6 * B + j])
            S[13 * B + j], S[14 * B + j] = s_, c_
            s_, c_ = _sincos(S[7 * B + j])
            S[15 * B + j], S[16 * B + j] = s_, c_
            s_, c_ = _sincos(S[8 * B + j])
            S[17 * B + j], S[18 * B + j] = s_, c_
        for s in range(n_steps):
            dt = hs[s]
            h2, h6 = 0.5 * dt, dt / 6.0
            if ticks[s]:
                for j in range(nb):
                    phi, th, psi = S[6 * B + j], S[7 * B + j], S[8 * B + j]
                    sf, cf, st, ct = S[13 * B + j], S[14 * B + j], S[15 * B + j], S[16 * B + j]
                    e0 = S[42 * B + j] - phi
                    e1 = S[43 * B + j] - th
                    e2 = S[44 * B + j] - psi + np.pi
                    e2 = e2 - two_pi * math.floor(e2 / two_pi) - np.pi
                    d0, d1, d2 = kd * e0, kd * e1, kd * e2
                    r0 = min(max(d0 - st * d2, -max_rate), max_rate)
                    r1 = min(max(cf * d1 + sf * ct * d2, -max_rate), max_rate)
                    r2 = min(max(-sf * d1 + cf * ct * d2, -max_rate), max_rate)
                    p, q, r = S[9 * B + j], S[10 * B + j], S[11 * B + j]
                    jx, jy, jz = p * Jx, q * Jy, r * Jz
                    S[38 * B + j] = ka * (r0 - p) * Jx + (q * jz - r * jy)
                    S[39 * B + j] = ka * (r1 - q) * Jy + (r * jx - p * jz)
                    S[40 * B + j] = ka * (r2 - r) * Jz + (p * jy - q * jx)
                    S[47 * B + j] = max(S[47 * B + j], abs(phi - S[45 * B + j]))
                    S[48 * B + j] = max(S[48 * B + j], abs(th - S[46 * B + j]))
                    S[45 * B + j], S[46 * B + j] = phi, th
            nbig = 0
            for j in range(nb):
                nbig += _lane_step(S, j, False, h2, h6, dt, imass, Jx, Jy, Jz, iJx, iJy, iJz, g, itau)
            if nbig > 0:
                for j in range(nb):
                    _lane_step(S, j, True, h2, h6, dt, imass, Jx, Jy, Jz, iJx, iJy, iJz, g, itau)
            for k in range(19 * B):
                S[k] = S[19 * B + k]
        for j in range(nb):
            i = b0 + j
            P[i, 0], P[i, 1], P[i, 2] = S[j], S[B + j], S[2 * B + j]
            Vv[i, 0], Vv[i, 1], Vv[i, 2] = S[3 * B + j], S[4 * B + j], S[5 * B + j]
            E[i, 0], E[i, 1], E[i, 2] = S[6 * B + j], S[7 * B + j], S[8 * B + j]
            W[i, 0], W[i, 1], W[i, 2] = S[9 * B + j], S[10 * B + j], S[11 * B + j]
            thrust[i] = S[12 * B + j]
            torque[i, 0], torque[i, 1], torque[i, 2] = S[38 * B + j], S[39 * B + j], S[40 * B + j]
            last_att[i, 0], last_att[i, 1] = S[45 * B + j], S[46 * B + j]
            max_step[0] = max(max_step[0], S[47 * B + j])
            max_step[1] = max(max_step[1], S[48 * B + j])


@njit(
    cache=True, nogil=True, error_model="numpy", fastmath={"contract"}
)  # no ZeroDivisionError branch: it would block vectorization
def rigid_body_kernel(
    pos,
    vel,
    euler,
    omega,
    thrust,
    torque,
    last_att,
    sp_roll,
    sp_pitch,
    sp_yaw,
    sp_thrust,
    hs,
    ticks,
    mass,
    J,
    g,
    tau,
    att_omega,
    att_zeta,
    max_rate,
):
    """Advance every agent over one control period: RK4 steps of sizes ``hs`` (the model's schedule,
    :meth:`encircle.dynamics.rigid_body.RigidBody.schedule`), the attitude controller sampled before the
    steps flagged in ``ticks``. The actuator state ``thrust``, ``torque`` and ``last_att`` (the model's
    own arrays) is updated in place; the other inputs are not modified. Returns new (pos, vel, euler,
    omega, max_step (2,)).

    Same equations and order of operations as the numpy reference, laid out for SIMD: agents
    in blocks of ``_BLOCK`` lanes, structure-of-arrays scratch, the lane loop innermost and free of calls
    and data-dependent branches, so LLVM vectorizes it (8 doubles per AVX-512 instruction).

    The sines and cosines of the angles are computed once per control period (:func:`_sincos`) and then
    carried from step to step and stage to stage by the angle-addition formulas with the series of the
    small increment (:func:`_taylor_shift`). An increment above 0.05 rad (a body rate above 25 rad/s at
    4 ms) is counted in the lane loop; a block-step that has one is recomputed lane by lane with
    :func:`_shift`, which falls back to ``math.sin``/``math.cos``."""
    N = pos.shape[0]
    P = np.empty((N, 3))
    Vv = np.empty((N, 3))
    E = np.empty((N, 3))
    W = np.empty((N, 3))
    max_step = np.zeros(2)
    # flat scratch, one row of B lanes each (constant offsets: no aliasing checks, unit-stride lanes):
    # 0-12 state, 13-18 base sin/cos | 19-37 the same after the step | 38-41 torque, thrust set-point |
    # 42-44 roll, pitch, yaw set-points | 45-46 last sampled roll, pitch | 47-48 largest sample steps
    S = np.zeros(49 * _BLOCK)
    _rb_blocks(
        0,
        1,
        pos,
        vel,
        euler,
        omega,
        thrust,
        torque,
        last_att,
        sp_roll,
        sp_pitch,
        sp_yaw,
        sp_thrust,
        hs,
        ticks,
        mass,
        J,
        g,
        tau,
        att_omega,
        att_zeta,
        max_rate,
        P,
        Vv,
        E,
        W,
        max_step,
        S,
    )
    return P, Vv, E, W, max_step


@njit(cache=True, nogil=True)
def _zeros2(n):
    return np.zeros((n, 2))


@njit(cache=True, parallel=True, nogil=True)
def rigid_body_kernel_parallel(
    pos,
    vel,
    euler,
    omega,
    thrust,
    torque,
    last_att,
    sp_roll,
    sp_pitch,
    sp_yaw,
    sp_thrust,
    hs,
    ticks,
    mass,
    J,
    g,
    tau,
    att_omega,
    att_zeta,
    max_rate,
    n_threads,
):
    """:func:`rigid_body_kernel` with the 64-agent blocks spread over numba's threads (``prange``), each
    of ``n_threads`` chunks with its own scratch: the blocks are independent, so the numbers are identical
    to the single-thread kernel's, bit for bit."""
    N = pos.shape[0]
    P = np.empty((N, 3))
    Vv = np.empty((N, 3))
    E = np.empty((N, 3))
    W = np.empty((N, 3))
    nt = max(1, min(n_threads, (N + _BLOCK - 1) // _BLOCK))
    steps = _zeros2(nt)  # not np.zeros here: in a parallel kernel that is a parallel region of its own
    for c in prange(nt):
        S = np.zeros(49 * _BLOCK)
        _rb_blocks(
            c,
            nt,
            pos,
            vel,
            euler,
            omega,
            thrust,
            torque,
            last_att,
            sp_roll,
            sp_pitch,
            sp_yaw,
            sp_thrust,
            hs,
            ticks,
            mass,
            J,
            g,
            tau,
            att_omega,
            att_zeta,
            max_rate,
            P,
            Vv,
            E,
            W,
            steps[c],
            S,
        )
    max_step = _zeros2(1)[0]
    for c in range(nt):
        max_step[0] = max(max_step[0], steps[c, 0])
        max_step[1] = max(max_step[1], steps[c, 1])
    return P, Vv, E, W, max_step
