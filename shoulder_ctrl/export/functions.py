"""The CasADi Functions an exported controller runs, built from the controller's own expressions.

Every number the C step computes comes from one of these Functions (CasADi generates their C
code) except the glue that :mod:`.c_sources` writes by hand: the reference's interval lookup,
saturation, the status checks and, for the QP law, the OSQP calls.

==================  ==========================================  ==================================
Function            inputs -> outputs                           built from
==================  ==========================================  ==================================
``estimate``        theta_m, theta_prev, dtheta_f, psi_prev,    the encoder estimator of the
                    h, alpha                                    simulator's composed tick
                    -> psi, dpsi, dtheta_f_next, fk_residual    over the elapsed time h
                                                                (``estimator_step``): filtered differences,
                                                                ``model.fk`` (warm-started Newton),
                                                                dpsi = K(psi)^-1 dtheta
``law``             psi, dpsi, theta, dtheta, r -> tau          ``controller.law``
``law_state``       psi, dpsi, r -> tau                         the law on exact state
                                                                (theta = ik(psi), dtheta = K dpsi)
``qp_pre``          psi, dpsi, r -> Px, q, l, u, Ax, A, b,      ``controller.qp_data`` (QP law)
                    tau_ct
``posture``         psi -> serial, A, euler                     ``model.singularity``
``reference``       t -> psi, dpsi, ddpsi                       an expression motion
``path``            s -> psi, dpsi/ds, d2psi/ds2                an expression path (planned
                                                                trajectories)
==================  ==========================================  ==================================

r is the reference point (psi_ref, dpsi_ref, ddpsi_ref) stacked, shape (9,). Every builder takes a
``prefix`` prepended to the Function's name, which becomes its C symbol.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..motion import parse_expression


@dataclass(frozen=True)
class WorkSizes:
    """Largest work arrays over a set of generated Functions (CasADi's sz_arg, sz_res, sz_iw, sz_w)."""

    arg: int
    res: int
    iw: int
    w: int


def work_sizes(functions: list[ca.Function]) -> WorkSizes:
    """Work sizes that serve every Function of ``functions`` (they are called one at a time)."""
    return WorkSizes(max(1, *(f.sz_arg() for f in functions)), max(1, *(f.sz_res() for f in functions)),
                     max(1, *(f.sz_iw() for f in functions)), max(1, *(f.sz_w() for f in functions)))


def estimator_function(model, prefix: str = "") -> ca.Function:
    """The encoder estimator of one accepted reading, as the simulator's encoder tick computes it.

    ``estimate(theta_m, theta_prev, dtheta_f, psi_prev, h, alpha) -> (psi, dpsi, dtheta_f_next,
    fk_residual)``: dtheta_f_next = dtheta_f + alpha (wrap(theta_m - theta_prev) / h - dtheta_f)
    (rad/s), psi = fk(theta_m, psi_prev) (rad), dpsi = K(psi)^-1 dtheta_f_next (rad/s),
    fk_residual = max_i |wrap(ik(psi)_i - theta_m_i)| (rad) (the simulator's ``estimator_step``).

    ``theta_prev`` is the last accepted reading and ``h`` the time since it, s: the control period
    times the ticks elapsed (more than one after rejected readings); ``alpha`` the low-pass factor
    over h, 1 - exp(-2 pi f_c h) (1: raw differences). On a tick that follows an accepted one the
    C step passes h = dt and the simulator's alpha, so it computes what the simulator computes.

    Parameters
    ----------
    model : ShoulderModel
    prefix : str
        Prepended to the Function's name (the C symbol).
    """
    from ..simulation.sensors import estimator_step
    theta_m, prev, dtheta_f, psi_prev = (ca.MX.sym(n, 3) for n in ("theta_m", "theta_prev", "dtheta_f", "psi_prev"))
    h, alpha = ca.MX.sym("h"), ca.MX.sym("alpha")
    psi, dpsi, dtheta_n, resid = estimator_step(model, theta_m, prev, dtheta_f, psi_prev, h, alpha)
    return ca.Function(f"{prefix}estimate", [theta_m, prev, dtheta_f, psi_prev, h, alpha], [psi, dpsi, dtheta_n, resid],
                       ["theta_m", "theta_prev", "dtheta_f", "psi_prev", "h", "alpha"],
                       ["psi", "dpsi", "dtheta_f_next", "fk_residual"])


def law_functions(model, controller, prefix: str = "") -> list[ca.Function]:
    """``law`` and ``law_state`` of a controller with a symbolic law (see the module docstring)."""
    psi, dpsi, theta, dtheta, r = (ca.SX.sym(n, k) for n, k in
                                   (("psi", 3), ("dpsi", 3), ("theta", 3), ("dtheta", 3), ("r", 9)))
    from ..simulation.sensors import exact_sense
    law = controller.law
    tau = law(psi, dpsi, theta, dtheta, r[0:3], r[3:6], r[6:9])
    tau_state = law(psi, dpsi, *exact_sense(model, psi, dpsi), r[0:3], r[3:6], r[6:9])
    return [ca.Function(f"{prefix}law", [psi, dpsi, theta, dtheta, r], [tau], ["psi", "dpsi", "theta", "dtheta", "r"], ["tau"],
                        {"cse": True}),
            ca.Function(f"{prefix}law_state", [psi, dpsi, r], [tau_state], ["psi", "dpsi", "r"], ["tau"], {"cse": True})]


def qp_pre_function(controller, prefix: str = "") -> ca.Function:
    """The data of one tick's QP of a :class:`~shoulder_ctrl.controllers.QPComputedTorque`.

    ``qp_pre(psi, dpsi, r) -> (Px (6,), q (3,), l (3,), u (3,), Ax (9,), A (9,), b (3,), tau_ct (3,),
    d_pos (3,), d_neg (3,))``: the upper triangle of W in CSC order, q = -W a_ct, l = -tau_max d_neg - b,
    u = tau_max d_pos - b, A column-major (the constraint matrix and the map tau = A a + b), the
    command of the computed torque A a_ct + b (N*m), and the drives' divisors: the command for a
    joint torque tau is tau / d_pos where tau > 0, tau / d_neg where tau < 0 (ones for lossless
    drives), all from ``controller.qp_data``.
    """
    psi, dpsi, r = ca.SX.sym("psi", 3), ca.SX.sym("dpsi", 3), ca.SX.sym("r", 9)
    a_ct, A, b, W, dp, dn = controller.qp_data(psi, dpsi, r[0:3], r[3:6], r[6:9])
    px = ca.vertcat(W[0, 0], W[0, 1], W[1, 1], W[0, 2], W[1, 2], W[2, 2])
    tmax = ca.DM(np.asarray(controller.tau_max, float))
    tau_ct = ca.mtimes(A, a_ct) + b
    cmd_ct = ca.if_else(tau_ct > 0, tau_ct / dp, ca.if_else(tau_ct < 0, tau_ct / dn, tau_ct))
    outs = [px, -ca.mtimes(W, a_ct), -tmax * dn - b, tmax * dp - b, ca.vec(A), ca.vec(A), b, cmd_ct, dp, dn]
    return ca.Function(f"{prefix}qp_pre", [psi, dpsi, r], outs, ["psi", "dpsi", "r"],
                       ["Px", "q", "l", "u", "Ax", "A", "b", "tau_ct", "d_pos", "d_neg"], {"cse": True})


def posture_function(model, prefix: str = "") -> ca.Function:
    """``posture(psi) -> (serial (3,), A (3, 3), euler)``: the model's singularity measures."""
    psi = ca.SX.sym("psi", 3)
    serial, A, euler = model.singularity(psi)
    return ca.Function(f"{prefix}posture", [psi], [ca.densify(serial), ca.densify(A), ca.densify(euler)], ["psi"],
                       ["serial", "A", "euler"])


def expression_function(name: str, variable: str, expressions, outputs: list[str]) -> ca.Function:
    """(value, first, second derivative) of three expressions of one variable, as the parsers build them.

    Parameters
    ----------
    name : str
        The Function's name (``"reference"`` for a motion of t, ``"path"`` for a path of s).
    variable : str
        ``"t"`` or ``"s"``.
    expressions : sequence of 3 str
    outputs : list of 3 str
    """
    x = ca.SX.sym(variable)
    v = ca.vertcat(*[parse_expression(e, {variable: x}) for e in expressions])
    d1 = ca.jacobian(v, x)
    d2 = ca.jacobian(d1, x)
    return ca.Function(name, [x], [v, d1, d2], [variable], outputs)
