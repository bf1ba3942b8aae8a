"""Numba kernel for the rigid-body model over one control period (:mod:`encircle.dynamics.rigid_body`,
paper Eqs. 1–3 in NED, DESIGN §3.1): RK4 steps of ``dt`` with the attitude controller on its own clock
(every ``n_att`` physics steps, zero-order hold of the torque) and the first-order motor lag.

The agents are independent over a period, so the kernel runs agent by agent with the whole state in
registers for all substeps; the attitude clock ``k0`` is the model's global physics-step counter, as in
the reference. Same equations, same order of operations.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True, inline="always")
def _deriv(vx, vy, vz, phi, th, psi, p, q, r, F, Fc, tx, ty, tz, mass, Jx, Jy, Jz, g, tau, d):
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(th), math.sin(th)
    cp, sp = math.cos(psi), math.sin(psi)
    k = -(F / mass)
    d[0] = vx
    d[1] = vy
    d[2] = vz
    d[3] = k * (cf * st * cp + sf * sp)
    d[4] = k * (cf * st * sp - sf * cp)
    d[5] = k * (cf * ct) + g
    tt = math.tan(th)
    d[6] = p + sf * tt * q + cf * tt * r
    d[7] = cf * q - sf * r
    d[8] = (sf * q + cf * r) / ct
    # Jw = ω ∘ J ; ω × Jω
    jx, jy, jz = p * Jx, q * Jy, r * Jz
    d[9] = (tx - (q * jz - r * jy)) / Jx
    d[10] = (ty - (r * jx - p * jz)) / Jy
    d[11] = (tz - (p * jy - q * jx)) / Jz
    d[12] = (Fc - F) / tau


@njit(cache=True)
def rigid_body_kernel(pos, vel, euler, omega, thrust, torque, last_att, sp_roll, sp_pitch, sp_yaw, sp_thrust,
                      n_steps, dt, k0, n_att, mass, J, g, tau, att_omega, att_zeta, max_rate):
    """Advance every agent by ``n_steps`` RK4 steps. Inputs are not modified. Returns new
    (pos, vel, euler, omega, thrust, torque, last_att, max_step (2,))."""
    N = pos.shape[0]
    Jx, Jy, Jz = J[0], J[1], J[2]
    P = np.empty((N, 3))
    Vv = np.empty((N, 3))
    E = np.empty((N, 3))
    W = np.empty((N, 3))
    Fo = np.empty(N)
    TQ = np.empty((N, 3))
    LA = np.empty((N, 2))
    max_step = np.zeros(2)
    x = np.empty(13)
    xt = np.empty(13)
    k1 = np.empty(13)
    k2 = np.empty(13)
    k3 = np.empty(13)
    k4 = np.empty(13)
    kd = att_omega / (2 * att_zeta)
    ka = 2 * att_zeta * att_omega
    two_pi = 2 * np.pi
    for i in range(N):
        for a in range(3):
            x[a] = pos[i, a]
            x[3 + a] = vel[i, a]
            x[6 + a] = euler[i, a]
            x[9 + a] = omega[i, a]
        x[12] = thrust[i]
        tx, ty, tz = torque[i, 0], torque[i, 1], torque[i, 2]
        la0, la1 = last_att[i, 0], last_att[i, 1]
        Fc = sp_thrust[i]
        for s in range(n_steps):
            if (k0 + s) % n_att == 0:
                phi, th = x[6], x[7]
                e0 = sp_roll[i] - phi
                e1 = sp_pitch[i] - th
                e2 = sp_yaw[i] - x[8]
                e2 = (e2 + np.pi) % two_pi - np.pi
                d0, d1, d2 = kd * e0, kd * e1, kd * e2
                cf, sf, ct, st = math.cos(phi), math.sin(phi), math.cos(th), math.sin(th)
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
            _deriv(x[3], x[4], x[5], x[6], x[7], x[8], x[9], x[10], x[11], x[12], Fc, tx, ty, tz,
                   mass, Jx, Jy, Jz, g, tau, k1)
            for m in range(13):
                xt[m] = x[m] + 0.5 * dt * k1[m]
            _deriv(xt[3], xt[4], xt[5], xt[6], xt[7], xt[8], xt[9], xt[10], xt[11], xt[12], Fc, tx, ty, tz,
                   mass, Jx, Jy, Jz, g, tau, k2)
            for m in range(13):
                xt[m] = x[m] + 0.5 * dt * k2[m]
            _deriv(xt[3], xt[4], xt[5], xt[6], xt[7], xt[8], xt[9], xt[10], xt[11], xt[12], Fc, tx, ty, tz,
                   mass, Jx, Jy, Jz, g, tau, k3)
            for m in range(13):
                xt[m] = x[m] + dt * k3[m]
            _deriv(xt[3], xt[4], xt[5], xt[6], xt[7], xt[8], xt[9], xt[10], xt[11], xt[12], Fc, tx, ty, tz,
                   mass, Jx, Jy, Jz, g, tau, k4)
            for m in range(13):
                x[m] = x[m] + dt / 6.0 * (k1[m] + 2 * k2[m] + 2 * k3[m] + k4[m])
        for a in range(3):
            P[i, a] = x[a]
            Vv[i, a] = x[3 + a]
            E[i, a] = x[6 + a]
            W[i, a] = x[9 + a]
        Fo[i] = x[12]
        TQ[i, 0], TQ[i, 1], TQ[i, 2] = tx, ty, tz
        LA[i, 0], LA[i, 1] = la0, la1
    return P, Vv, E, W, Fo, TQ, LA, max_step
