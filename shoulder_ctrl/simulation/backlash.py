"""Backlash at the gear output: the motor side and the joint as two inertias and a dead-zone contact.

With a backlash gap b_i > 0 on some joint (``actuators.backlash``) the simulated plant has six more
states, the motor side's angle and rate referred to the joint (theta_m = motor angle / N,
omega_m), and one tick's RK4 substep integrates (per joint i, J_i = N_i^2 (J_rotor + J_gear), the
reflected inertia)

    J_i domega_m,i / dt = tau_drive,i - tau_c,i
    M_link(psi) ddpsi + h_link(psi, dpsi) + K^T fric(dtheta) = K^T (tau_c + tau_dist)

with the contact torque through the gap (delta = wrap(theta_m - theta), theta = ik(psi), half gap
g = b / 2, penetration e = delta - clip(delta, -g, g)):

    tau_c = max(0, k e + c d(delta)/dt)   for e > 0,
            min(0, k e + c d(delta)/dt)   for e < 0,   0 inside the gap

(a spring-damper that pushes and never pulls). M_link and h_link are the model's M and c + g
without the rotors' terms (M - K^T J K, and c + g - K^T J dK/dt dpsi): the rotors are on the motor
side now. The model's gear friction stays where the model puts it, on the joint rates, and the
efficiency's losses (:func:`~.plant._delivered`) switch with the motor rate.

Stiffness and damping (``actuators.backlash_stiffness`` / ``backlash_damping``, N*m/rad and
N*m*s/rad, per joint) default, where the catalogue gives no torsional stiffness, to a contact of
natural frequency :data:`CONTACT_HZ` and damping ratio :data:`DAMPING_RATIO` on the reduced
inertia J_i J_l,i / (J_i + J_l,i), J_l,i the link's joint-space inertia at psi = 0 (its diagonal,
without the rotors): ``k = J_eff (2 pi f_c)^2``, ``c = 2 zeta sqrt(k J_eff)``. 500 Hz lies 25-100
times above the closed loops' bandwidths (5-20 Hz here). The tick's RK4 substeps are raised so that
h omega_c <= :data:`H_OMEGA` (:func:`contact_substeps`), omega_c the contact's highest angular
frequency, sqrt(k (1/J + 1/lambda_min)) with lambda_min the link joint inertia's smallest
eigenvalue at psi = 0 (RK4 is stable to h omega = 2.8; at 0.3 its per-step amplitude error is
below 1e-6).

Off when the gap is zero everywhere: the plant and every Function are exactly the rigid ones.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..errors import InputError

#: default natural frequency of the contact, Hz (on the reduced inertia at psi = 0)
CONTACT_HZ = 500.0
#: default damping ratio of the contact
DAMPING_RATIO = 0.2
#: RK4 step times the contact's highest angular frequency, at most
H_OMEGA = 0.3


@dataclass(frozen=True)
class Backlash:
    """The contact of each joint's gap (see the module docstring), SI units, each shape (3,).

    Attributes
    ----------
    gap : ndarray
        Whole gap b, rad.
    stiffness, damping : ndarray
        k, N*m/rad; c, N*m*s/rad.
    inertia : ndarray
        Motor side J = N^2 (J_rotor + J_gear), kg*m^2.
    omega_max : float
        The contact's highest angular frequency at psi = 0, rad/s.
    encoder_on_motor : ndarray of bool
        Where the encoder reads the motor side (else the joint).
    """

    gap: np.ndarray
    stiffness: np.ndarray
    damping: np.ndarray
    inertia: np.ndarray
    omega_max: float
    encoder_on_motor: np.ndarray


_CACHE: dict = {}


def backlash_of(plant) -> Backlash | None:
    """The plant's :class:`Backlash`, or None without backlash (cached per mechanism).

    Raises
    ------
    InputError
        A gap with no motor-side inertia (``rotor_inertia`` 0: the motor side would have no mass), or
        a stiffness or damping that is not finite and > 0 (>= 0 for damping).
    """
    act = plant.mechanism.actuators
    if not act.has_backlash:
        return None
    key = plant.mechanism.fingerprint()
    if key in _CACHE:
        return _CACHE[key]
    gap = np.broadcast_to(np.asarray(act.backlash, float), (3,)).copy()
    J = np.asarray(act.reflected_inertia, float)
    if np.any(~(J > 0)):
        i = int(np.argmax(~(J > 0)))
        raise InputError(f"actuators.backlash[{i}] = {gap[i]:g} rad needs a motor-side inertia: rotor_inertia[{i}] x "
                         f"gear_ratio[{i}]^2 = {J[i]:g} kg*m^2: must be > 0")
    M_theta = np.asarray(plant.np.joint_inertia(np.zeros(3)), float).reshape(3, 3) - np.diag(J)
    J_link = np.diag(M_theta).copy()
    J_eff = J * J_link / (J + J_link)
    w_c = 2 * math.pi * CONTACT_HZ
    k = J_eff * w_c ** 2 if act.backlash_stiffness is None else np.broadcast_to(
        np.asarray(act.backlash_stiffness, float), (3,)).copy()
    c = 2 * DAMPING_RATIO * np.sqrt(k * J_eff) if act.backlash_damping is None else np.broadcast_to(
        np.asarray(act.backlash_damping, float), (3,)).copy()
    if not np.all(np.isfinite(k) & (k > 0)):
        i = int(np.argmax(~(np.isfinite(k) & (k > 0))))
        raise InputError(f"actuators.backlash_stiffness[{i}] = {k[i]:g} N*m/rad: must be finite and > 0")
    if not np.all(np.isfinite(c) & (c >= 0)):
        i = int(np.argmax(~(np.isfinite(c) & (c >= 0))))
        raise InputError(f"actuators.backlash_damping[{i}] = {c[i]:g} N*m*s/rad: must be finite and >= 0")
    lam = float(np.linalg.eigvalsh(0.5 * (M_theta + M_theta.T)).min())
    omega = float(np.sqrt(np.max(k * (1.0 / J + 1.0 / lam))))
    on_motor = (np.ones(3, bool) if act.encoder_gear_ratio is None
                else np.asarray(act.encoder_ratio) == np.asarray(act.gear_ratio, float))
    out = Backlash(gap, k, c, J, omega, on_motor)
    _CACHE[key] = out
    return out


def contact_substeps(plant, dt: float) -> int:
    """RK4 substeps per tick of ``dt`` s that resolve the plant's contact (1 without backlash)."""
    bl = backlash_of(plant)
    return 1 if bl is None else max(1, math.ceil(bl.omega_max * dt / H_OMEGA))


def contact_torque(bl: Backlash, delta, ddelta):
    """The contact's torque on the joint (symbolic, (3,)) for the motor-minus-joint angle and rate."""
    g = ca.DM(bl.gap / 2)
    e = delta - ca.fmin(ca.fmax(delta, -g), g)
    f = ca.DM(bl.stiffness) * e + ca.DM(bl.damping) * ddelta
    return ca.if_else(e > 0, ca.fmax(f, 0), ca.if_else(e < 0, ca.fmin(f, 0), 0))


def two_inertia_rates(plant, bl: Backlash, y, drive, dist):
    """d/dt of y = (psi, dpsi, theta_m, omega_m) (12,) under the drive torque map ``drive(omega_m)``."""
    psi, dpsi, theta_m, omega_m = y[0:3], y[3:6], y[6:9], y[9:12]
    theta, dtheta = plant.ik(psi), plant.joint_rates(psi, dpsi)
    step = theta_m - theta
    delta = ca.atan2(ca.sin(step), ca.cos(step))
    tau_c = contact_torque(bl, delta, omega_m - dtheta)
    J = ca.DM(bl.inertia)
    K = plant.velocity_map(psi)
    M = plant.mass_matrix(psi)
    M_link = M - ca.mtimes(K.T, ca.mtimes(ca.diag(J), K))
    rhs = ca.mtimes(M, plant.forward_dynamics(psi, dpsi, tau_c + dist)) + ca.mtimes(
        K.T, J * plant.joint_accelerations(psi, dpsi, ca.DM.zeros(3)))
    ddpsi = ca.solve(M_link, rhs)
    return ca.vertcat(dpsi, ddpsi, omega_m, (drive(omega_m) - tau_c) / J)


def motor_start(bl: Backlash, theta, dtheta, tau) -> np.ndarray:
    """The motor side at t = 0 (6,): in contact on the side the torque ``tau`` pushes, at the deflection
    that transmits it (delta = sign(tau) (b / 2 + |tau| / k); centred for tau = 0), moving with the joint."""
    tau = np.asarray(tau, float)
    delta = np.sign(tau) * (bl.gap / 2 + np.abs(tau) / bl.stiffness)
    return np.concatenate([np.asarray(theta, float) + delta, np.asarray(dtheta, float)])
