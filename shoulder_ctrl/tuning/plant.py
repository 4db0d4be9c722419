"""Joint plant models and their zero-order-hold sampling.

* :class:`JointPlant` is one joint: ``1 / ((T_a s + 1)(J s^2 + b s))`` (effective inertia J,
  kg*m^2; viscous friction b, N*m*s/rad; first-order actuator lag T_a, s), sampled with a
  zero-order hold at the control rate (``control.c2d``) and followed by ``delay_ticks`` ticks
  of delay.
* :func:`_continuous_plant` is the joint-space plant ``M e'' + B e' + G e = tau`` (with the lag),
  batched over postures; :func:`_zoh` samples it with a batched matrix exponential
  (:func:`_expm_batch`).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from ..imports import python_control
from .target import DEFAULT_RATE_HZ


def _expm_batch(X: np.ndarray) -> np.ndarray:
    """Matrix exponential of a stack (..., n, n): scaling and squaring of an 18-term Taylor series.

    Batched in numpy (scipy's expm loops over the stack in Python); the scaling brings every
    norm below 1/2, where 18 terms leave a truncation below 1e-20 of the result.
    """
    X = np.asarray(X, float)
    norm = np.abs(X).sum(axis=-2).max(axis=-1).max() if X.size else 0.0
    squarings = max(0, int(math.ceil(math.log2(norm / 0.5)))) if norm > 0.5 else 0
    Y = X / 2.0 ** squarings
    eye = np.broadcast_to(np.eye(X.shape[-1]), X.shape)
    E = eye.copy()
    term = eye.copy()
    for k in range(1, 19):
        term = term @ Y / k
        E = E + term
    for _ in range(squarings):
        E = E @ E
    return E


def _zoh(Ac: np.ndarray, Bc: np.ndarray, ts: float) -> tuple[np.ndarray, np.ndarray]:
    """Zero-order-hold discretisation, batched over leading axes: (Ad, Bd)."""
    n, m = Ac.shape[-1], Bc.shape[-1]
    big = np.zeros(Ac.shape[:-2] + (n + m, n + m))
    big[..., :n, :n] = Ac
    big[..., :n, n:] = Bc
    E = _expm_batch(big * ts)
    return E[..., :n, :n], E[..., :n, n:]


def _continuous_plant(M, B, G, lag):
    """Continuous joint-space plant, batched: states (theta, omega[, tau_a]), inputs (u, w).

    M, B, G : (..., n, n) inertia, viscous friction, gravity stiffness. Returns (Ac, Bc) with Bc
    of width 2n: the commanded torque u (through the lag) and a torque disturbance w at the joint.
    """
    M = np.asarray(M, float)
    n = M.shape[-1]
    Minv = np.linalg.inv(M)
    nl = n if lag > 0 else 0
    nx = 2 * n + nl
    batch = M.shape[:-2]
    Ac = np.zeros(batch + (nx, nx))
    Bc = np.zeros(batch + (nx, 2 * n))
    eye = np.eye(n)
    Ac[..., :n, n:2 * n] = eye
    Ac[..., n:2 * n, :n] = -Minv @ G
    Ac[..., n:2 * n, n:2 * n] = -Minv @ B
    Bc[..., n:2 * n, n:] = Minv
    if lag > 0:
        Ac[..., n:2 * n, 2 * n:] = Minv
        Ac[..., 2 * n:, 2 * n:] = -eye / lag
        Bc[..., 2 * n:, :n] = eye / lag
    else:
        Bc[..., n:2 * n, :n] = Minv
    return Ac, Bc


@dataclass(frozen=True)
class JointPlant:
    """One actuated joint as the controller sees it.

    ``1 / ((T_a s + 1)(J s^2 + b s))`` from torque command to joint angle, sampled with a
    zero-order hold every ``sample_time`` and delayed by ``delay_ticks`` ticks.

    Parameters
    ----------
    inertia : float
        Effective inertia J at the joint, kg*m^2: the model's joint-space inertia, so a drive's
        reflected inertia N^2 (J_rotor + J_gear) is included (:mod:`shoulder_ctrl.drives`).
    viscous_friction : float
        b, N*m*s/rad.
    actuator_lag : float
        T_a, s (0 = none).
    sample_time : float
        T_s, s.
    delay_ticks : int
    """

    inertia: float
    viscous_friction: float = 0.0
    actuator_lag: float = 0.0
    sample_time: float = 1.0 / DEFAULT_RATE_HZ
    delay_ticks: int = 1

    def __post_init__(self):
        if not (math.isfinite(self.inertia) and self.inertia > 0):
            raise InputError(f"inertia = {self.inertia:g} kg*m^2: must be > 0")
        if not self.viscous_friction >= 0:
            raise InputError(f"viscous_friction = {self.viscous_friction:g} N*m*s/rad: must be >= 0")

    def transfer_function(self):
        """The continuous plant theta / tau_cmd as a ``control.TransferFunction`` (no delay)."""
        control = python_control()
        den = np.polymul([self.actuator_lag, 1.0], [self.inertia, self.viscous_friction, 0.0])
        return control.tf([1.0], np.trim_zeros(den, "f"))

    def state_space(self):
        """The continuous plant as ``control.StateSpace``: inputs (tau_cmd, w), outputs (theta, omega)."""
        control = python_control()
        Ac, Bc = _continuous_plant([[self.inertia]], [[self.viscous_friction]], [[0.0]], self.actuator_lag)
        nx = Ac.shape[0]
        C = np.zeros((2, nx))
        C[0, 0] = C[1, 1] = 1.0
        return control.ss(Ac, Bc, C, np.zeros((2, 2)))

    def discrete(self):
        """The plant sampled by ``control.c2d(..., method="zoh")`` (no delay): a discrete StateSpace."""
        control = python_control()
        return control.c2d(self.state_space(), self.sample_time, method="zoh")

    def with_inertia(self, inertia: float) -> "JointPlant":
        from dataclasses import replace
        return replace(self, inertia=float(inertia))


@functools.lru_cache(maxsize=256)
def _discrete_matrices(plant: JointPlant) -> tuple[np.ndarray, np.ndarray]:
    """(Ad, Bd) of ``plant.discrete()`` (control.c2d, zoh), cached per plant."""
    P = plant.discrete()
    Ad, Bd = np.array(P.A), np.array(P.B)
    Ad.flags.writeable = False
    Bd.flags.writeable = False
    return Ad, Bd
