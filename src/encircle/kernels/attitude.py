"""Numba kernel for ``finalize``: acceleration cap, speed cap, Eq. 36 with tilt/thrust limits
(:mod:`encircle.control.limits`, :mod:`encircle.control.attitude`; docs/design.md §3.5). One pass per agent."""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange


@njit(cache=True, inline="always")
def _finalize_one(
    i, U, vel, yaw, a_max, v_cap, has_cap, h_pred, mass, tan_tilt, max_thrust, has_max_thrust, az_min, g,
    roll, pitch, yaw_out, thrust, accel, flags, capped,
):  # fmt: skip
    """Agent i of :func:`finalize_kernel` (writes row i of the outputs)."""
    ux, uy, uz = U[i, 0], U[i, 1], U[i, 2]
    # clip_norm(U, a_max)
    n = math.sqrt(ux * ux + uy * uy + uz * uz)
    if n > a_max:
        s = a_max / n
        ux *= s
        uy *= s
        uz *= s
        capped[i] = True
    # speed_capped_accel
    if has_cap:
        px = vel[i, 0] + ux * h_pred
        py = vel[i, 1] + uy * h_pred
        pn = math.sqrt(px * px + py * py)
        if pn > v_cap:
            s = v_cap / pn
            ux = (px * s - vel[i, 0]) / h_pred
            uy = (py * s - vel[i, 1]) / h_pred
            capped[i] = True
    # accel_to_attitude
    ax, ay, az = -ux, -uy, -uz
    az += g
    f = 0
    if az < az_min:
        az = az_min
        f |= 4
    hh = math.hypot(ax, ay)
    hmax = az * tan_tilt
    if hh > hmax:
        s = hmax / hh if hh > 0 else hmax
        ax *= s
        ay *= s
        f |= 1
    nrm = math.sqrt(ax * ax + ay * ay + az * az)
    if has_max_thrust:
        amax = max_thrust / mass
        if nrm > amax:
            s = amax / nrm
            ax *= s
            ay *= s
            az *= s
            nrm = amax
            f |= 2
    cy, sy = math.cos(yaw[i]), math.sin(yaw[i])
    pitch[i] = math.atan2(ax * cy + ay * sy, az)
    r = (ax * sy - ay * cy) / nrm
    if r > 1.0:
        r = 1.0
    elif r < -1.0:
        r = -1.0
    roll[i] = math.asin(r)
    yaw_out[i] = yaw[i]
    thrust[i] = mass * nrm
    accel[i, 0] = -ax
    accel[i, 1] = -ay
    accel[i, 2] = -az + g
    flags[i] = f


@njit(cache=True, nogil=True)
def _finalize_outputs(N):
    return (
        np.empty(N),
        np.empty(N),
        np.empty(N),
        np.empty(N),
        np.empty((N, 3)),
        np.zeros(N, dtype=np.int64),
        np.zeros(N, dtype=np.bool_),
    )


@njit(cache=True, nogil=True)
def finalize_kernel(
    U, vel, yaw, a_max, period, v_cap, has_cap, horizon, mass, max_tilt, max_thrust, has_max_thrust, min_thrust_frac, g
):
    """Returns roll, pitch, yaw, thrust, accel (limited command), limited flags, capped mask."""
    N = U.shape[0]
    roll, pitch, yaw_out, thrust, accel, flags, capped = _finalize_outputs(N)
    h_pred = max(horizon, period)
    az_min = min_thrust_frac * g
    tan_tilt = math.tan(max_tilt)
    for i in range(N):
        _finalize_one(
            i, U, vel, yaw, a_max, v_cap, has_cap, h_pred, mass, tan_tilt, max_thrust, has_max_thrust, az_min, g,
            roll, pitch, yaw_out, thrust, accel, flags, capped,
        )  # fmt: skip
    return roll, pitch, yaw_out, thrust, accel, flags, capped


@njit(cache=True, parallel=True, nogil=True)
def finalize_kernel_parallel(
    U, vel, yaw, a_max, period, v_cap, has_cap, horizon, mass, max_tilt, max_thrust, has_max_thrust, min_thrust_frac, g
):
    """:func:`finalize_kernel` with the agents spread over numba's threads (``prange``; agents are
    independent: the same numbers, bit for bit)."""
    N = U.shape[0]
    roll, pitch, yaw_out, thrust, accel, flags, capped = _finalize_outputs(N)
    h_pred = max(horizon, period)
    az_min = min_thrust_frac * g
    tan_tilt = math.tan(max_tilt)
    for i in prange(N):
        _finalize_one(
            i, U, vel, yaw, a_max, v_cap, has_cap, h_pred, mass, tan_tilt, max_thrust, has_max_thrust, az_min, g,
            roll, pitch, yaw_out, thrust, accel, flags, capped,
        )  # fmt: skip
    return roll, pitch, yaw_out, thrust, accel, flags, capped
