"""Timed trajectories psi(t): the result of :mod:`shoulder_ctrl.timing`.

Every trajectory has the interface of :class:`shoulder_ctrl.motion.Motion`: ``.duration`` (s)
and ``.sample(t) -> (psi, dpsi, ddpsi)``, each shape (N, 3) for t of shape (N,), vectorised
(no Python loop over samples), plus :meth:`Trajectory.evaluate` that adds the joint-space
quantities and the feed-forward torque from a model, and :meth:`Trajectory.to_dict` (the
files are written by :mod:`shoulder_ctrl.report.timing`).

Two representations, both evaluated *exactly* (psi, dpsi, ddpsi are the true first and second
time derivatives of the same function, so a controller sees consistent references):

* :class:`PathTrajectory` (TOPP): a path psi(s) timed by a piecewise-constant path
  acceleration sddot on each grid interval (the parameterisation toppra and the convex
  transcription compute). s(t) is piecewise quadratic and C1; psi(t) is C1 with a piecewise
  continuous ddpsi = psi'(s) sddot + psi''(s) sdot^2 (it jumps where sddot jumps, at grid
  points).
* :class:`PolyTrajectory` (ruckig, collocation): a piecewise polynomial in t per coordinate
  (``scipy.interpolate.PPoly``), e.g. ruckig's constant-jerk segments (cubic, C2) or a
  collocation's piecewise-constant ddpsi (quadratic, C1).

Outside [0, duration] the trajectory holds its end values (t is clipped).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.interpolate import PPoly

from .errors import InputError

_AXES = ("alpha", "beta", "gamma")


@dataclass(frozen=True)
class TrajectorySamples:
    """A trajectory sampled with a model. Every array has N rows.

    Attributes
    ----------
    t : ndarray, shape (N,)
        Time, s.
    psi, dpsi, ddpsi : ndarray, shape (N, 3)
        Platform ZYX Euler angles and their rates, rad, rad/s, rad/s^2.
    theta, dtheta, ddtheta : ndarray, shape (N, 3)
        Actuated joint angles and rates, rad, rad/s, rad/s^2.
    tau_ff : ndarray, shape (N, 3)
        Feed-forward joint torque from the inverse dynamics (friction included), N*m.
    """

    t: np.ndarray
    psi: np.ndarray
    dpsi: np.ndarray
    ddpsi: np.ndarray
    theta: np.ndarray
    dtheta: np.ndarray
    ddtheta: np.ndarray
    tau_ff: np.ndarray

    def columns(self) -> dict[str, np.ndarray]:
        """Flat named columns (t, psi_alpha, ..., tau_ff3) for CSV export (units: :func:`column_unit`)."""
        cols = {"t": self.t}
        for name in ("psi", "dpsi", "ddpsi"):
            for j, a in enumerate(_AXES):
                cols[f"{name}_{a}"] = getattr(self, name)[:, j]
        for name in ("theta", "dtheta", "ddtheta", "tau_ff"):
            for j in range(3):
                cols[f"{name}{j + 1}"] = getattr(self, name)[:, j]
        return cols


#: a duration within this many periods of a grid time ends on the grid (see :func:`grid_times`)
GRID_SNAP = 1e-6


def grid_times(duration: float, rate: float) -> np.ndarray:
    """t_k = k / rate for every k with k / rate < ``duration``, then ``duration`` (see
    :meth:`Trajectory.time_grid`), shape (N,), s.

    When ``duration * rate`` is within :data:`GRID_SNAP` of a whole number K >= 1, the times are
    k / rate for k = 0..K (the end on the grid). Each grid time is ``k / rate`` computed in
    double precision: the double nearest the quotient, bit for bit.
    """
    x = float(duration) * float(rate)
    whole = round(x)
    if whole >= 1 and abs(x - whole) <= GRID_SNAP:
        return np.arange(whole + 1, dtype=float) / float(rate)
    return np.append(np.arange(int(np.floor(x)) + 1, dtype=float) / float(rate), float(duration))


#: the unit of each quantity of :class:`TrajectorySamples` (one definition, for every file's header)
UNITS = {"t": "s", "psi": "rad", "dpsi": "rad/s", "ddpsi": "rad/s^2", "theta": "rad", "dtheta": "rad/s",
         "ddtheta": "rad/s^2", "tau_ff": "N*m"}


def column_unit(name: str) -> str:
    """The unit of a column of :meth:`TrajectorySamples.columns` ("psi_alpha" -> "rad", "tau_ff2" -> "N*m")."""
    base = name.split("_")[0] if name.split("_")[0] in ("psi", "dpsi", "ddpsi") else name.rstrip("0123456789")
    if base not in UNITS:
        raise InputError(f"column {name!r}: no unit known (quantities: {', '.join(UNITS)})")
    return UNITS[base]


def with_units(columns: dict) -> dict:
    """``columns`` renamed "name (unit)" (the CSV header: "t (s)", "theta1 (rad)", "tau_ff1 (N*m)")."""
    return {f"{k} ({column_unit(k)})": v for k, v in columns.items()}


class Trajectory:
    """Common interface of timed trajectories (see the module docstring)."""

    kind = "trajectory"
    duration: float

    def sample(self, t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """psi, dpsi, ddpsi at times ``t`` (shape (N,)), each shape (N, 3), rad, rad/s, rad/s^2."""
        raise NotImplementedError

    def time_grid(self, rate: float = 1000.0) -> np.ndarray:
        """Sample times on the rate's grid, t_k = k / rate (each the double nearest k / rate), then
        the end, shape (N,), s.

        Every k with k / rate < T (the duration) gives a sample, and the last sample is at T
        itself: the one sample off the grid, T - floor(T rate) / rate after the one before it
        (a fixed-rate drive sends it at the next tick, ceil(T rate) / rate, and holds it). When T is
        on the grid to within 1e-6 of a period (T rate within 1e-6 of a whole number K) the last
        sample is K / rate instead, so no segment is shorter than 1e-6 / rate.

        Raises
        ------
        InputError
            ``rate`` not a finite number > 0, or more than :data:`~shoulder_ctrl.config.MAX_SAMPLES`
            samples (refused before anything is allocated).
        """
        from .config import MAX_SAMPLES
        if not (rate > 0 and np.isfinite(rate)):
            raise InputError(f"rate = {rate}: must be a finite number > 0 Hz")
        if not self.duration * rate <= MAX_SAMPLES:
            raise InputError(f"rate = {rate:g} Hz over {self.duration:g} s is {self.duration * rate:.3g} samples: "
                             f"must be at most {MAX_SAMPLES:.3g} (lower the rate)")
        return grid_times(self.duration, rate)

    def evaluate(self, model, t=None, *, rate: float = 1000.0) -> TrajectorySamples:
        """Sample the trajectory and the model along it.

        Parameters
        ----------
        model : ShoulderModel
        t : array_like, shape (N,), optional
            Times, s (default: :meth:`time_grid` at ``rate``).
        rate : float
            Sampling rate when ``t`` is not given, Hz.
        """
        t = self.time_grid(rate) if t is None else np.atleast_1d(np.asarray(t, float))
        psi, dpsi, ddpsi = self.sample(t)
        npm = model.np
        theta = np.atleast_2d(npm.ik(psi))
        dtheta = np.atleast_2d(npm.joint_rates(psi, dpsi))
        ddtheta = np.atleast_2d(npm.joint_accelerations(psi, dpsi, ddpsi))
        tau = np.atleast_2d(npm.inverse_dynamics(psi, dpsi, ddpsi))
        return TrajectorySamples(t, psi, dpsi, ddpsi, theta, dtheta, ddtheta, tau)

    def to_dict(self) -> dict:
        """A JSON-able description that :func:`trajectory_from_dict` turns back into the trajectory."""
        raise NotImplementedError


class PathTrajectory(Trajectory):
    """A path timed by piecewise-constant sddot on grid intervals (exact evaluation).

    Parameters
    ----------
    path : shoulder_ctrl.paths.Path
    s : ndarray, shape (K + 1,)
        Grid of path positions, strictly increasing, s[0] = 0, s[-1] = 1.
    sdot : ndarray, shape (K + 1,)
        Path velocity at the grid points, 1/s (>= 0, no two consecutive zeros).

    Notes
    -----
    On interval i, sddot_i = (sdot_{i+1}^2 - sdot_i^2) / (2 (s_{i+1} - s_i)) and the interval
    lasts 2 (s_{i+1} - s_i) / (sdot_i + sdot_{i+1}); s(t) = s_i + sdot_i tau + sddot_i tau^2 / 2.
    """

    kind = "path"

    def __init__(self, path, s, sdot):
        s = np.asarray(s, float)
        sd = np.asarray(sdot, float)
        if s.ndim != 1 or len(s) < 2 or sd.shape != s.shape:
            raise InputError(f"PathTrajectory: s has shape {s.shape}, sdot {sd.shape}: must be equal (K+1,) with K >= 1")
        ds = np.diff(s)
        if np.any(ds <= 0):
            raise InputError("PathTrajectory: s must be strictly increasing")
        if np.any(sd < 0) or not np.all(np.isfinite(sd)):
            raise InputError("PathTrajectory: sdot must be finite and >= 0")
        den = sd[:-1] + sd[1:]
        if np.any(den <= 0):
            i = int(np.argmin(den))
            raise InputError(f"PathTrajectory: sdot is zero at both ends of interval {i} (s = {s[i]:.4g}): "
                             "the path would stop there for ever")
        self.path = path
        self.s = s
        self.sdot = sd
        self.sddot = (sd[1:] ** 2 - sd[:-1] ** 2) / (2 * ds)
        self.t_knots = np.concatenate([[0.0], np.cumsum(2 * ds / den)])
        self.duration = float(self.t_knots[-1])

    def path_state(self, t):
        """s, sdot, sddot at times ``t`` (each shape (N,))."""
        t = np.clip(np.atleast_1d(np.asarray(t, float)), 0.0, self.duration)
        i = np.clip(np.searchsorted(self.t_knots, t, side="right") - 1, 0, len(self.sddot) - 1)
        tau = t - self.t_knots[i]
        u = self.sddot[i]
        s = np.clip(self.s[i] + self.sdot[i] * tau + 0.5 * u * tau**2, self.s[i], self.s[i + 1])
        sd = np.maximum(self.sdot[i] + u * tau, 0.0)
        return s, sd, u

    def sample(self, t):
        s, sd, u = self.path_state(t)
        psi, p1, p2 = self.path.evaluate(s)
        dpsi = p1 * sd[:, None]
        ddpsi = p1 * u[:, None] + p2 * (sd**2)[:, None]
        return psi, dpsi, ddpsi

    def to_dict(self) -> dict:
        return {"kind": "path", "duration_s": self.duration, "path_kind": self.path.kind,
                "s": self.s, "sdot": self.sdot, "sddot": self.sddot, "t_knots": self.t_knots}


class PolyTrajectory(Trajectory):
    """psi(t) as a piecewise polynomial per coordinate (exact derivatives).

    Parameters
    ----------
    ppoly : scipy.interpolate.PPoly
        Breakpoints from 0 to the duration, values of shape (3,) (psi, rad).
    kind : str
        Who made it ("ruckig", "collocation").
    """

    def __init__(self, ppoly: PPoly, kind: str = "poly"):
        if ppoly.c.ndim != 3 or ppoly.c.shape[2] != 3:
            raise InputError(f"PolyTrajectory: coefficients of shape {ppoly.c.shape}: must be (order, K, 3)")
        self.kind = kind
        self.ppoly = ppoly
        self._d1 = ppoly.derivative(1)
        self._d2 = ppoly.derivative(2)
        self.t0 = float(ppoly.x[0])
        self.duration = float(ppoly.x[-1] - ppoly.x[0])

    def sample(self, t):
        t = np.clip(np.atleast_1d(np.asarray(t, float)), 0.0, self.duration) + self.t0
        return self.ppoly(t), self._d1(t), self._d2(t)

    def to_dict(self) -> dict:
        return {"kind": self.kind, "duration_s": self.duration, "breaks": self.ppoly.x,
                "coefficients": self.ppoly.c}


def trajectory_from_dict(data: dict, path=None) -> Trajectory:
    """Rebuild a trajectory written by :meth:`Trajectory.to_dict` (a path one needs its ``path``)."""
    if data.get("kind") == "path":
        if path is None:
            raise InputError("trajectory_from_dict: a path trajectory needs its path")
        return PathTrajectory(path, np.asarray(data["s"], float), np.asarray(data["sdot"], float))
    return PolyTrajectory(PPoly(np.asarray(data["coefficients"], float), np.asarray(data["breaks"], float)),
                          data.get("kind", "poly"))


# ------------------------------------------------------------------------------ reference motions
@dataclass(frozen=True)
class HoldReference:
    """A reference at rest at one posture: ``psi`` (3,) rad for ``duration`` s."""

    psi: tuple
    duration: float
    kind: str = "hold"

    def sample(self, t):
        t = np.atleast_1d(np.asarray(t, float))
        psi = np.broadcast_to(np.asarray(self.psi, float), (len(t), 3)).copy()
        return psi, np.zeros_like(psi), np.zeros_like(psi)


@dataclass(frozen=True)
class QuinticMove:
    """A rest-to-rest minimum-jerk move psi(t) = start + (goal - start) p(t / duration),
    p(x) = 10 x^3 - 15 x^4 + 6 x^5, held at the goal afterwards. Angles rad, times s."""

    start: tuple
    goal: tuple
    duration: float
    kind: str = "quintic"

    def sample(self, t):
        t = np.atleast_1d(np.asarray(t, float))
        T = self.duration
        x = np.clip(t / T, 0.0, 1.0)[:, None]
        d = np.asarray(self.goal, float) - np.asarray(self.start, float)
        p = 10 * x**3 - 15 * x**4 + 6 * x**5
        dp = (30 * x**2 - 60 * x**3 + 30 * x**4) / T
        ddp = (60 * x - 180 * x**2 + 120 * x**3) / T**2
        return np.asarray(self.start, float) + d * p, d * dp, d * ddp


def quintic_move(model, start, goal, max_torque, *, headroom: float = 0.7) -> QuinticMove:
    """The shortest quintic move (to 1 ms) whose feed-forward torque stays within
    ``headroom * max_torque`` on every joint (bisection on the duration)."""
    def peak(T):
        mv = QuinticMove(tuple(start), tuple(goal), T)
        t = np.linspace(0, T, 400)
        tau = model.np.inverse_dynamics(*mv.sample(t))
        return float(np.max(np.abs(tau) / np.asarray(max_torque, float)))
    hi = 0.2
    while peak(hi) > headroom:
        hi *= 2
        if hi > 100:
            raise InputError(f"no quintic move from {list(start)} to {list(goal)} stays within {headroom:g} of the "
                             "torque limits (static gravity torque too large?)")
    lo = hi / 2 if hi > 0.2 else 0.01
    while hi - lo > 1e-3:
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if peak(mid) <= headroom else (mid, hi)
    return QuinticMove(tuple(start), tuple(goal), hi)
