"""One control tick, composed once: sensor -> estimator -> law -> saturation -> drive -> plant.

* :class:`TickShape`: what the code of a tick depends on (period, substeps, lag, limits,
  saturation, the sensing variant and its delay), hashable, one per compiled shape;
* :func:`composed_tick`: the one builder of the symbolic tick. Its pieces are defined once and
  shared with every other path: the sensing (:func:`~.sensors.exact_sense`,
  :func:`~.sensors.encoder_reading`, :func:`~.sensors.estimator_step`), the controller's law, and the
  actuation (:func:`~.plant.actuate`: saturation, zero-order hold, torque lag, the drive's RK4
  substep :func:`~.plant.substep_function`);
* :func:`chunk_entry` / :func:`compiled_chunk`: the tick strung over ``chunk`` ticks (``mapaccum``)
  and compiled, cached per plant;
* :func:`dispatch`: which path runs a simulation; :func:`~.loop.simulate` and :func:`~.loop.prepare`
  both call it, so what is precompiled is what runs.

Who uses which piece:

==========================  ===================================================================
path                        the tick
==========================  ===================================================================
compiled, exact state       :func:`composed_tick` (``sensing = "exact"`` or ``"continuous"``)
compiled, encoders          :func:`composed_tick` (``sensing = "encoders"``)
Python reference loop       the same pieces un-fused: the Python sensors of :mod:`.sensors`
                            (the reference the compiled estimator is tested against), the
                            controller's ``torque``, and the compiled RK4 substep through
                            ``plant._zoh_tick`` (the drive and plant of the composed tick)
QP law's C loop             OSQP's generated solver, then :func:`~.plant.plant_step_function`
                            (:func:`~.plant.actuate` as a Function, generated into C)
export                      the same estimator (:func:`~.sensors.estimator_step`), exact-state
                            sensing and, with ``with_plant``, :func:`~.plant.plant_step_function`
==========================  ===================================================================

Signatures of the composed tick (every array one tick; ``mapaccum`` maps the ticks):

* exact state: ``sim_tick(x, r, d) -> (x_next, y)``; x the plant's state
  (:func:`~.plant.state_size`: psi, dpsi, delivered torque, and with backlash the motor side),
  r the reference (psi, dpsi, ddpsi) (9,), or for ``"continuous"`` at every RK4 stage time
  (9 (2 substeps + 1),), d the disturbance torque (3,); y = (tau_cmd, tau_sat) (6,);
* encoders: ``sim_tick_enc(z, r, d, w, p) -> (z_next, y)``; z = (x, psi estimate, previous
  reading, filtered dtheta, delay buffer (3 delay_ticks)), w the angle noise (3,), p the
  parameters (the law's ``controller.params``, encoder resolution (3, rad at the joint, 0: none),
  filter alpha); y = (tau_cmd, tau_sat, psi_est, dpsi_est, FK residual) (13,).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..codegen import compiled
from ..controllers import Controller
from ..errors import InputError
from .cache import _cached, _law_key, _pending, _pending_cases
from .plant import EXPAND_MAX_SUBSTEPS, _delivered, _rk4_tick, _saturate, actuate, state_size
from .sensors import encoder_reading, estimator_step, exact_sense
from .settings import SimulationSettings

#: the sensing variants of a tick
SENSING = ("exact", "continuous", "encoders")


@dataclass(frozen=True)
class TickShape:
    """What the code of one tick depends on (besides the plant, the model and the law).

    Attributes
    ----------
    dt : float
        Control period, s.
    substeps : int
        RK4 steps per tick.
    lag : float
        Torque-loop time constant, s (0: none).
    tau_max : tuple of 3 float
        The plant's torque limits, N*m.
    saturate : bool
    sensing : {"exact", "continuous", "encoders"}
        Exact state sampled once per tick, exact state at every RK4 stage, or encoders + estimator.
    delay_ticks : int
        Encoder delay (the estimator state's size); 0 for exact state.
    """

    dt: float
    substeps: int
    lag: float
    tau_max: tuple
    saturate: bool
    sensing: str = "exact"
    delay_ticks: int = 0

    def __post_init__(self):
        if self.sensing not in SENSING:
            raise InputError(f"sensing = {self.sensing!r}: must be one of {', '.join(SENSING)}")

    @classmethod
    def of(cls, settings: SimulationSettings, tau_max, substeps: int | None = None) -> "TickShape":
        """The shape of a run's tick (``substeps``: the count the run uses, default the settings')."""
        encoders = not settings.sensors.is_exact
        sensing = "encoders" if encoders else ("continuous" if settings.sampling == "continuous" else "exact")
        return cls(settings.dt, int(settings.substeps if substeps is None else substeps), float(settings.actuator_lag),
                   tuple(np.asarray(tau_max, float).tolist()), bool(settings.saturate), sensing,
                   int(settings.sensors.delay_ticks) if encoders else 0)


def composed_tick(plant, model, controller: Controller, shape: TickShape) -> ca.Function:
    """The one symbolic control tick of a run (see the module docstring for its signature).

    Parameters
    ----------
    plant : ShoulderModel
        The simulated mechanism (its drives: efficiency, backlash, reflected inertia).
    model : ShoulderModel
        The estimator's model (forward kinematics and velocity map; used with encoders).
    controller : Controller
        With a symbolic law: ``law`` (gains as constants) on exact state, ``law_p`` (gains an
        input) with encoders, so one compiled chunk serves every gain set of one law kind.
    shape : TickShape

    Returns
    -------
    casadi.Function
        MX, uncompiled.
    """
    if shape.sensing == "encoders":
        return _encoder_tick(plant, model, controller, shape)
    tau_max = np.asarray(shape.tau_max, float)
    law = controller.law
    S = shape.substeps
    nr = 9 * (2 * S + 1) if shape.sensing == "continuous" else 9
    nx = state_size(plant)

    def command(psi, dpsi, ref):
        theta, dtheta = exact_sense(plant, psi, dpsi)
        return law(psi, dpsi, theta, dtheta, ref[0:3], ref[3:6], ref[6:9])

    x, r, d = ca.MX.sym("x", nx), ca.MX.sym("r", nr), ca.MX.sym("d", 3)
    psi, dpsi = x[0:3], x[3:6]
    tau_cmd = command(psi, dpsi, r[0:9])
    if shape.sensing == "continuous":
        tau_sat = _saturate(tau_cmd, tau_max, shape.saturate)

        def torque_at(s, j, stage, p, v):
            k = 2 * j + stage
            return _delivered(plant, p, v, _saturate(command(p, v, r[9 * k:9 * k + 9]), tau_max,
                                                       shape.saturate)) + d
        psi_n, dpsi_n = _rk4_tick(plant, shape.dt, S, psi, dpsi, torque_at)
        x_next = ca.vertcat(ca.vertcat(psi_n, dpsi_n), tau_sat)
    else:
        x_next, tau_sat = actuate(plant, x, tau_cmd, d, shape.dt, S, shape.lag, tau_max, shape.saturate)
    return ca.Function("sim_tick", [x, r, d], [x_next, ca.vertcat(tau_cmd, tau_sat)], ["x", "r", "d"],
                       ["x_next", "y"])


def _encoder_tick(plant, model, controller: Controller, shape: TickShape) -> ca.Function:
    """The encoder variant of :func:`composed_tick`, as :class:`~.sensors._EncoderSensor` computes it.

    Quantisation is ``res * floor(angle / res + 0.5)`` (:func:`~.sensors._quantised`); the forward
    kinematics is the model's Newton rootfinder (warm-started at the previous estimate),
    code-generated with the rest.
    """
    tau_max = np.asarray(shape.tau_max, float)
    delay = int(shape.delay_ticks)
    n_p = len(controller.params)
    nx = state_size(plant)
    nz = nx + 9 + 3 * delay
    z, r, d, w = ca.MX.sym("z", nz), ca.MX.sym("r", 9), ca.MX.sym("d", 3), ca.MX.sym("w", 3)
    p = ca.MX.sym("p", n_p + 4)
    x = z[0:nx]
    psi_prev_est, prev, dtheta_f = z[nx:nx + 3], z[nx + 3:nx + 6], z[nx + 6:nx + 9]
    gains, res, alpha = p[0:n_p], p[n_p:n_p + 3], p[n_p + 3]
    reading = encoder_reading(plant, x, w, res)
    if delay:
        buf = z[nx + 9:nx + 9 + 3 * delay]
        theta_m = buf[0:3]
        buf_next = ca.vertcat(buf[3:], reading)
    else:
        theta_m, buf_next = reading, ca.MX(0, 1)
    psi_est, dpsi_est, dtheta_f_n, resid = estimator_step(model, theta_m, prev, dtheta_f, psi_prev_est, shape.dt,
                                                          alpha)
    tau_cmd = controller.law_p(psi_est, dpsi_est, theta_m, dtheta_f_n, r[0:3], r[3:6], r[6:9], gains)
    x_next, tau_sat = actuate(plant, x, tau_cmd, d, shape.dt, shape.substeps, shape.lag, tau_max, shape.saturate)
    z_next = ca.vertcat(x_next, psi_est, theta_m, dtheta_f_n, buf_next)
    return ca.Function("sim_tick_enc", [z, r, d, w, p], [z_next, ca.vertcat(tau_cmd, tau_sat, psi_est, dpsi_est, resid)],
                       ["z", "r", "d", "w", "p"], ["z_next", "y"])


def chunk_entry(plant, model, controller: Controller, shape: TickShape, chunk: int):
    """(key, build) of the compiled chunk: ``build()`` gives the uncompiled ``mapaccum`` Function.

    The key holds what the code depends on: the law (exact state: the law with its gains; encoders:
    the parametric law, its kind and model, and the estimator's model), the plant (the cache's owner),
    the shape and the chunk length.
    """
    if shape.sensing == "encoders":
        key = ("chunk_enc", _law_key(controller, parametric=True), id(model), shape, chunk)
        return key, lambda: composed_tick(plant, model, controller, shape).mapaccum("sim_chunk_enc", chunk)
    key = ("chunk", _law_key(controller), shape, chunk)

    def build():
        tick = composed_tick(plant, model, controller, shape)
        # small ticks are inlined as one SX expression (CSE across law, sensor and RK4 stages):
        # about 1.5x faster than the MX graph of calls, at a few seconds of one-time compilation
        stages = shape.substeps * (2 if shape.sensing == "continuous" else 1)
        if stages <= EXPAND_MAX_SUBSTEPS:
            tick = tick.expand()
        return tick.mapaccum("sim_chunk", chunk)
    return key, build


def chunks_pending(plant, model, controllers, shape: TickShape, chunk: int) -> list:
    """The chunks of several laws on one plant and shape still to compile, as ``compile_pending`` takes
    them; with encoders one library for all (a switch over the laws, plant and estimator compiled once)."""
    entries = [chunk_entry(plant, model, c, shape, chunk) for c in controllers]
    if shape.sensing == "encoders":
        return _pending_cases(plant, entries, "sim_chunk_enc_laws")
    return [p for key, build in entries for p in _pending(plant, key, build)]


def compiled_chunk(plant, model, controller: Controller, shape: TickShape, chunk: int):
    """:func:`composed_tick` over ``chunk`` ticks, compiled, cached per plant (a casadi.Function, or a
    :class:`~.cache.SwitchCase` of several laws compiled together by :func:`chunks_pending`)."""
    key, build = chunk_entry(plant, model, controller, shape, chunk)
    return _cached(plant, key, lambda: compiled(build()))


def run_substeps(plant, settings: SimulationSettings) -> int:
    """The RK4 substeps per tick a run takes: the settings', raised to resolve a backlash contact."""
    from .backlash import contact_substeps
    return max(int(settings.substeps), contact_substeps(plant, settings.dt))


@dataclass(frozen=True)
class RunPath:
    """How a simulation runs (:func:`dispatch`).

    Attributes
    ----------
    method : {"compiled", "compiled_qp", "python"}
    settings : SimulationSettings
        The run's settings, its RK4 substeps raised where the plant's backlash contact needs more
        (:func:`~.backlash.contact_substeps`).
    shape : TickShape
        The shape of its tick.
    """

    method: str
    settings: SimulationSettings
    shape: TickShape


def dispatch(plant, controller: Controller, settings: SimulationSettings, tau_max) -> RunPath:
    """The path that runs a simulation: ``"compiled"``, ``"compiled_qp"`` or ``"python"``, and its settings.

    ``method = "auto"`` runs a law with a symbolic form compiled (:func:`compiled_chunk`), the QP law
    on exact state in its C loop when that loop builds (:func:`~.qp_compiled.qp_loop_applies`,
    which builds it), anything else in the Python loop. :func:`~.loop.simulate` and
    :func:`~.loop.prepare` both ask this function, so what is precompiled is what runs.

    Raises
    ------
    InputError
        ``method = "compiled"`` or ``sampling = "continuous"`` with a law that has no symbolic form;
        ``sampling = "continuous"`` on a plant with backlash.
    """
    from dataclasses import replace

    from .qp_compiled import qp_loop_applies
    substeps = run_substeps(plant, settings)
    if settings.sampling == "continuous" and state_size(plant) != 9:
        raise InputError("sampling = 'continuous' needs a plant without backlash (actuators.backlash = 0): the law "
                         "at every RK4 stage is built for the rigid drive")
    if substeps != settings.substeps:
        settings = replace(settings, substeps=substeps)
    can_compile = controller.law is not None
    method = settings.method
    if method == "auto":
        method = "compiled" if can_compile else "python"
    if method == "compiled" and not can_compile:
        raise InputError(f"method = 'compiled' needs a controller with a symbolic law, not {controller.name!r} "
                         "(its QP has no CasADi expression; method = 'auto' runs it in C with OSQP's generated solver for "
                         "exact state, or in the Python loop)")
    if settings.sampling == "continuous" and not can_compile:
        raise InputError(f"sampling = 'continuous' needs a controller with a symbolic law, not {controller.name!r}")
    if method == "python" and qp_loop_applies(plant, controller, settings, tau_max):
        method = "compiled_qp"
    return RunPath(method, settings, TickShape.of(settings, tau_max))
