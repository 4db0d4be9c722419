"""The paper's analysis (Zhang, Jin & Li 2015, Figs 4-6) of a problem's motion.

``analyze(problem)`` samples the motion on a time grid and evaluates the actuated angles,
rates and torques, the task-space inertia D (= the model's mass matrix M) and the joint-space
inertia M_theta = K^-T D K^-1 seen by the motors.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import InputError
from .problem import Problem

#: values the paper reports (Fig. 4 text, Fig. 5 text, Fig. 6 text)
PAPER = {
    "max_abs_joint_rate": [5.371, 3.628, 4.689],      # rad/s
    "max_abs_torque": [0.4723, 0.2281, 0.3558],       # N*m
    "D11": [0.0036, 0.0043], "D22": [0.0055, 0.0066], "D33": [0.0036, 0.0043],  # kg*m^2 [min, max]
    "D12": [None, 0.0012], "D23": [None, 0.0012], "D13": [None, 0.0029],
}
#: the time grid that reproduces the paper's Fig. 4 maxima (t = 0:0.05:5 s)
PAPER_GRID = {"dt": 0.05, "duration": 5.0}

_PAIRS = [(0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2)]


@dataclass(frozen=True)
class AnalysisResult:
    """Time series of the analysis; arrays have N samples along the first axis.

    Attributes
    ----------
    t : (N,) s
    psi, dpsi, ddpsi : (N, 3) rad, rad/s, rad/s^2
    theta, dtheta, tau : (N, 3) rad, rad/s, N*m
    D, M_theta : (N, 3, 3) kg*m^2
    dt : float, s
    """

    t: np.ndarray
    psi: np.ndarray
    dpsi: np.ndarray
    ddpsi: np.ndarray
    theta: np.ndarray
    dtheta: np.ndarray
    tau: np.ndarray
    D: np.ndarray
    M_theta: np.ndarray
    dt: float

    def inertia_range(self, which: str = "D") -> dict[str, list[float]]:
        """{"D11": [min, max], ...} over the grid (off-diagonal terms signed)."""
        A = self.D if which == "D" else self.M_theta
        return {f"{which}{i + 1}{j + 1}": [float(A[:, i, j].min()), float(A[:, i, j].max())] for i, j in _PAIRS}

    def summary(self) -> dict:
        """Maxima of rates and torques, RMS torques and inertia ranges (JSON-able)."""
        return {
            "dt": self.dt,
            "duration": float(self.t[-1] - self.t[0]),
            "n_samples": int(len(self.t)),
            "max_abs_joint_rate": np.abs(self.dtheta).max(axis=0).tolist(),
            "max_abs_torque": np.abs(self.tau).max(axis=0).tolist(),
            "rms_torque": np.sqrt(np.mean(self.tau**2, axis=0)).tolist(),
            "inertia_range": self.inertia_range("D"),
            "joint_inertia_range": self.inertia_range("M_theta"),
        }


#: the most samples of an analysis grid (duration / dt): 1e6 took 85 s and 1.9 GB (issue 19); this
#: keeps a run within seconds and a few hundred MB (the paper's 5 s at 1 ms is 5000)
MAX_ANALYSIS_SAMPLES = 200_000


def analyze(problem: Problem, dt: float = 1e-3, duration: float | None = None) -> AnalysisResult:
    """Evaluate the problem's motion on the grid t = 0, dt, ..., duration.

    Parameters
    ----------
    problem : Problem
        Must have a ``[motion]``.
    dt : float
        Time step, s (> 0).
    duration : float, optional
        Defaults to the motion's duration, s.

    Raises
    ------
    InputError
        If the problem has no motion, dt/duration are not finite and positive, dt > duration,
        or the grid has more than 5e6 samples.
    SingularPostureError
        If the motion passes near a singularity.
    """
    if problem.motion is None:
        raise InputError(f"{problem.path}: [motion]: the problem has no motion to analyse")
    duration = problem.motion.duration if duration is None else duration
    if not dt > 0:
        raise InputError(f"--dt = {dt:g} s: must be > 0")
    if not duration > 0:
        raise InputError(f"--duration = {duration:g} s: must be > 0")
    if not (math.isfinite(dt) and math.isfinite(duration)):
        raise InputError(f"--dt = {dt:g} s, --duration = {duration:g} s: must be finite")
    if dt > duration:
        raise InputError(f"--dt = {dt:g} s: must be at most --duration = {duration:g} s (a grid of two samples)")
    if not duration / dt <= MAX_ANALYSIS_SAMPLES:
        raise InputError(f"--duration = {duration:g} s at --dt = {dt:g} s is {duration / dt:.3g} samples: at most "
                         f"{MAX_ANALYSIS_SAMPLES:.3g} (a larger --dt or a shorter --duration; each sample keeps "
                         "two 3x3 inertia matrices, written out and drawn)")
    t = np.arange(0.0, duration + 1e-9 * dt, dt)
    psi, dpsi, ddpsi = problem.motion.sample(t)
    m = problem.model
    m.check_posture(psi)
    return AnalysisResult(
        t=t, psi=psi, dpsi=dpsi, ddpsi=ddpsi,
        theta=np.unwrap(m.np.ik(psi), axis=0),
        dtheta=m.np.joint_rates(psi, dpsi),
        tau=m.np.inverse_dynamics(psi, dpsi, ddpsi),
        D=m.np.mass_matrix(psi),
        M_theta=m.np.joint_inertia(psi),
        dt=dt,
    )


def paper_comparison(result: AnalysisResult, paper_grid: AnalysisResult | None = None) -> list[list]:
    """Rows (quantity, ours, ours on the paper's grid, paper, ours / paper) for the report."""
    s = result.summary()
    sp = paper_grid.summary() if paper_grid is not None else None
    rows = []
    for key, unit in (("max_abs_joint_rate", "rad/s"), ("max_abs_torque", "N*m")):
        for j in range(3):
            ours = s[key][j]
            grid = sp[key][j] if sp else float("nan")
            paper = PAPER[key][j]
            rows.append([f"{key}[{j + 1}] ({unit})", ours, grid, paper, ours / paper])
    rng = s["inertia_range"]
    rng_p = sp["inertia_range"] if sp else None
    nan = float("nan")
    for name in ("D11", "D22", "D33", "D12", "D13", "D23"):
        lo, hi = PAPER[name]
        if lo is not None:   # diagonal terms: the paper gives min and max
            rows.append([f"min {name} (kg*m^2)", rng[name][0], rng_p[name][0] if sp else nan, lo, rng[name][0] / lo])
            rows.append([f"max {name} (kg*m^2)", rng[name][1], rng_p[name][1] if sp else nan, hi, rng[name][1] / hi])
        else:                # off-diagonal terms: the paper gives the largest magnitude
            mx = max(abs(v) for v in rng[name])
            mxp = max(abs(v) for v in rng_p[name]) if sp else nan
            rows.append([f"max abs {name} (kg*m^2)", mx, mxp, hi, mx / hi])
    return rows


def columns(result: AnalysisResult) -> dict[str, np.ndarray]:
    """The time series of ``result`` as flat named columns, each shape (N,).

    t (s), psi/dpsi/ddpsi per axis (rad, rad/s, rad/s^2), theta/dtheta/tau per joint
    (rad, rad/s, N*m), and the upper triangles of D and M_theta (kg*m^2).
    """
    cols = {"t": result.t}
    for name in ("psi", "dpsi", "ddpsi"):
        for j, a in enumerate(("alpha", "beta", "gamma")):
            cols[f"{name}_{a}"] = getattr(result, name)[:, j]
    for name in ("theta", "dtheta", "tau"):
        for j in range(3):
            cols[f"{name}{j + 1}"] = getattr(result, name)[:, j]
    for i, j in _PAIRS:
        cols[f"D{i + 1}{j + 1}"] = result.D[:, i, j]
    for i, j in _PAIRS:
        cols[f"Mtheta{i + 1}{j + 1}"] = result.M_theta[:, i, j]
    return cols


def paper_grid_analysis(problem: Problem) -> AnalysisResult | None:
    """The analysis on the paper's own time grid (t = 0:0.05:5 s) for the paper's problems, else None.

    The paper reports grid samples, so its Fig. 4 maxima are compared with this, not the fine grid.
    """
    if not problem.name.startswith("zhang2015"):
        return None
    return analyze(problem, PAPER_GRID["dt"], PAPER_GRID["duration"])
