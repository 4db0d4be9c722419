"""What the controller sees: exact state, or quantised, noisy, delayed encoders with estimation.

* ``_ExactSensor``: psi, dpsi, theta = ik(psi), dtheta = K dpsi;
* ``_EncoderSensor``: the Python estimator (encoders, forward kinematics, filtered differences);
* the symbolic pieces the composed tick (:func:`~.tick.composed_tick`) and the export build on:
  :func:`exact_sense`, :func:`encoder_reading` (quantisation, :func:`_quantised`) and
  :func:`estimator_step` (filtered differences, forward kinematics, rates).

See :mod:`shoulder_ctrl.simulation` for what one tick measures.
"""

from __future__ import annotations

import math
from collections import deque

import casadi as ca
import numpy as np

from ..batch import FastCall
from ..codegen import compiled
from ..controllers import Estimate
from .angles import _wrap
from .backlash import backlash_of
from .cache import _cached, _pending
from .settings import SensorSettings


def exact_sense(plant, psi, dpsi):
    """What exact sensing gives the law (symbolic): theta = ik(psi), dtheta = K(psi) dpsi."""
    return plant.ik(psi), plant.joint_rates(psi, dpsi)


def _exact_sensor_function(model) -> ca.Function:
    psi, dpsi = ca.SX.sym("psi", 3), ca.SX.sym("dpsi", 3)
    return ca.Function("exact_sensor", [psi, dpsi], list(exact_sense(model, psi, dpsi)), ["psi", "dpsi"],
                       ["theta", "dtheta"])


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

    def reset(self, x):
        pass

    def measure(self, k, x) -> Estimate:
        """The estimate at tick k from the plant's state x (the joint side: psi, dpsi)."""
        psi, dpsi = x[0:3], x[3:6]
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
        bl = backlash_of(plant)
        self._on_motor = np.zeros(3, bool) if bl is None else bl.encoder_on_motor

    @property
    def noise(self) -> np.ndarray:
        """The seeded angle noise of every tick, (n_ticks + 1, 3) rad at the joint."""
        return self._noise

    def estimator_state(self) -> np.ndarray:
        """The estimator's part of the compiled tick's state (see :func:`~.tick.composed_tick`).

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

    def _read(self, x):
        """The angles the encoders see (rad at the joint) and their rates: the joint's, or with
        backlash the motor side's where the encoder sits on the motor."""
        theta, dtheta = (a.copy() for a in self._plant_state(x[0:3], x[3:6]))
        if len(x) > 9:
            on = self._on_motor
            theta[on], dtheta[on] = x[9:12][on], x[12:15][on]
        return theta, dtheta

    def reset(self, x):
        # the loop is assumed to have run before t = 0: the readings of the ticks before are
        # those of the initial state extrapolated back at the initial rates (noise-free)
        psi = x[0:3]
        theta, dtheta = self._read(x)
        past = [self._quantise(theta - j * self._dt * dtheta) for j in range(self._delay + 1, 0, -1)]
        self._prev = past[0]
        self._buffer = deque(past[1:])
        self._dtheta = dtheta.copy()
        self._psi = psi.copy()

    def measure(self, k, x) -> Estimate:
        """The estimate at tick k from the plant's state x (read as :meth:`_read` says)."""
        theta_true = self._read(x)[0]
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


def encoder_reading(plant, x, w, res):
    """The encoder reading of one tick (MX, (3,)): the joint angle plus the noise ``w``, quantised to
    ``res`` (:func:`_quantised`) and wrapped to (-pi, pi]; x the plant's state. With backlash an
    encoder on the motor reads the motor side (x[9:12]), one on the joint the joint."""
    theta = plant.ik(x[0:3])
    bl = backlash_of(plant)
    if bl is not None:
        on = bl.encoder_on_motor
        theta = ca.vertcat(*[x[9 + i] if on[i] else theta[i] for i in range(3)])
    q = _quantised(theta + w, res)
    return ca.atan2(ca.sin(q), ca.cos(q))


def estimator_step(model, theta_m, prev, dtheta_f, psi_prev, dt: float, alpha):
    """One tick of the encoder estimator, symbolic (as :class:`_EncoderSensor` computes it in Python).

    dtheta_f_next = dtheta_f + alpha (wrap(theta_m - prev) / dt - dtheta_f) (rad/s), psi =
    ``model.fk(theta_m, psi_prev)`` (Newton, warm-started), dpsi = K(psi)^-1 dtheta_f_next,
    fk_residual = max_i |wrap(ik(psi)_i - theta_m_i)| (rad). ``alpha`` a number or a symbol.

    Returns
    -------
    (psi, dpsi, dtheta_f_next, fk_residual)
    """
    step = theta_m - prev
    dtheta_f_n = dtheta_f + alpha * (ca.atan2(ca.sin(step), ca.cos(step)) / dt - dtheta_f)
    psi_est = model.fk(theta_m, psi_prev)
    dpsi_est = ca.solve(model.velocity_map(psi_est), dtheta_f_n)
    miss = model.ik(psi_est) - theta_m
    resid = ca.mmax(ca.fabs(ca.atan2(ca.sin(miss), ca.cos(miss))))
    return psi_est, dpsi_est, dtheta_f_n, resid
