"""What the controller sees: exact state, or quantised, noisy, delayed encoders with estimation.

* ``_ExactSensor``: psi, dpsi, theta = ik(psi), dtheta = K dpsi;
* ``_EncoderSensor``: the Python estimator (encoders, forward kinematics, filtered differences);
* :func:`encoder_tick_function`: the same estimator with the law and the plant as one symbolic
  tick, which ``_encoder_chunk`` compiles over ticks. The law's gains, the encoder resolution and
  the filter's alpha are an input of the tick (not constants), so one compiled chunk serves every
  gain and encoder of one law kind, model, plant and delay.

See :mod:`shoulder_ctrl.simulation` for what one tick measures.
"""

from __future__ import annotations

import math
from collections import deque

import casadi as ca
import numpy as np

from ..batch import FastCall
from ..codegen import compiled
from ..controllers import Controller, Estimate
from .angles import _wrap
from .plant import _cached, _law_key, _pending, _pending_cases, _saturate, _zoh_tick, substep_function
from .settings import SensorSettings, SimulationSettings


def _exact_sensor_function(model) -> ca.Function:
    psi, dpsi = ca.SX.sym("psi", 3), ca.SX.sym("dpsi", 3)
    return ca.Function("exact_sensor", [psi, dpsi], [model.ik(psi), model.joint_rates(psi, dpsi)],
                       ["psi", "dpsi"], ["theta", "dtheta"])


def _state_functions(model):
    return _cached(model, ("exact_sensor",), lambda: compiled(_exact_sensor_function(model)))


def _sensor_pending(plant, model, encoders: bool) -> list:
    """The sensors' compiled Functions (exact state; with encoders the rates too), for ``compile_pending``."""
    out = _pending(plant, ("exact_sensor",), lambda: _exact_sensor_function(plant))
    if encoders:
        out += _pending(model, ("est_rates",), lambda: _rates_function(model))
    return out


class _ExactSensor:
    def __init__(self, plant):
        self._f = FastCall(_state_functions(plant))

    def reset(self, psi, dpsi):
        pass

    def measure(self, k, psi, dpsi) -> Estimate:
        theta, dtheta = self._f(psi, dpsi)
        return Estimate(psi.copy(), dpsi.copy(), theta.copy(), dtheta.copy())


def _rates_function(model) -> ca.Function:
    psi, dtheta = ca.SX.sym("psi", 3), ca.SX.sym("dtheta", 3)
    return ca.Function("est_rates", [psi, dtheta], [ca.solve(model.velocity_map(psi), dtheta)],
                       ["psi", "dtheta"], ["dpsi"])


class _EncoderSensor:
    """Quantised, noisy, delayed encoder readings; FK for psi; filtered differences for rates."""

    def __init__(self, plant, model, s: SensorSettings, dt: float, n_ticks: int):
        self._plant_state = FastCall(_state_functions(plant))
        self._model = model
        # rad at the joint: counts per encoder revolution x encoder revolutions per joint revolution
        # (N with the encoder on the motor, 1 on the joint)
        self.resolution = plant.mechanism.actuators.encoder_resolution(s.counts_per_rev)
        std = np.broadcast_to(np.asarray(s.noise_std, float), (3,))
        rng = np.random.default_rng(s.seed)
        self._noise = rng.standard_normal((n_ticks + 1, 3)) * std
        self._delay = int(s.delay_ticks)
        self._alpha = 1.0 if s.velocity_cutoff is None else 1.0 - math.exp(-2 * math.pi * s.velocity_cutoff * dt)
        self._dt = dt
        self._dpsi = FastCall(_cached(model, ("est_rates",), lambda: compiled(_rates_function(model))))

    @property
    def noise(self) -> np.ndarray:
        """The seeded angle noise of every tick, (n_ticks + 1, 3) rad at the joint."""
        return self._noise

    def estimator_state(self) -> np.ndarray:
        """The estimator's part of the compiled tick's state (see :func:`encoder_tick_function`).

        (psi estimate, previous reading, filtered dtheta, delay buffer), shape (9 + 3 delay_ticks,).
        """
        return np.concatenate([self._psi, self._prev, self._dtheta, *list(self._buffer)])

    def parameters(self) -> np.ndarray:
        """The encoder's part of the compiled tick's parameters p: (resolution (rad, 0: none), alpha), (4,)."""
        return np.append(self.resolution, self._alpha)

    def _quantise(self, theta):
        res = self.resolution
        q = np.where(res > 0, res * np.floor(theta / np.where(res > 0, res, 1.0) + 0.5), theta)
        return _wrap(q)

    def reset(self, psi, dpsi):
        # the loop is assumed to have run before t = 0: the readings of the ticks before are
        # those of the initial state extrapolated back at the initial rates (noise-free)
        theta, dtheta = (a.copy() for a in self._plant_state(psi, dpsi))
        past = [self._quantise(theta - j * self._dt * dtheta) for j in range(self._delay + 1, 0, -1)]
        self._prev = past[0]
        self._buffer = deque(past[1:])
        self._dtheta = dtheta.copy()
        self._psi = psi.copy()

    def measure(self, k, psi, dpsi) -> Estimate:
        theta_true = self._plant_state(psi, dpsi)[0].copy()
        self._buffer.append(self._quantise(theta_true + self._noise[k]))
        theta_m = self._buffer.popleft()
        raw = _wrap(theta_m - self._prev) / self._dt
        self._prev = theta_m
        self._dtheta = self._dtheta + self._alpha * (raw - self._dtheta)
        self._psi = self._model.forward_kinematics(theta_m, self._psi)
        dpsi_est = self._dpsi(self._psi, self._dtheta)[0].copy()
        return Estimate(self._psi.copy(), dpsi_est, theta_m.copy(), self._dtheta.copy())


def _quantised(raw, res):
    """``res * floor(raw / res + 0.5)`` where res > 0, ``raw`` where res = 0, exactly (MX, (3,)).

    res is an input, so the choice is made in the arithmetic, bit for bit: with res = 0 the
    quantised value is NaN (0 * inf, or 0/0) and ``raw + sqrt(-0) = raw + (-0.0)`` is ``raw``
    itself (signed zeros too); with res > 0 ``sqrt(-res)`` is NaN. ``fmax`` returns its operand
    that is not NaN (C99, IEEE maxNum).
    """
    return ca.fmax(res * ca.floor(raw / res + 0.5), raw + ca.sqrt(-res))


def encoder_tick_function(plant, model, controller: Controller, dt: float, substeps: int, lag: float, tau_max,
                          saturate: bool, delay_ticks: int) -> ca.Function:
    """One tick with encoders, as :class:`_EncoderSensor` computes it, symbolically.

    ``tick(z, r, d, w, p) -> (z_next, y)`` with z = (psi, dpsi, tau, psi_est, previous reading,
    filtered dtheta, delay buffer (3 delay_ticks)), r the reference (9,), d the disturbance (3,),
    w the angle noise (3,), p the parameters (the law's ``controller.params`` (n_p), encoder
    resolution (3, rad at the joint, 0: none), filter alpha (1); the same every tick);
    y = (tau_cmd, tau_sat, psi_est, dpsi_est, FK residual) (13,). Quantisation is
    ``res * floor(angle / res + 0.5)`` (:func:`_quantised`); the forward kinematics is the model's
    Newton rootfinder (warm-started at the previous estimate), code-generated with the rest. The
    law is ``controller.law_p``: the Function depends on the kind of law, not on its gains.
    """
    tau_max = np.asarray(tau_max, float)
    delay = int(delay_ticks)
    n_p = len(controller.params)
    nz = 18 + 3 * delay
    z, r, d, w = ca.MX.sym("z", nz), ca.MX.sym("r", 9), ca.MX.sym("d", 3), ca.MX.sym("w", 3)
    p = ca.MX.sym("p", n_p + 4)
    psi, dpsi = z[0:3], z[3:6]
    psi_prev_est, prev, dtheta_f = z[9:12], z[12:15], z[15:18]
    gains, res, alpha = p[0:n_p], p[n_p:n_p + 3], p[n_p + 3]
    raw = plant.ik(psi) + w
    q = _quantised(raw, res)
    reading = ca.atan2(ca.sin(q), ca.cos(q))
    if delay:
        buf = z[18:18 + 3 * delay]
        theta_m = buf[0:3]
        buf_next = ca.vertcat(buf[3:], reading)
    else:
        theta_m, buf_next = reading, ca.MX(0, 1)
    step = theta_m - prev
    dtheta_f_n = dtheta_f + alpha * (ca.atan2(ca.sin(step), ca.cos(step)) / dt - dtheta_f)
    psi_est = model.fk(theta_m, psi_prev_est)
    dpsi_est = ca.solve(model.velocity_map(psi_est), dtheta_f_n)
    miss = model.ik(psi_est) - theta_m
    resid = ca.mmax(ca.fabs(ca.atan2(ca.sin(miss), ca.cos(miss))))
    tau_cmd = controller.law_p(psi_est, dpsi_est, theta_m, dtheta_f_n, r[0:3], r[3:6], r[6:9], gains)
    tau_sat = _saturate(tau_cmd, tau_max, saturate)
    xs, tau_end = _zoh_tick(substep_function(plant), z[0:9], tau_sat, d, dt, substeps, lag)
    z_next = ca.vertcat(xs, tau_end, psi_est, theta_m, dtheta_f_n, buf_next)
    return ca.Function("sim_tick_enc", [z, r, d, w, p], [z_next, ca.vertcat(tau_cmd, tau_sat, psi_est, dpsi_est, resid)],
                       ["z", "r", "d", "w", "p"], ["z_next", "y"])


def _encoder_chunk_entry(plant, model, controller: Controller, settings: SimulationSettings, dt: float, tau_max,
                         chunk: int):
    """(key, build) of the encoder chunk: build() gives the uncompiled ``mapaccum`` Function.

    The key holds what the code depends on: the parametric law (its kind and model, not its gains),
    the plant (the cache's owner), the loop's constants and the delay (the state's size); the gains,
    the resolution and alpha are inputs.
    """
    delay = int(settings.sensors.delay_ticks)
    key = ("chunk_enc", _law_key(controller, parametric=True), id(model), dt, settings.substeps,
           settings.actuator_lag, tuple(np.asarray(tau_max, float)), settings.saturate, delay, chunk)
    return key, lambda: encoder_tick_function(plant, model, controller, dt, settings.substeps, settings.actuator_lag,
                                              tau_max, settings.saturate, delay).mapaccum("sim_chunk_enc", chunk)


def _encoder_chunks_pending(plant, model, controllers, settings, dt, tau_max, chunk) -> list:
    """:func:`_encoder_chunk`'s entries of several laws on one plant and loop, as ``compile_pending`` takes
    them: one library for all (a switch over the laws, the plant and estimator compiled once)."""
    entries = [_encoder_chunk_entry(plant, model, c, settings, dt, tau_max, chunk) for c in controllers]
    return _pending_cases(plant, entries, "sim_chunk_enc_laws")


def _encoder_chunk(plant, model, controller: Controller, settings: SimulationSettings, dt: float, tau_max,
                   chunk: int):
    """:func:`encoder_tick_function` over ``chunk`` ticks (``mapaccum``), compiled, cached per plant
    (a casadi.Function, or a :class:`~.plant.SwitchCase` of several laws compiled together)."""
    key, build = _encoder_chunk_entry(plant, model, controller, settings, dt, tau_max, chunk)
    return _cached(plant, key, lambda: compiled(build()))
