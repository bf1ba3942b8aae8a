"""Rigid-body quadrotor (paper Eqs. 1–3 in NED) with a 250 Hz attitude controller.

State per agent: p, v (NED), Ψ = (φ, θ, ψ) ZYX Euler, Ω body rates (FRD)::

    ṗ = v,   m v̇ = m g e3 − F R(Ψ) e3,   Ψ̇ = Y(Ψ) Ω,   J Ω̇ = −Ω × JΩ + Γ

The attitude controller runs at ``attitude_hz`` (default 250 Hz) on its own clock, holding the torque
between its samples (zero-order hold): ``Γ = J (K_p (Ψ_d − Ψ) − K_d Ω) + Ω × JΩ`` with the angle error
mapped to body rates through ``Y(Ψ)⁻¹``, and the body-rate and torque limits applied. Thrust follows
the set-point through a first-order motor lag. Integration: classical RK4 with step ``dt``
(default 2 ms; ``dt`` must divide the attitude period and the control period).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from encircle.control.attitude import AttitudeSetpoint
from encircle.dynamics.base import StepInfo, SwarmState
from encircle.frames import GRAVITY


@dataclass(frozen=True)
class RigidBodyParams:
    mass: float = 1.5  # kg
    inertia: tuple[float, float, float] = (0.029, 0.029, 0.055)  # kg m², diag(J)
    attitude_hz: float = 250.0
    dt: float = 0.002  # s, RK4 step
    att_omega: float = 18.0  # rad/s, attitude loop natural frequency
    att_zeta: float = 0.9
    max_rate: float = np.deg2rad(220.0)  # rad/s, body-rate limit of the inner loop
    motor_tau: float = 0.02  # s, thrust lag


def _euler_dot(euler: np.ndarray, omega: np.ndarray) -> np.ndarray:
    phi, theta = euler[:, 0], euler[:, 1]
    cf, sf = np.cos(phi), np.sin(phi)
    ct, tt = np.cos(theta), np.tan(theta)
    p, q, r = omega[:, 0], omega[:, 1], omega[:, 2]
    return np.stack([p + sf * tt * q + cf * tt * r, cf * q - sf * r, (sf * q + cf * r) / ct], axis=1)


def _thrust_dir(euler: np.ndarray) -> np.ndarray:
    """``R(Ψ) e3``, the third column of the ZYX rotation matrix."""
    phi, theta, psi = euler[:, 0], euler[:, 1], euler[:, 2]
    cf, sf = np.cos(phi), np.sin(phi)
    ct, st = np.cos(theta), np.sin(theta)
    cp, sp = np.cos(psi), np.sin(psi)
    return np.stack([cf * st * cp + sf * sp, cf * st * sp - sf * cp, cf * ct], axis=1)


class RigidBody:
    name = "rigid_body"

    def __init__(self, params: RigidBodyParams = RigidBodyParams()):
        self.p = params
        self.mass = params.mass
        self.J = np.asarray(params.inertia, dtype=float)
        self.n_att = int(round(1.0 / (params.attitude_hz * params.dt)))
        if abs(self.n_att * params.dt * params.attitude_hz - 1.0) > 1e-9:
            raise ValueError("dt must divide the attitude-loop period")
        self._thrust: np.ndarray | None = None
        self._torque: np.ndarray | None = None
        self._k = 0  # physics-step counter, phase of the attitude clock
        self._last_att: np.ndarray | None = None

    def reset(self) -> None:
        self._thrust = None
        self._torque = None
        self._k = 0
        self._last_att = None

    def _attitude_control(self, euler, omega, sp: AttitudeSetpoint) -> np.ndarray:
        w, z = self.p.att_omega, self.p.att_zeta
        err = np.stack([sp.roll, sp.pitch, sp.yaw], axis=1) - euler
        err[:, 2] = (err[:, 2] + np.pi) % (2 * np.pi) - np.pi
        # desired Euler-angle rates -> body rates through Y(Ψ)^-1 (small-angle exact at hover)
        psi_dot_d = (w / (2 * z)) * err
        phi, theta = euler[:, 0], euler[:, 1]
        cf, sf, ct, st = np.cos(phi), np.sin(phi), np.cos(theta), np.sin(theta)
        rate_d = np.stack(
            [
                psi_dot_d[:, 0] - st * psi_dot_d[:, 2],
                cf * psi_dot_d[:, 1] + sf * ct * psi_dot_d[:, 2],
                -sf * psi_dot_d[:, 1] + cf * ct * psi_dot_d[:, 2],
            ],
            axis=1,
        )
        rate_d = np.clip(rate_d, -self.p.max_rate, self.p.max_rate)
        alpha = 2 * z * w * (rate_d - omega)
        Jw = omega * self.J
        return alpha * self.J + np.cross(omega, Jw)

    def _deriv(self, pos, vel, euler, omega, thrust, F_cmd, torque):
        acc = -(thrust / self.mass)[:, None] * _thrust_dir(euler)
        acc[:, 2] += GRAVITY
        deul = _euler_dot(euler, omega)
        Jw = omega * self.J
        domega = (torque - np.cross(omega, Jw)) / self.J
        dthrust = (F_cmd - thrust) / self.p.motor_tau
        return vel, acc, deul, domega, dthrust

    def _prepare(self, state: SwarmState, T: float) -> tuple[float, int, int]:
        """(dt, physics steps in T, N); checks dt divides T and starts the actuator state on first use."""
        dt = self.p.dt
        n_steps = int(round(T / dt))
        if abs(n_steps * dt - T) > 1e-9:
            raise ValueError(f"physics dt {dt} must divide the control period {T}")
        N = state.n
        if self._thrust is None or len(self._thrust) != N:
            self._thrust = np.full(N, self.mass * GRAVITY)
            self._torque = np.zeros((N, 3))
            self._last_att = state.euler[:, :2].copy()
        return dt, n_steps, N

    def step(self, state: SwarmState, sp: AttitudeSetpoint, T: float) -> tuple[SwarmState, StepInfo]:
        dt, n_steps, N = self._prepare(state, T)
        pos, vel, eul, om = state.pos.copy(), state.vel.copy(), state.euler.copy(), state.omega.copy()
        F, tq = self._thrust, self._torque
        Fc = sp.thrust
        max_step = np.zeros(2)
        for _ in range(n_steps):
            if self._k % self.n_att == 0:
                tq = self._attitude_control(eul, om, sp)
                d = np.abs(eul[:, :2] - self._last_att).max(axis=0)
                max_step = np.maximum(max_step, d)
                self._last_att = eul[:, :2].copy()
            k1 = self._deriv(pos, vel, eul, om, F, Fc, tq)
            k2 = self._deriv(*(x + 0.5 * dt * dx for x, dx in zip((pos, vel, eul, om, F), k1)), Fc, tq)
            k3 = self._deriv(*(x + 0.5 * dt * dx for x, dx in zip((pos, vel, eul, om, F), k2)), Fc, tq)
            k4 = self._deriv(*(x + dt * dx for x, dx in zip((pos, vel, eul, om, F), k3)), Fc, tq)
            pos, vel, eul, om, F = (
                x + dt / 6.0 * (a + 2 * b + 2 * c + d)
                for x, a, b, c, d in zip((pos, vel, eul, om, F), k1, k2, k3, k4)
            )
            self._k += 1
        self._thrust, self._torque = F, tq
        return SwarmState(pos, vel, eul, om), StepInfo(max_attitude_step=max_step)
