"""The plant over one control tick: RK4 substeps, saturation, zero-order hold and torque lag.

* :func:`substep_function`: one RK4 step of the plant's forward dynamics under the tick's
  delivered torque (held command, exact first-order lag response, disturbance);
* :func:`actuate`: what follows the law in a tick (saturation, zero-order hold, lag, drive,
  plant), symbolic; :func:`plant_step_function` is it as a Function (the QP's C loop, the export);
* the whole tick (sensor, estimator, law, then :func:`actuate`) is composed once in :mod:`.tick`.

Built Functions are cached per plant by :mod:`.cache`.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np

from ..codegen import compiled
from .backlash import backlash_of, two_inertia_rates
from .cache import _cached, _pending

#: ticks of at most this many RK4 substeps are inlined into one SX expression before compiling
#: (faster code; larger ones keep calls to the model's Functions, so C compilation stays short)
EXPAND_MAX_SUBSTEPS = 2


def _rk4_tick(plant, dt: float, substeps: int, psi, dpsi, torque_at):
    """RK4 over one tick; torque_at(s, j, stage, psi, dpsi) gives the joint torque at s in [0, dt]."""
    h = dt / substeps
    fd = plant.forward_dynamics
    for j in range(substeps):
        s0 = j * h
        k1p, k1v = dpsi, fd(psi, dpsi, torque_at(s0, j, 0, psi, dpsi))
        p2, v2 = psi + 0.5 * h * k1p, dpsi + 0.5 * h * k1v
        k2p, k2v = v2, fd(p2, v2, torque_at(s0 + 0.5 * h, j, 1, p2, v2))
        p3, v3 = psi + 0.5 * h * k2p, dpsi + 0.5 * h * k2v
        k3p, k3v = v3, fd(p3, v3, torque_at(s0 + 0.5 * h, j, 1, p3, v3))
        p4, v4 = psi + h * k3p, dpsi + h * k3v
        k4p, k4v = v4, fd(p4, v4, torque_at(s0 + h, j, 2, p4, v4))
        psi = psi + h / 6 * (k1p + 2 * k2p + 2 * k3p + k4p)
        dpsi = dpsi + h / 6 * (k1v + 2 * k2v + 2 * k3v + k4v)
    return psi, dpsi


def _delivered(plant, psi, dpsi, tau, dtheta=None):
    """The joint torque the plant's drives deliver for the command ``tau`` (symbolic).

    ``tau`` itself for lossless drives (the Functions stay as they were); with a gear efficiency
    below 1 (``actuators.efficiency``) the map of :func:`shoulder_ctrl.drives.delivered_torque`:
    the command while the motor drives the load, command / eta^2 while the load back-drives it,
    switching with the joint rates K dpsi (or with ``dtheta``, the motor side's rate with backlash).
    """
    act = plant.mechanism.actuators
    if not act.has_losses:
        return tau
    from ..drives import delivered_torque
    rates = plant.joint_rates(psi, dpsi) if dtheta is None else dtheta
    return delivered_torque(tau, rates, act.efficiency, act.coulomb_smoothing)


def _saturate(tau, tau_max, saturate: bool):
    if not saturate:
        return tau
    tm = ca.DM(tau_max)
    return ca.fmin(ca.fmax(tau, -tm), tm)


def substep_function(plant) -> ca.Function:
    """One RK4 step of the plant under the zero-order-hold torque of a tick (SX, cached per plant).

    ``rk4_substep(x, tau0, tau_sat, dist, s0, h, rate) -> x_next`` with x = (psi, dpsi) (6,), or
    with backlash (psi, dpsi, theta_m, omega_m) (12,) (:mod:`.backlash`: two inertias and the contact);
    the drive's torque at time s into the tick is tau_sat + (tau0 - tau_sat) exp(-rate s)
    (the exact response of a first-order torque loop of time constant 1 / rate to the held
    command tau_sat; without lag pass tau0 = tau_sat), through the gear's losses where the plant
    has them (:func:`_delivered`), plus the disturbance ``dist``; the step
    runs from s0 to s0 + h. Step size, lag and limits are inputs, so one compiled body serves
    every configuration.
    """
    bl = backlash_of(plant)

    def build():
        x, tau0, tau_sat, dist = (ca.SX.sym(n, k) for n, k in (("x", 6 if bl is None else 12), ("tau0", 3),
                                                                ("tau_sat", 3), ("dist", 3)))
        s0, h, rate = ca.SX.sym("s0"), ca.SX.sym("h"), ca.SX.sym("rate")
        if bl is not None:
            def f(y, s):
                def drive(omega_m):
                    return _delivered(plant, y[0:3], y[3:6], tau_sat + (tau0 - tau_sat) * ca.exp(-rate * (s0 + s)),
                                      omega_m)
                return two_inertia_rates(plant, bl, y, drive, dist)
            k1 = f(x, 0)
            k2 = f(x + 0.5 * h * k1, 0.5 * h)
            k3 = f(x + 0.5 * h * k2, 0.5 * h)
            k4 = f(x + h * k3, h)
            return ca.Function("rk4_substep_backlash", [x, tau0, tau_sat, dist, s0, h, rate],
                               [x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)],
                               ["x", "tau0", "tau_sat", "dist", "s0", "h", "rate"], ["x_next"], {"cse": True})
        psi_n, dpsi_n = _rk4_tick(plant, h, 1, x[0:3], x[3:6], lambda s, j, st, p, v: _delivered(
            plant, p, v, tau_sat + (tau0 - tau_sat) * ca.exp(-rate * (s0 + s))) + dist)
        return ca.Function("rk4_substep", [x, tau0, tau_sat, dist, s0, h, rate], [ca.vertcat(psi_n, dpsi_n)],
                           ["x", "tau0", "tau_sat", "dist", "s0", "h", "rate"], ["x_next"], {"cse": True})
    return _cached(plant, ("substep",), build)


def _substep_pending(plant) -> list:
    """The compiled :func:`substep_function` the Python loop calls, as :func:`~.cache.compile_pending` takes it."""
    return _pending(plant, ("substep_c",), lambda: substep_function(plant))


def _substep_compiled(plant) -> ca.Function:
    return _cached(plant, ("substep_c",), lambda: compiled(substep_function(plant)))


def _zoh_tick(sub, x, tau_sat, dist, dt: float, substeps: int, lag: float):
    """Symbolic (MX) or numeric (numpy) tick: x_next from x (:func:`state_size`) and the held command.

    x = (psi, dpsi, delivered torque at the tick's start[, theta_m, omega_m with backlash]);
    ``sub`` the RK4 substep (:func:`substep_function`, or its compiled form returning numpy).
    """
    symbolic = isinstance(x, ca.MX)
    cat = ca.vertcat if symbolic else (lambda *a: np.concatenate(a))
    rate = 1.0 / lag if lag > 0 else 0.0
    tau0 = x[6:9] if lag > 0 else tau_sat
    h = dt / substeps
    nx = x.shape[0]
    xs = x[0:6] if nx == 9 else cat(x[0:6], x[9:nx])
    for j in range(substeps):
        xs = sub(xs, tau0, tau_sat, dist, j * h, h, rate)
    tau_end = tau_sat + (tau0 - tau_sat) * math.exp(-rate * dt) if lag > 0 else tau_sat
    return cat(xs, tau_end) if nx == 9 else cat(xs[0:6], tau_end, xs[6:12])


def state_size(plant) -> int:
    """Length of the simulated plant's state x: psi, dpsi, delivered torque (9); with backlash also the
    motor side's angle and rate referred to the joint (15, :mod:`.backlash`)."""
    return 9 if backlash_of(plant) is None else 15


def actuate(plant, x, tau_cmd, d, dt: float, substeps: int, lag: float, tau_max, saturate: bool):
    """Saturation, zero-order hold, torque lag, drive and plant over one tick (symbolic).

    The one definition of what follows the law in a tick: :func:`plant_step_function` (the QP
    law's C loop, the export) and :func:`~.tick.composed_tick` (the compiled simulator) build on it;
    the Python loop runs the same :func:`_zoh_tick` with the compiled :func:`substep_function`.

    Returns
    -------
    (x_next, tau_sat)
        x_next (:func:`state_size`,) and the saturated command (3,) N*m.
    """
    tau_sat = _saturate(tau_cmd, np.asarray(tau_max, float), saturate)
    return _zoh_tick(substep_function(plant), x, tau_sat, d, dt, substeps, lag), tau_sat


def plant_step_function(plant, dt: float, substeps: int, lag: float, tau_max, saturate: bool) -> ca.Function:
    """One zero-order-hold tick of the plant as a Function (CasADi's virtual machine, uncompiled).

    ``step(x, u) -> (x_next, tau_sat)`` with x = (psi, dpsi, tau) (9,), the state and the
    delivered torque at the tick's start (with backlash also theta_m, omega_m: 15), and u = (tau_cmd, tau_dist) (6,) N*m: :func:`actuate`.
    The simulator's own loops use the compiled :func:`substep_function` directly.
    """
    x, u = ca.MX.sym("x", state_size(plant)), ca.MX.sym("u", 6)
    x_next, tau_sat = actuate(plant, x, u[0:3], u[3:6], dt, substeps, lag, tau_max, saturate)
    return ca.Function("plant_step", [x, u], [x_next, tau_sat], ["x", "u"], ["x_next", "tau_sat"])
