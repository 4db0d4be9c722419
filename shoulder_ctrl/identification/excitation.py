"""An excitation trajectory for identification: a periodic Fourier series in the task coordinates psi
(``coordinates = "task"``) or in the joint angles theta (``"joint"``).

Each coordinate j of q = psi or theta (Swevers et al. 1997, here with the start posture built in)::

    q_j(t) = q0_j + sum_k a_jk sin(k w t) + b_jk (cos(k w t) - 1),      w = 2 pi / T, k = 1..H

is T-periodic, starts and ends (every period) at q0 (theta0 = ik(psi0) in joint coordinates), and is at
rest there when
sum_k k a_jk = 0 (dpsi(0) = 0) and sum_k k^2 b_jk = 0 (ddpsi(0) = 0): the coefficients live in the null
space of those two rows, 2 H - 2 free numbers per coordinate. The design maximises the information of
the stacked base-parameter regressor W (Y_b of :func:`shoulder_ctrl.regressor.base_parameters` over one
period's samples, columns scaled to unit norm so that parameters of different units weigh alike):
``criterion = "cond"`` minimises log cond(W), ``"logdet"`` maximises log det(W^T W) (columns scaled by
fixed norms from random states), by SLSQP (finite-difference gradients) from ``starts`` random starts,
each first scaled into the limits. The limits, on the design grid during the search and then on the
fine grid of ``check_rate`` (the result's verdict):

* |q_j - q0_j| <= ``amplitude`` (and |theta_j - theta_j(psi0)| <= ``joint_range`` when given);
* |dtheta_j| <= ``speed_fraction`` max_speed_j, |ddtheta_j| <= max_acceleration_j (when the problem
  has one), |tau_j| <= ``torque_fraction`` max_torque_j with the model's inverse dynamics (friction in);
* every singularity measure (serial, parallel, Euler; :meth:`ShoulderModel.singularity_measures`)
  >= ``singularity_margin``.

If the fine grid finds a limit the design grid missed, the whole series is scaled down until it holds
(reported in the message). The comparison: a plain sinusoid q_j = q0_j + A_j sin(w t + 2 pi j / 3)
with A_j the design's own largest excursion, its regressor stacked on the same fine grid.

In joint coordinates psi follows by the forward kinematics (Newton, warm-started sample to sample in
time order from psi0: the working and assembly modes of psi0), dpsi = K^-1 dtheta and
ddpsi = K^-1 (ddtheta - dK/dt dpsi); a sample where it fails is NaN (and violates the limits).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg

from .. import interrupts
from ..errors import InputError
from ..trajectory import Trajectory

CRITERIA = ("cond", "logdet")
COORDINATES = ("task", "joint")


@dataclass(frozen=True)
class ExcitationSettings:
    """How to design the excitation (see the module docstring). Units: s, rad, Hz.

    Parameters
    ----------
    period : float
        Base period T, s.
    harmonics : int
        Number of harmonics H (>= 2: at rest at the ends takes two of the 2 H coefficients).
    periods : int
        Periods in the exported trajectory (the data file repeats the motion; more periods average noise).
    amplitude : float
        Largest |q_j - q0_j| of the series' coordinates, rad.
    joint_range : float or None
        Largest |theta_j - theta_j(psi0)|, rad (None: not checked).
    speed_fraction, torque_fraction : float
        Fractions of max_speed and max_torque the excitation may use (the rest is the loop's).
    singularity_margin : float
        Least singularity measure (serial, parallel, Euler).
    criterion : {"cond", "logdet"}
    starts : int
        Random starts of the optimisation.
    seed : int
    design_samples : int
        Samples per period on the design grid.
    check_rate : float
        Rate of the fine grid that checks the limits, Hz.
    max_iterations : int
        SLSQP iterations per start.
    start_posture : tuple of 3 float
        psi0, rad.
    coordinates : {"task", "joint"}
        The series' coordinates: psi or theta.
    """

    period: float = 10.0
    harmonics: int = 5
    periods: int = 1
    amplitude: float = 0.5
    joint_range: float | None = None
    speed_fraction: float = 0.8
    torque_fraction: float = 0.6
    singularity_margin: float = 0.1
    criterion: str = "cond"
    starts: int = 4
    seed: int = 0
    design_samples: int = 120
    check_rate: float = 1000.0
    max_iterations: int = 60
    start_posture: tuple = (0.0, 0.0, 0.0)
    coordinates: str = "task"

    def __post_init__(self):
        def rule(name, ok, text):
            if not ok:
                from ..config import _fmt
                v = getattr(self, name)          # a number as given; a text or list cut (a 1 MB --criterion)
                raise InputError(f"excitation.{name} = {repr(v) if isinstance(v, (int, float)) else _fmt(v)}: {text}")
        rule("period", _finite(self.period) and 0.05 <= self.period <= 3600, "must be in [0.05, 3600] s")
        rule("harmonics", _int(self.harmonics) and 2 <= self.harmonics <= 30, "must be an integer in [2, 30]")
        rule("periods", _int(self.periods) and 1 <= self.periods <= 1000, "must be an integer in [1, 1000]")
        rule("amplitude", _finite(self.amplitude) and 0 < self.amplitude <= math.pi, "must be in (0, pi] rad")
        rule("joint_range", self.joint_range is None or (_finite(self.joint_range) and self.joint_range > 0),
             "must be > 0 rad")
        for name in ("speed_fraction", "torque_fraction"):
            rule(name, _finite(getattr(self, name)) and 0 < getattr(self, name) <= 1, "must be in (0, 1]")
        rule("singularity_margin", _finite(self.singularity_margin) and 0 <= self.singularity_margin < 1,
             "must be in [0, 1)")
        rule("criterion", self.criterion in CRITERIA, f"must be one of {', '.join(CRITERIA)}")
        rule("coordinates", self.coordinates in COORDINATES, f"must be one of {', '.join(COORDINATES)}")
        rule("starts", _int(self.starts) and 1 <= self.starts <= 100, "must be an integer in [1, 100]")
        rule("seed", _int(self.seed) and 0 <= self.seed <= 2 ** 32 - 1, "must be an integer in [0, 2**32 - 1]")
        rule("design_samples", _int(self.design_samples) and 4 * self.harmonics <= self.design_samples <= 5000,
             f"must be an integer in [4 harmonics = {4 * self.harmonics}, 5000]")
        rule("check_rate", _finite(self.check_rate) and 1 <= self.check_rate <= 1e5, "must be in [1, 1e5] Hz")
        rule("max_iterations", _int(self.max_iterations) and 1 <= self.max_iterations <= 10000,
             "must be an integer in [1, 10000]")
        p0 = np.asarray(self.start_posture, float)
        rule("start_posture", p0.shape == (3,) and np.all(np.isfinite(p0)), "must be 3 finite angles, rad")
        if self.check_rate * self.period * self.periods > 2e7:
            raise InputError(f"excitation.check_rate = {self.check_rate:g} Hz over {self.period * self.periods:g} s: "
                             "more than 2e7 samples (lower the rate)")


def _finite(x) -> bool:
    return isinstance(x, (int, float, np.floating, np.integer)) and math.isfinite(x)


def _int(x) -> bool:
    return isinstance(x, (int, np.integer)) and not isinstance(x, bool)


class FourierExcitation(Trajectory):
    """psi(t) of the module docstring over ``periods`` periods (at rest at both ends).

    Parameters
    ----------
    psi0 : array_like, shape (3,)
        Start posture, rad.
    period : float
        s.
    a, b : array_like, shape (3, H)
        Sine and cosine coefficients, rad (of psi, or of theta in joint coordinates).
    periods : int
    coordinates : {"task", "joint"}
    model : ShoulderModel
        Needed in joint coordinates (the forward kinematics).
    """

    kind = "fourier"

    def __init__(self, psi0, period: float, a, b, periods: int = 1, coordinates: str = "task", model=None):
        if coordinates not in COORDINATES:
            raise InputError(f"FourierExcitation: coordinates = {coordinates!r}: must be one of {', '.join(COORDINATES)}")
        if coordinates == "joint" and model is None:
            raise InputError("FourierExcitation: joint coordinates need the model (forward kinematics)")
        self.coordinates, self.model = coordinates, model
        self.psi0 = np.asarray(psi0, float).reshape(3)
        self.q0 = self.psi0 if coordinates == "task" else np.asarray(model.np.ik(self.psi0), float).reshape(3)
        self.period = float(period)
        self.a = np.asarray(a, float)
        self.b = np.asarray(b, float)
        if self.a.ndim != 2 or self.a.shape[0] != 3 or self.a.shape != self.b.shape:
            raise InputError(f"FourierExcitation: coefficients of shapes {self.a.shape}, {self.b.shape}: "
                             "must both be (3, H)")
        self.periods = int(periods)
        self.duration = self.period * self.periods

    @property
    def harmonics(self) -> int:
        return self.a.shape[1]

    def series(self, t):
        """q, dq, ddq of the series' coordinates at t (N,), each (N, 3); t clipped to [0, duration]."""
        t = np.clip(np.atleast_1d(np.asarray(t, float)), 0.0, self.duration)
        k = np.arange(1, self.harmonics + 1)
        w = 2 * np.pi / self.period * k                     # (H,)
        s, c = np.sin(np.outer(t, w)), np.cos(np.outer(t, w))  # (N, H)
        q = self.q0 + s @ self.a.T + (c - 1) @ self.b.T
        dq = (c * w) @ self.a.T - (s * w) @ self.b.T
        ddq = -(s * w ** 2) @ self.a.T - (c * w ** 2) @ self.b.T
        return q, dq, ddq

    def sample(self, t):
        """psi, dpsi, ddpsi at t (N,), each (N, 3); t clipped to [0, duration] (at rest outside)."""
        q, dq, ddq = self.series(t)
        if self.coordinates == "task":
            return q, dq, ddq
        return joint_to_task(self.model, q, dq, ddq, self.psi0, np.atleast_1d(np.asarray(t, float)))

    def scaled(self, factor: float) -> "FourierExcitation":
        """The same series with every coefficient times ``factor``."""
        return FourierExcitation(self.psi0, self.period, self.a * factor, self.b * factor, self.periods,
                                 self.coordinates, self.model)

    def repeated(self, periods: int) -> "FourierExcitation":
        """The same series over ``periods`` periods."""
        return FourierExcitation(self.psi0, self.period, self.a, self.b, periods, self.coordinates, self.model)

    def to_dict(self) -> dict:
        return {"kind": self.kind, "coordinates": self.coordinates, "duration_s": self.duration,
                "period_s": self.period, "periods": self.periods, "psi0": self.psi0, "q0": self.q0,
                "a": self.a, "b": self.b}


def excitation_from_dict(data: dict, model=None, periods: int | None = None) -> FourierExcitation:
    """Rebuild a :class:`FourierExcitation` from :meth:`FourierExcitation.to_dict` (``excitation.json``'s
    ``coefficients``), over ``periods`` periods (default its own)."""
    return FourierExcitation(data["psi0"], data["period_s"], data["a"], data["b"],
                             int(periods if periods is not None else data.get("periods", 1)),
                             data.get("coordinates", "task"), model)


def joint_to_task(model, theta, dtheta, ddtheta, psi0, t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """psi, dpsi, ddpsi of joint motions (N, 3) at times t (N,): the forward kinematics warm-started in time
    order from psi0; rows where it does not converge are NaN."""
    order = np.argsort(t, kind="stable")
    psi = np.full_like(theta, np.nan)
    g = np.asarray(psi0, float)
    fk = model.np.fk
    for k in order:
        x = np.asarray(fk(theta[k], g), float).reshape(3)
        if np.all(np.isfinite(x)):
            psi[k] = g = x
    res = np.abs(np.angle(np.exp(1j * (np.reshape(model.np.ik(np.nan_to_num(psi)), (-1, 3)) - theta)))).max(axis=1)
    psi[~(res <= 1e-8)] = np.nan
    K = np.reshape(model.np.velocity_map(np.nan_to_num(psi)), (-1, 3, 3))
    with np.errstate(all="ignore"):
        dpsi = np.linalg.solve(K, dtheta[..., None])[..., 0]
        bias = np.reshape(model.np.joint_accelerations(np.nan_to_num(psi), np.nan_to_num(dpsi),
                                                      np.zeros_like(psi)), (-1, 3))
        ddpsi = np.linalg.solve(K, (ddtheta - bias)[..., None])[..., 0]
    bad = ~np.isfinite(psi).all(axis=1)
    dpsi[bad] = ddpsi[bad] = np.nan
    return psi, dpsi, ddpsi


def rest_null_space(harmonics: int) -> np.ndarray:
    """Basis of the coefficients (a_1..a_H, b_1..b_H) of one coordinate at rest at t = 0, shape (2H, 2H - 2)."""
    k = np.arange(1, harmonics + 1, dtype=float)
    C = np.zeros((2, 2 * harmonics))
    C[0, :harmonics] = k
    C[1, harmonics:] = k ** 2
    return scipy.linalg.null_space(C)


@dataclass(frozen=True)
class ExcitationResult:
    """A designed excitation.

    Attributes
    ----------
    success : bool
        Every limit holds on the fine grid.
    message : str
    trajectory : FourierExcitation
    criterion : str
    condition_number : float
        cond of the column-normalised stacked base regressor on the fine grid (one period).
    sinusoid_condition_number : float
        The same for the plain sinusoid of the same amplitudes (inf when rank-deficient).
    log_det : float
        log det(W^T W) of the fixed-scaled regressor (fine grid, per sample row).
    limits : dict
        Per quantity: the maxima on the fine grid (3,) and the bound (3,).
    base_parameter_names : list of str
    starts : list of dict
        Per start: the criterion's value and SLSQP's status.
    settings : ExcitationSettings
    """

    success: bool
    message: str
    trajectory: FourierExcitation
    criterion: str
    condition_number: float
    sinusoid_condition_number: float
    log_det: float
    limits: dict
    base_parameter_names: list
    starts: list
    settings: ExcitationSettings = field(repr=False)

    def summary(self) -> dict:
        """JSON-able summary (numbers in SI units)."""
        return {"success": self.success, "message": self.message, "criterion": self.criterion,
                "condition_number": self.condition_number,
                "sinusoid_condition_number": self.sinusoid_condition_number, "log_det": self.log_det,
                "period_s": self.trajectory.period, "periods": self.trajectory.periods,
                "harmonics": self.trajectory.harmonics, "duration_s": self.trajectory.duration,
                "base_parameters": len(self.base_parameter_names), "base_parameter_names": self.base_parameter_names,
                "limits": self.limits, "starts": self.starts, "coefficients": self.trajectory.to_dict()}


def stacked_regressor(model, bp, psi, dpsi, ddpsi) -> np.ndarray:
    """Y_b over the samples stacked, shape (3 N, r) (rows: sample-major, joint-minor)."""
    from ..regressor import regressor
    Y = regressor(model, psi, dpsi, ddpsi)
    return bp.base_regressor(np.reshape(Y, (-1, 3, Y.shape[-1]))).reshape(-1, bp.rank)


def condition_number(W: np.ndarray) -> float:
    """cond of W with its columns scaled to unit 2-norm (inf when a column is zero or W rank-deficient)."""
    if not np.all(np.isfinite(W)):
        return math.inf
    norms = np.linalg.norm(W, axis=0)
    if np.any(norms == 0):
        return math.inf
    s = np.linalg.svd(W / norms, compute_uv=False)
    return float(s[0] / s[-1]) if s[-1] > 0 else math.inf


def plain_sinusoid(psi0, amplitudes, period: float, t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """q_j = q0_j + A_j sin(w t + 2 pi j / 3) and its derivatives at t (N,), each (N, 3) (``psi0``: q0)."""
    w = 2 * np.pi / period
    ph = 2 * np.pi * np.arange(3) / 3
    arg = w * np.asarray(t, float)[:, None] + ph
    A = np.asarray(amplitudes, float)
    return np.asarray(psi0) + A * np.sin(arg), A * w * np.cos(arg), -A * w ** 2 * np.sin(arg)


class _Problem:
    """The limits, criterion and parametrisation of one design (shared by every start)."""

    def __init__(self, model, settings: ExcitationSettings, bp, column_scale):
        self.model, self.s, self.bp, self.column_scale = model, settings, bp, column_scale
        act = model.mechanism.actuators
        self.H = settings.harmonics
        self.N = rest_null_space(self.H)
        self.psi0 = np.asarray(settings.start_posture, float)
        self.theta0 = np.asarray(model.np.ik(self.psi0), float).reshape(3)
        self.bounds = {"excursion": np.full(3, settings.amplitude),
                       "joint_rate": settings.speed_fraction * np.asarray(act.max_speed, float),
                       "torque": settings.torque_fraction * np.asarray(act.max_torque, float)}
        if act.max_acceleration is not None:
            self.bounds["joint_acceleration"] = np.asarray(act.max_acceleration, float)
        if settings.joint_range is not None:
            self.bounds["joint_excursion"] = np.full(3, settings.joint_range)
        self.t_design = np.linspace(0.0, settings.period, settings.design_samples, endpoint=False)

    def trajectory(self, z, periods: int = 1) -> FourierExcitation:
        c = (self.N @ np.reshape(z, (3, -1)).T).T          # (3, 2H)
        return FourierExcitation(self.psi0, self.s.period, c[:, :self.H], c[:, self.H:], periods, self.s.coordinates,
                                 self.model)

    def evaluate(self, traj: FourierExcitation, t) -> dict:
        """Maxima of the limited quantities, the singularity measures and the stacked regressor at t."""
        q = traj.series(t)[0]
        psi, dpsi, ddpsi = traj.sample(t)
        if not np.all(np.isfinite(psi)) or not np.all(np.isfinite(ddpsi)):
            return None                    # the forward kinematics failed somewhere: every limit violated
        npm = self.model.np
        out = {"excursion": np.abs(q - traj.q0).max(axis=0),
               "joint_rate": np.abs(np.reshape(npm.joint_rates(psi, dpsi), (-1, 3))).max(axis=0),
               "torque": np.abs(np.reshape(npm.inverse_dynamics(psi, dpsi, ddpsi), (-1, 3))).max(axis=0)}
        if "joint_acceleration" in self.bounds:
            out["joint_acceleration"] = np.abs(np.reshape(npm.joint_accelerations(psi, dpsi, ddpsi),
                                                          (-1, 3))).max(axis=0)
        if "joint_excursion" in self.bounds:
            th = np.reshape(npm.ik(psi), (-1, 3))
            out["joint_excursion"] = np.abs(np.angle(np.exp(1j * (th - self.theta0)))).max(axis=0)
        serial, parallel, euler = npm.singularity_measures(psi)
        meas = np.array([np.nanmin(serial) if np.all(np.isfinite(serial)) else 0.0, parallel.min(), euler.min()])
        out["singularity"] = meas
        out["W"] = stacked_regressor(self.model, self.bp, psi, dpsi, ddpsi)
        return out

    def margins(self, ev: dict | None) -> np.ndarray:
        """g >= 0 when every limit holds (relative margins; -1 everywhere after a failed kinematics)."""
        if ev is None:
            return np.full(3 * len(self.bounds) + 3 * (self.s.singularity_margin > 0), -1.0)
        g = [1.0 - ev[k] / b for k, b in self.bounds.items()]
        if self.s.singularity_margin > 0:
            g.append(ev["singularity"] / self.s.singularity_margin - 1.0)
        return np.concatenate(g)

    def criterion(self, W: np.ndarray) -> float:
        """The value minimised: log cond (``cond``) or -log det / rows (``logdet``)."""
        if self.s.criterion == "cond":
            norms = np.linalg.norm(W, axis=0)
            lam = _gram_eigenvalues(W / np.where(norms > 0, norms, 1.0))
            return float(0.5 * (np.log(lam[-1]) - np.log(max(lam[0], 1e-300))))
        lam = _gram_eigenvalues(W / self.column_scale)
        return float(-np.sum(np.log(np.maximum(lam, 1e-300))) / len(W))

    def fit_scale(self, traj: FourierExcitation, t, margin: float = 0.0, hi: float = 1.0) -> float:
        """Largest factor in (0, hi] (bisection) with every margin >= ``margin`` at t."""
        if np.all(self.margins(self.evaluate(traj.scaled(hi), t)) >= margin):
            return hi
        lo = 0.0
        for _ in range(30):
            mid = 0.5 * (lo + hi)
            if np.all(self.margins(self.evaluate(traj.scaled(mid), t)) >= margin):
                lo = mid
            else:
                hi = mid
        return lo


def _gram_eigenvalues(W: np.ndarray) -> np.ndarray:
    """Eigenvalues of W^T W, ascending (the squared singular values of W; a small symmetric problem)."""
    # einsum, not BLAS: on a loaded machine the threaded BLAS product of this small matrix took 10 ms
    return np.linalg.eigvalsh(np.einsum("ij,ik->jk", W, W))


def column_scales(model, bp, n: int = 200, seed: int = 0) -> np.ndarray:
    """RMS of each base-regressor column over random regular states (the fixed scales of ``logdet``), (r,)."""
    rng = np.random.default_rng(seed)
    psi = rng.uniform(-0.4, 0.4, (n, 3))
    W = stacked_regressor(model, bp, psi, rng.uniform(-2, 2, (n, 3)), rng.uniform(-20, 20, (n, 3)))
    rms = np.sqrt(np.mean(W ** 2, axis=0))
    return np.where(rms > 0, rms, 1.0)


def design_excitation(model, settings: ExcitationSettings | None = None, bp=None) -> ExcitationResult:
    """Design the excitation of ``model`` (a ShoulderModel with its mechanism) under ``settings``.

    Parameters
    ----------
    model : ShoulderModel
    settings : ExcitationSettings
    bp : BaseParameters, optional
        Default :func:`shoulder_ctrl.regressor.base_parameters` of ``model``.

    Returns
    -------
    ExcitationResult
    """
    from scipy.optimize import minimize
    from ..regressor import base_parameters
    settings = settings or ExcitationSettings()
    bp = bp if bp is not None else base_parameters(model)
    prob = _Problem(model, settings, bp, column_scales(model, bp))
    model.check_posture(prob.psi0)
    rng = np.random.default_rng(settings.seed)
    nz = 3 * (2 * prob.H - 2)
    td = prob.t_design
    starts, best = [], None
    for k in range(settings.starts):
        interrupts.check()
        z0 = rng.standard_normal(nz)
        traj0 = prob.trajectory(z0)
        # into the limits with a 5 % margin (a scale of the whole series), then the search
        big = settings.amplitude / max(np.abs(traj0.series(td)[0] - traj0.q0).max(), 1e-12)
        z0 = z0 * prob.fit_scale(traj0, td, 0.05, big)
        cache = {}

        def ev(z):
            key = z.tobytes()
            if key not in cache:
                interrupts.check()
                if len(cache) > 4 * nz:         # the objective's and the constraints' differences share points
                    cache.clear()
                cache[key] = prob.evaluate(prob.trajectory(z), td)
            return cache[key]

        res = minimize(lambda z: prob.criterion(ev(z)["W"]) if ev(z) is not None else 1e3, z0, method="SLSQP",
                       constraints=[{"type": "ineq", "fun": lambda z: prob.margins(ev(z))}],
                       options={"maxiter": settings.max_iterations, "ftol": 1e-6, "eps": 1e-7})
        z = res.x if np.all(prob.margins(ev(res.x)) >= -1e-6) else z0
        value = prob.criterion(ev(z)["W"]) if ev(z) is not None else np.inf
        starts.append({"start": k, "criterion": value, "status": int(res.status), "solver_message": str(res.message),
                       "iterations": int(res.nit)})
        if best is None or value < best[0]:
            best = (value, z)
    traj = prob.trajectory(best[1], settings.periods)
    # the fine grid over one period (the motion is periodic)
    n_fine = max(int(round(settings.period * settings.check_rate)), 2)
    tf = np.arange(n_fine) / settings.check_rate
    ev_fine = prob.evaluate(traj, tf)
    message = (f"excitation of {settings.harmonics} harmonics over T = {settings.period:g} s "
               f"(best of {settings.starts} starts, criterion {settings.criterion})")
    if not np.all(prob.margins(ev_fine) >= 0):
        f = prob.fit_scale(traj, tf, 0.0)
        traj = traj.scaled(f)
        ev_fine = prob.evaluate(traj, tf)
        message += f"; scaled by {f:.4f} to meet the limits on the {settings.check_rate:g} Hz grid"
    success = bool(np.all(prob.margins(ev_fine) >= -1e-12))
    limits = {k: {"max": ev_fine[k], "bound": b} for k, b in prob.bounds.items()}
    limits["singularity"] = {"min": ev_fine["singularity"], "bound": settings.singularity_margin,
                             "measures": ["serial", "parallel", "euler"]}
    if not success:
        message += "; a limit is violated on the fine grid"
    W = ev_fine["W"]
    cond = condition_number(W)
    s = np.linalg.svd(W / prob.column_scale, compute_uv=False)
    logdet = float(2 * np.sum(np.log(np.maximum(s, 1e-300))) - W.shape[1] * np.log(len(W)))
    amp = ev_fine["excursion"]
    q_sin = plain_sinusoid(traj.q0, amp, settings.period, tf)
    if settings.coordinates == "joint":
        q_sin = joint_to_task(model, *q_sin, prob.psi0, tf)
    Ws = stacked_regressor(model, bp, *q_sin)
    sin_cond = condition_number(Ws)
    message += f": cond {cond:.4g} against {sin_cond:.4g} for a plain sinusoid of the same amplitude"
    return ExcitationResult(success, message, traj, settings.criterion, cond, sin_cond, logdet,
                            limits, list(bp.names), starts, settings)
