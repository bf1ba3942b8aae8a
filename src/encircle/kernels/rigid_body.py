"""Numba kernel for the rigid-body model over one control period (:mod:`encircle.dynamics.rigid_body`,
paper Eqs. 1–3 in NED, DESIGN §3.1): RK4 steps of ``dt`` with the attitude controller on its own clock
(every ``n_att`` physics steps, zero-order hold of the torque) and the first-order motor lag.

The agents are independent over a period, so the kernel runs agent by agent with the whole state in
registers for all substeps; the attitude clock ``k0`` is the model's global physics-step counter, as in
the reference. Same equations, same order of operations.

The sines and cosines dominate the cost (7 per derivative, 4 derivatives per step). They are taken
once per RK4 step at the step's base angles; the stages' angles ``a + δ`` (``δ = ½dt·k`` or ``dt·k``,
a few milliradians) use the angle-addition formulas with ``sin δ``, ``cos δ`` from their Taylor series
(error < 1e-17 for |δ| ≤ 0.05; a larger δ falls back to ``math.sin``/``math.cos``), and ``tan θ`` is
``sin θ / cos θ``. That changes results only at the level of rounding (tests: within 1e-9 of the
reference over several periods) and cuts the transcendental calls from 28 to 6 per step.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True, inline="always")
def _shift(s, c, d):
    """(sin(a + d), cos(a + d)) from s = sin a, c = cos a."""
    if abs(d) > 0.05:
        sd, cd = math.sin(d), math.cos(d)
    else:
        d2 = d * d  # Horner, constant coefficients (no divisions in the hot loop)
        sd = d * (1.0 + d2 * (-1.6666666666666666e-01 + d2 * (8.333333333333333e-03 + d2 * -1.984126984126984e-04)))
        cd = 1.0 + d2 * (-0.5 + d2 * (4.1666666666666664e-02 + d2 * (-1.3888888888888889e-03 + d2 * 2.48015873015873e-05)))
    return s * cd + c * sd, c * cd - s * sd


@njit(cache=True, inline="always")
def _axpy(x, h, k):
    """x + h·k for the 13-state tuple (tuples keep the state in registers)."""
    return (x[0] + h * k[0], x[1] + h * k[1], x[2] + h * k[2], x[3] + h * k[3], x[4] + h * k[4], x[5] + h * k[5], x[6] + h * k[6], x[7] + h * k[7], x[8] + h * k[8], x[9] + h * k[9], x[10] + h * k[10], x[11] + h * k[11], x[12] + h * k[12])


@njit(cache=True, inline="always")
def _rk4(x, h6, k1, k2, k3, k4):
    return (x[0] + h6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0]), x[1] + h6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1]), x[2] + h6 * (k1[2] + 2 * k2[2] + 2 * k3[2] + k4[2]), x[3] + h6 * (k1[3] + 2 * k2[3] + 2 * k3[3] + k4[3]), x[4] + h6 * (k1[4] + 2 * k2[4] + 2 * k3[4] + k4[4]), x[5] + h6 * (k1[5] + 2 * k2[5] + 2 * k3[5] + k4[5]), x[6] + h6 * (k1[6] + 2 * k2[6] + 2 * k3[6] + k4[6]), x[7] + h6 * (k1[7] + 2 * k2[7] + 2 * k3[7] + k4[7]), x[8] + h6 * (k1[8] + 2 * k2[8] + 2 * k3[8] + k4[8]), x[9] + h6 * (k1[9] + 2 * k2[9] + 2 * k3[9] + k4[9]), x[10] + h6 * (k1[10] + 2 * k2[10] + 2 * k3[10] + k4[10]), x[11] + h6 * (k1[11] + 2 * k2[11] + 2 * k3[11] + k4[11]), x[12] + h6 * (k1[12] + 2 * k2[12] + 2 * k3[12] + k4[12]))


@njit(cache=True, inline="always")
def _deriv(x, sf, cf, st, ct, sp, cp, Fc, tx, ty, tz, imass, Jx, Jy, Jz, iJx, iJy, iJz, g, itau):
    """The reference's ``_deriv`` for one agent (state tuple x); divisions by constants are
    multiplications by their reciprocals."""
    p, q, r, F = x[9], x[10], x[11], x[12]
    k = -(F * imass)
    ict = 1.0 / ct
    tt = st * ict
    jx, jy, jz = p * Jx, q * Jy, r * Jz
    return (x[3], x[4], x[5],
            k * (cf * st * cp + sf * sp), k * (cf * st * sp - sf * cp), k * (cf * ct) + g,
            p + sf * tt * q + cf * tt * r, cf * q - sf * r, (sf * q + cf * r) * ict,
            (tx - (q * jz - r * jy)) * iJx, (ty - (r * jx - p * jz)) * iJy, (tz - (p * jy - q * jx)) * iJz,
            (Fc - F) * itau)


@njit(cache=True)
def rigid_body_kernel(pos, vel, euler, omega, thrust, torque, last_att, sp_roll, sp_pitch, sp_yaw, sp_thrust,
                      n_steps, dt, k0, n_att, mass, J, g, tau, att_omega, att_zeta, max_rate):
    """Advance every agent by ``n_steps`` RK4 steps. Inputs are not modified. Returns new
    (pos, vel, euler, omega, thrust, torque, last_att, max_step (2,))."""
    N = pos.shape[0]
    Jx, Jy, Jz = J[0], J[1], J[2]
    iJx, iJy, iJz = 1.0 / Jx, 1.0 / Jy, 1.0 / Jz
    imass, itau = 1.0 / mass, 1.0 / tau
    h2, h6 = 0.5 * dt, dt / 6.0
    P = np.empty((N, 3))
    Vv = np.empty((N, 3))
    E = np.empty((N, 3))
    W = np.empty((N, 3))
    Fo = np.empty(N)
    TQ = np.empty((N, 3))
    LA = np.empty((N, 2))
    max_step = np.zeros(2)
    kd = att_omega / (2 * att_zeta)
    ka = 2 * att_zeta * att_omega
    two_pi = 2 * np.pi
    for i in range(N):
        x = (pos[i, 0], pos[i, 1], pos[i, 2], vel[i, 0], vel[i, 1], vel[i, 2], euler[i, 0], euler[i, 1], euler[i, 2],
             omega[i, 0], omega[i, 1], omega[i, 2], thrust[i])
        tx, ty, tz = torque[i, 0], torque[i, 1], torque[i, 2]
        la0, la1 = last_att[i, 0], last_att[i, 1]
        Fc = sp_thrust[i]
        for s in range(n_steps):
            sf0, cf0 = math.sin(x[6]), math.cos(x[6])
            st0, ct0 = math.sin(x[7]), math.cos(x[7])
            sp0, cp0 = math.sin(x[8]), math.cos(x[8])
            if (k0 + s) % n_att == 0:
                phi, th = x[6], x[7]
                e0 = sp_roll[i] - phi
                e1 = sp_pitch[i] - th
                e2 = sp_yaw[i] - x[8]
                e2 = (e2 + np.pi) % two_pi - np.pi
                d0, d1, d2 = kd * e0, kd * e1, kd * e2
                cf, sf, ct, st = cf0, sf0, ct0, st0
                r0 = d0 - st * d2
                r1 = cf * d1 + sf * ct * d2
                r2 = -sf * d1 + cf * ct * d2
                r0 = min(max(r0, -max_rate), max_rate)
                r1 = min(max(r1, -max_rate), max_rate)
                r2 = min(max(r2, -max_rate), max_rate)
                p, q, r = x[9], x[10], x[11]
                a0 = ka * (r0 - p)
                a1 = ka * (r1 - q)
                a2 = ka * (r2 - r)
                jx, jy, jz = p * Jx, q * Jy, r * Jz
                tx = a0 * Jx + (q * jz - r * jy)
                ty = a1 * Jy + (r * jx - p * jz)
                tz = a2 * Jz + (p * jy - q * jx)
                dd0 = abs(phi - la0)
                dd1 = abs(th - la1)
                if dd0 > max_step[0]:
                    max_step[0] = dd0
                if dd1 > max_step[1]:
                    max_step[1] = dd1
                la0, la1 = phi, th
            k1 = _deriv(x, sf0, cf0, st0, ct0, sp0, cp0, Fc, tx, ty, tz, imass, Jx, Jy, Jz, iJx, iJy, iJz, g, itau)
            sf, cf = _shift(sf0, cf0, h2 * k1[6])
            st, ct = _shift(st0, ct0, h2 * k1[7])
            sp, cp = _shift(sp0, cp0, h2 * k1[8])
            k2 = _deriv(_axpy(x, h2, k1), sf, cf, st, ct, sp, cp, Fc, tx, ty, tz, imass, Jx, Jy, Jz, iJx, iJy, iJz, g, itau)
            sf, cf = _shift(sf0, cf0, h2 * k2[6])
            st, ct = _shift(st0, ct0, h2 * k2[7])
            sp, cp = _shift(sp0, cp0, h2 * k2[8])
            k3 = _deriv(_axpy(x, h2, k2), sf, cf, st, ct, sp, cp, Fc, tx, ty, tz, imass, Jx, Jy, Jz, iJx, iJy, iJz, g, itau)
            sf, cf = _shift(sf0, cf0, dt * k3[6])
            st, ct = _shift(st0, ct0, dt * k3[7])
            sp, cp = _shift(sp0, cp0, dt * k3[8])
            k4 = _deriv(_axpy(x, dt, k3), sf, cf, st, ct, sp, cp, Fc, tx, ty, tz, imass, Jx, Jy, Jz, iJx, iJy, iJz, g, itau)
            x = _rk4(x, h6, k1, k2, k3, k4)
        for a in range(3):
            P[i, a] = x[a]
            Vv[i, a] = x[3 + a]
            E[i, a] = x[6 + a]
            W[i, a] = x[9 + a]
        Fo[i] = x[12]
        TQ[i, 0], TQ[i, 1], TQ[i, 2] = tx, ty, tz
        LA[i, 0], LA[i, 1] = la0, la1
    return P, Vv, E, W, Fo, TQ, LA, max_step
