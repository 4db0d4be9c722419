"""The dynamics along a path: coefficients of the joint torques and rates in (sddot, sdot^2).

For psi(s), dpsi = psi' sdot and ddpsi = psi' sddot + psi'' sdot^2, so the friction-free
joint torque is affine in (sddot, sdot^2)::

    tau = a(s) sddot + b(s) sdot^2 + c(s)
    a = K^-T M psi',  b = K^-T (M psi'' + C(psi, psi')),  c = K^-T g

(computed as a = f(psi, 0, psi') - f(psi, 0, 0), b = f(psi, psi', psi'') - f(psi, 0, 0),
c = f(psi, 0, 0) with f the task-space forces, mapped by K^-T; the rotor inertia is part of M
and C). One CasADi Function, compiled to C, returns a, b, c and the joint-rate coefficients
k = K psi' (dtheta = k sdot) and j (ddtheta = k sddot + j sdot^2) for the whole grid in one call.

Also here: the compiled model shared by problems of equal dynamics (:func:`model_for`), the
grid of path positions (:func:`curvature_grid`) and the bound on x = sdot^2 that the joint
speed limits give (:func:`_xbound`).
"""

from __future__ import annotations

import weakref

import casadi as ca
import numpy as np

from ..batch import BatchFunction
from ..codegen import compiled
from ..errors import InputError
from ..model import inv3
from ..paths import Path
from .limits import Limits

#: platform-rate cap (rad/s) used where no joint speed bound applies (toppra needs a bound)
_PLATFORM_RATE_CAP = 1e3


_MODELS: dict[str, object] = {}
_COEFFS: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()
_NEEDED = ("ik", "joint_rates", "joint_accelerations", "inverse_dynamics", "singularity")


def model_for(problem):
    """The (compiled) model of ``problem``, shared between problems whose dynamics are equal.

    Problems that differ only in limits (``dataclasses.replace`` with other actuator limits,
    as motor selection does) share one model: the mechanism fingerprint excludes the limits.
    """
    key = problem.mechanism.fingerprint()
    model = _MODELS.get(key)
    if model is None:
        model = problem.model
        missing = [n for n in _NEEDED if n not in model.np._compiled]
        if missing:
            model.compile(missing)
        _MODELS[key] = model
    return model


class _Coefficients:
    """Batched, compiled evaluation of the path-dynamics coefficients of one model."""

    def __init__(self, model):
        from ..parametric import BoundModel
        if isinstance(model, BoundModel):      # a design of the parametric model: its shared library, no new code
            model.compile(["path_coefficients"])
            self.fun = lambda psi, p1, p2: [model.np.call("path_coefficients", psi, p1, p2)]
            return
        psi, p1, p2 = ca.SX.sym("psi", 3), ca.SX.sym("dpsi_ds", 3), ca.SX.sym("ddpsi_ds2", 3)
        zero = ca.SX.zeros(3)
        tf = model.functions["task_forces"]
        fc = tf(psi, zero, zero)
        fa = tf(psi, zero, p1) - fc
        fb = tf(psi, p1, p2) - fc
        K = model.functions["velocity_map"](psi)
        KiT = inv3(K).T
        a = ca.mtimes(KiT, fa)
        b = ca.mtimes(KiT, fb)
        c = ca.mtimes(KiT, fc)
        k = ca.mtimes(K, p1)
        j = model.functions["joint_accelerations"](psi, p1, p2)
        fun = ca.Function("timing_coefficients", [psi, p1, p2], [ca.vertcat(a, b, c, k, j)],
                          ["psi", "dpsi_ds", "ddpsi_ds2"], ["abckj"], {"cse": True})
        self.fun = BatchFunction(compiled(fun))

    def __call__(self, psi, p1, p2) -> dict[str, np.ndarray]:
        """a, b, c (N*m per (1/s^2)), k (rad), j (rad): each shape (N, 3)."""
        out = self.fun(psi, p1, p2)[0]
        return {"a": out[:, 0:3], "b": out[:, 3:6], "c": out[:, 6:9], "k": out[:, 9:12], "j": out[:, 12:15]}


def coefficients(model, path: Path, s) -> dict[str, np.ndarray]:
    """Path-dynamics coefficients at path positions ``s`` (shape (N,)); see the module docstring.

    Returns
    -------
    dict with psi, dpsi_ds, ddpsi_ds2 and a, b, c, k, j, each shape (N, 3).
    """
    fn = _COEFFS.get(model)
    if fn is None:
        fn = _COEFFS[model] = _Coefficients(model)
    psi, p1, p2 = path.evaluate(np.asarray(s, float))
    out = fn(psi, p1, p2)
    out.update(psi=psi, dpsi_ds=p1, ddpsi_ds2=p2)
    return out



def curvature_grid(path: Path, n_points: int) -> np.ndarray:
    """Grid of ``n_points`` path positions in [0, 1], denser where the path bends.

    The grid equidistributes w(s) = 0.2 + |psi'| / mean|psi'| + sqrt(|psi''| / mean|psi''|):
    a uniform floor, arc length, and the square root of the second derivative (the size that
    sets the error of a piecewise-linear model of the path between grid points).
    """
    if n_points < 3:
        raise InputError(f"grid_points = {n_points}: must be >= 3")
    s = np.linspace(0.0, 1.0, 4 * n_points + 1)
    _, p1, p2 = path.evaluate(s)
    n1, n2 = np.linalg.norm(p1, axis=1), np.linalg.norm(p2, axis=1)
    w = 0.2 + (n1 / n1.mean() if n1.mean() > 0 else 0) + (np.sqrt(n2 / n2.mean()) if n2.mean() > 0 else 0)
    W = np.concatenate([[0.0], np.cumsum(0.5 * (w[1:] + w[:-1]) * np.diff(s))])
    grid = np.interp(np.linspace(0.0, W[-1], n_points), W, s)
    grid[0], grid[-1] = 0.0, 1.0
    return grid


def _xbound(co, limits: Limits):
    """Bounds [0, x_max] on x = sdot^2 from the joint speeds, shape (N, 2), and whether the
    platform-rate cap bound where a joint has no speed limit."""
    k = np.abs(co["k"])
    with np.errstate(divide="ignore"):
        x = np.where(k > 0, (limits.max_speed / np.where(k > 0, k, 1.0)) ** 2, np.inf).min(axis=1)
    p = np.linalg.norm(co["dpsi_ds"], axis=1)
    with np.errstate(divide="ignore"):
        cap = np.where(p > 0, (_PLATFORM_RATE_CAP / np.where(p > 0, p, 1.0)) ** 2, 1e12)
    capped = ~np.isfinite(x) | (x > cap)
    x = np.minimum(x, cap)
    return np.column_stack([np.zeros_like(x), x]), bool(np.any(capped & np.isinf(limits.max_speed).any()))


