"""The dynamics expressions of the spherical 3-RRR shoulder, for numeric or symbolic parameters.

One derivation serves both models: :class:`~shoulder_ctrl.model.ShoulderModel` builds it on a
:class:`~shoulder_ctrl.mechanism.Mechanism` (every number a constant, the generated code as it
always was), :mod:`shoulder_ctrl.parametric` on CasADi symbols of the geometry and the inertial
parameters (one library for every design). Newton-Euler equations of each body about the fixed
centre O, projected onto the generalised coordinates by virtual work (f = sum_b J_b^T n_b); the
independent Lagrangian derivation in :mod:`shoulder_ctrl.lagrange` checks it in the tests.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca

from . import kinematics as kin
from .mechanism import Mechanism


@dataclass
class Inertial:
    """The inertial data the dynamics need, numbers (DM) or symbols (SX).

    Parameters
    ----------
    bodies : list of (kind, limb, I_O (3, 3), first moment (3,))
        kind "frame", "connecting" or "platform" (the platform and a payload: limb None); inertia about O
        and mass times mass centre, both in the body frame.
    rotor : (3,)
        Reflected rotor inertia J N^2 at each joint, kg*m^2.
    viscous, coulomb : (3,)
        Joint friction, N*m*s/rad and N*m.
    smoothing
        Coulomb smoothing speed, rad/s.
    gravity : (3,)
        m/s^2, fixed frame.
    """

    bodies: list
    rotor: object
    viscous: object
    coulomb: object
    smoothing: object
    gravity: object


def mechanism_inertial(mech: Mechanism) -> Inertial:
    """The constants of ``mech`` as an :class:`Inertial` (DM)."""
    act = mech.actuators
    bodies = []
    for i in range(3):
        bodies.append(("frame", i, ca.DM(mech.frame_links[i].inertia_about_origin),
                       ca.DM(mech.frame_links[i].first_moment)))
        bodies.append(("connecting", i, ca.DM(mech.connecting_links[i].inertia_about_origin),
                       ca.DM(mech.connecting_links[i].first_moment)))
    for b in ([mech.platform] if mech.payload is None else [mech.platform, mech.payload]):
        bodies.append(("platform", None, ca.DM(b.inertia_about_origin), ca.DM(b.first_moment)))
    return Inertial(bodies, ca.DM(act.reflected_inertia), ca.DM(act.viscous_friction),
                    ca.DM(act.coulomb_friction), act.coulomb_smoothing, ca.DM(mech.gravity))


def body_kinematics(geom, inertial: Inertial, psi, dpsi):
    """Frames and angular velocities of every moving body, from the velocity-level kinematics.

    Returns
    -------
    bodies : list of (Rb, omega, I_O, first_moment)
        Rb, shape (3, 3), the body frame (columns) in the fixed frame; omega, shape (3,), its
        angular velocity in the fixed frame (linear in dpsi).
    dtheta : SX (3,)
        Actuated rates, dtheta_i = omega_p . (W_i x V_i) / ((U_i x W_i) . V_i).
    """
    R = kin.rotation_zyx(psi)
    w_p = ca.mtimes(kin.euler_rate_matrix(psi), dpsi)
    orthogonal = getattr(geom, "link_angles", None) is None
    limbs, rates = [], []
    for U, V, W in kin.limb_middle_axes(geom, R):
        dth = ca.dot(w_p, ca.cross(W, V)) / ca.dot(ca.cross(U, W), V)
        rates.append(dth)
        # connecting link: joined to the frame link by W_i and to the platform by V_i, so
        # omega_c = dtheta U + phi W, omega_p = omega_c + chi V: phi = omega_p . (V x U) / (W . (V x U)),
        # which is omega_p . W when U . W = V . W = 0 (the orthogonal branch: today's expressions, in
        # today's order, so the generated code of the paper's shoulder stays the same)
        if orthogonal:
            frame = (ca.horzcat(U, W, ca.cross(U, W)), dth * U)
            conn = (ca.horzcat(W, V, ca.cross(W, V)), dth * U + ca.dot(w_p, W) * W)
        else:
            fr, co = kin.link_frames(U, V, W, False)
            vu = ca.cross(V, U)
            frame = (fr, dth * U)
            conn = (co, dth * U + ca.dot(w_p, vu) / ca.dot(W, vu) * W)
        limbs.append((frame, conn))
    bodies = []
    for kind, limb, Ib, fm in inertial.bodies:
        if kind == "platform":
            bodies.append((R, w_p, Ib, fm))
        else:
            Rb, w = limbs[limb][0 if kind == "frame" else 1]
            bodies.append((Rb, w, Ib, fm))
    return bodies, ca.vertcat(*rates)


def inv3(A):
    """Explicit inverse of a 3x3 CasADi matrix (adjugate over determinant)."""
    r0, r1, r2 = A[0, :].T, A[1, :].T, A[2, :].T
    c0, c1, c2 = ca.cross(r1, r2), ca.cross(r2, r0), ca.cross(r0, r1)
    det = ca.dot(r0, c0)
    return ca.horzcat(c0, c1, c2) / det


def expressions(geom, inertial: Inertial, psi, dpsi, ddpsi, tau, *, rate_velocity_map: bool = False) -> tuple[dict, object]:
    """Every expression of the model (see :mod:`shoulder_ctrl.model`).

    ``rate_velocity_map``: K = d dtheta / d dpsi from the joint rates (linear in dpsi: a few hundred
    operations for symbolic geometry) instead of d theta / d psi of the closed-form IK (its atan2 of the
    general middle axes: about four times as many); the same K, to rounding. The parametric model takes it.

    Returns
    -------
    exprs : dict
        name -> (outputs, list of the inputs among psi, dpsi, ddpsi, tau they take).
    theta : SX (3,)
        theta(psi), for the forward kinematics.
    """
    theta = kin.joint_angles(geom, psi)
    if rate_velocity_map:
        bodies, dtheta = body_kinematics(geom, inertial, psi, dpsi)
        K = ca.jacobian(dtheta, dpsi)
    else:
        K = ca.jacobian(theta, psi)
    Kinv = inv3(K)
    x, xdot = ca.vertcat(psi, dpsi), ca.vertcat(dpsi, ddpsi)

    # Newton-Euler about O for every body, projected by virtual work:
    #   n_b = I_b alpha_b + omega_b x I_b omega_b - (m c)_b x g   (moment the body needs)
    #   f = sum_b (d omega_b / d dpsi)^T n_b
    if not rate_velocity_map:      # (in this order: the generated code of a ShoulderModel stays as it was)
        bodies, dtheta = body_kinematics(geom, inertial, psi, dpsi)
    g = inertial.gravity
    T, E = 0, 0
    omegas, moments = [], []
    for Rb, w, Ib, fm in bodies:
        a = ca.jtimes(w, x, xdot)                      # angular acceleration, fixed frame
        wb, ab = ca.mtimes(Rb.T, w), ca.mtimes(Rb.T, a)  # body-frame components
        hb = ca.mtimes(Ib, wb)
        mc = ca.mtimes(Rb, fm)
        n = ca.mtimes(Rb, ca.mtimes(Ib, ab) + ca.cross(wb, hb)) - ca.cross(mc, g)
        omegas.append(w)
        moments.append(n)
        T = T + 0.5 * ca.dot(wb, hb)
        E = E - ca.dot(g, mc)
    f_bodies = ca.jtimes(ca.vertcat(*omegas), dpsi, ca.vertcat(*moments), True)
    ddtheta = ca.jtimes(dtheta, x, xdot)
    J = inertial.rotor
    T = T + 0.5 * ca.sum1(J * dtheta**2)
    f = f_bodies + ca.mtimes(K.T, J * ddtheta)      # rotors spin about the fixed U_i
    zero = ca.DM.zeros(3)
    h = ca.substitute(f, ddpsi, zero)                # c + g
    gvec = ca.substitute(h, dpsi, zero)
    c = h - gvec
    Jw = ca.jacobian(ca.vertcat(*omegas), dpsi)      # stacked d omega_b / d dpsi
    M = ca.mtimes(K.T, J * K)
    for k, (Rb, _, Ib, _) in enumerate(bodies):
        Jb = ca.mtimes(Rb.T, Jw[3 * k:3 * k + 3, :])
        M = M + ca.mtimes([Jb.T, Ib, Jb])
    M = 0.5 * (M + M.T)
    fric = inertial.viscous * dtheta + inertial.coulomb * ca.tanh(dtheta / inertial.smoothing)
    tau_id = ca.mtimes(Kinv.T, f) + fric
    ddpsi_fd = ca.mtimes(inv3(M), ca.mtimes(K.T, tau - fric) - h)
    M_theta = ca.mtimes([Kinv.T, M, Kinv])
    M_theta = 0.5 * (M_theta + M_theta.T)
    serial, A, euler = kin.singularity_measures(geom, psi)
    exprs = {
        "ik": ([psi], [theta]),
        "velocity_map": ([psi], [K]),
        "joint_rates": ([psi, dpsi], [dtheta]),
        "joint_accelerations": ([psi, dpsi, ddpsi], [ddtheta]),
        "mass_matrix": ([psi], [M]),
        "coriolis": ([psi, dpsi], [c]),
        "gravity": ([psi], [gvec]),
        "task_forces": ([psi, dpsi, ddpsi], [f]),
        "inverse_dynamics": ([psi, dpsi, ddpsi], [tau_id]),
        "forward_dynamics": ([psi, dpsi, tau], [ddpsi_fd]),
        "joint_inertia": ([psi], [M_theta]),
        "kinetic_energy": ([psi, dpsi], [T]),
        "potential_energy": ([psi], [E]),
        "singularity": ([psi], [serial, A, euler]),
    }
    return exprs, theta
