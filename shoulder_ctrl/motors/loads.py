"""Duty cycles and the load each actuated joint sees along them.

A :class:`DutyCycle` is one period of a repeated motion (samples with time weights, then a
dwell at rest), from the problem's ``[motion]``, a time-optimal plan of its ``[path]`` or a
CSV file (:func:`duty_cycle`). :func:`joint_loads` evaluates the model of the mechanism without
rotor inertia once, batched, along a cycle: joint torque ``tau_L`` (inverse dynamics, with the
problem's joint friction), rate ``dtheta`` and acceleration ``ddtheta``, each of shape (N, 3),
and the largest joint-space inertia over the cycle.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InfeasibleError, InputError


@dataclass(frozen=True)
class DutyCycle:
    """One period of a repeated motion: samples with time weights, then a dwell at rest.

    Attributes
    ----------
    name : str
        How it was given (``"motion"``, ``"plan:topp"``, a CSV file name).
    t : ndarray, shape (N,)
        Sample times, s (the dwell sample is at ``duration``).
    weight : ndarray, shape (N,)
        Length of time each sample stands for, s (trapezoid rule on the motion; the dwell
        sample carries the dwell); they sum to :attr:`period`.
    psi, dpsi, ddpsi : ndarray, shape (N, 3)
        rad, rad/s, rad/s^2.
    duration : float
        The moving part, s.
    dwell : float
        Time at rest at the final posture before the cycle repeats, s.
    """

    name: str
    t: np.ndarray
    weight: np.ndarray
    psi: np.ndarray
    dpsi: np.ndarray
    ddpsi: np.ndarray
    duration: float
    dwell: float = 0.0
    notes: tuple = ()

    @property
    def period(self) -> float:
        return self.duration + self.dwell

    @property
    def start(self) -> np.ndarray:
        """Start time of each sample's interval, s, shape (N,) (the intervals tile the period)."""
        return np.concatenate([[0.0], np.cumsum(self.weight)[:-1]])


#: most samples a duty cycle may have: the checks hold arrays of (chunk_size x samples x 3) floats
MAX_CYCLE_SAMPLES = 100_000


def check_cycle_size(duration: float, dt: float, what: str) -> int:
    """The number of sample intervals of a cycle, refused up front when it is too many.

    Parameters
    ----------
    duration, dt : float
        Length of the moving part and the largest sample spacing, s.
    what : str
        Names the cycle in the message (a file, ``cycle 'motion'``).

    Returns
    -------
    int
        ``ceil(duration / dt)`` (at least 2).

    Raises
    ------
    InputError
        ``dt`` not a finite number > 0, or more than :data:`MAX_CYCLE_SAMPLES` samples (the message
        names ``what``, the duration, ``--dt`` and the limit).
    """
    if not (dt > 0 and math.isfinite(dt)):
        raise InputError(f"--dt = {dt:g} s: must be a finite number > 0")
    n = duration / dt
    if not n <= MAX_CYCLE_SAMPLES:
        raise InputError(f"{what}: {duration:g} s at --dt = {dt:g} s is {n:.3g} samples, over the limit of "
                         f"{MAX_CYCLE_SAMPLES:,}: give a larger --dt (or [selection] dt) or a shorter cycle")
    return max(int(math.ceil(n - 1e-9)), 2)


def cycle_from_motion(motion, name: str, *, dt: float = 1e-3, dwell: float = 0.0) -> DutyCycle:
    """Sample anything with ``.duration`` and ``.sample(t) -> (psi, dpsi, ddpsi)`` as a duty cycle.

    Parameters
    ----------
    motion : Motion or Trajectory
    name : str
    dt : float
        Largest sample spacing, s (the grid has ceil(duration / dt) intervals).
    dwell : float
        Rest at the final posture, s (>= 0).
    """
    if not dwell >= 0:
        raise InputError(f"dwell = {dwell:g} s: must be >= 0")
    duration = float(motion.duration)
    if not duration > 0:
        raise InputError(f"cycle {name!r}: duration = {duration:g} s: must be > 0")
    n = check_cycle_size(duration, dt, f"cycle {name!r}")
    t = np.linspace(0.0, duration, n + 1)
    psi, dpsi, ddpsi = (np.asarray(a, float).reshape(-1, 3) for a in motion.sample(t))
    h = duration / n
    w = np.full(n + 1, h)
    w[0] = w[-1] = h / 2
    notes = []
    if dwell > 0:
        moving = float(np.abs(dpsi[-1]).max())
        if moving > 1e-6:
            notes.append(f"cycle {name!r} ends moving (|dpsi| = {moving:.3g} rad/s); the dwell assumes an "
                         "instant stop whose torque is not part of the load")
        t = np.append(t, duration)
        w = np.append(w, dwell)
        psi = np.vstack([psi, psi[-1]])
        dpsi = np.vstack([dpsi, np.zeros(3)])
        ddpsi = np.vstack([ddpsi, np.zeros(3)])
    for label, arr in (("psi", psi), ("dpsi", dpsi), ("ddpsi", ddpsi)):
        if not np.all(np.isfinite(arr)):
            raise InputError(f"cycle {name!r}: {label} has non-finite samples")
    return DutyCycle(name, t, w, psi, dpsi, ddpsi, duration, float(dwell), tuple(notes))


def read_cycle_csv(path: str | Path, *, dt: float = 1e-3, dwell: float = 0.0, where: str | None = None) -> DutyCycle:
    """A duty cycle from a CSV file with columns t, alpha, beta, gamma (rad, s).

    The samples are joined by a C2 cubic spline (natural ends), as a problem file's table motion.

    Parameters
    ----------
    path : str or Path
    dt, dwell : float
        s.
    where : str, optional
        How messages name the file: the key that named it (``p.toml: selection.cycles[0] = 'a.csv'``);
        default ``--cycle PATH`` (the command line's option).

    Raises
    ------
    InputError
        One line naming the file, the line and the rule; the file's content is never quoted.
    """
    from ..config import read_csv_table
    from ..errors import ProblemFileError
    from ..motion import Motion
    path = Path(path)
    where = where or f"--cycle {path}"
    if not path.is_file():
        raise InputError(f"{where}: file not found")
    need = ["t", "alpha", "beta", "gamma"]
    try:
        _, table = read_csv_table(path, need, where=where)
    except ProblemFileError as exc:
        raise InputError(str(exc)) from None
    if len(table) < 4:
        raise InputError(f"{where}: {len(table)} samples: a cycle needs at least 4")
    if np.any(np.diff(table[:, 0]) <= 0):
        k = int(np.argmax(np.diff(table[:, 0]) <= 0))
        raise InputError(f"{where}: line {k + 3}: column t must be strictly increasing")
    table[:, 0] -= table[0, 0]
    check_cycle_size(float(table[-1, 0]), dt, where)      # before any spline or grid is built
    motion = Motion("table", float(table[-1, 0]), (), table)
    return cycle_from_motion(motion, path.name, dt=dt, dwell=dwell)


def _timing_module():
    try:
        from .. import timing
    except ImportError as exc:
        raise InputError(f"cycle 'plan:...': the timing module is not available ({exc})") from None
    return timing


def duty_cycle(problem, spec: str, *, dt: float = 1e-3, dwell: float = 0.0) -> DutyCycle:
    """Resolve a cycle specification into a :class:`DutyCycle`.

    Parameters
    ----------
    problem : Problem
    spec : str
        ``"motion"`` (the problem's ``[motion]``), ``"plan:METHOD"`` (the time-optimal
        trajectory ``timing.plan(problem, method=METHOD)``, e.g. ``"plan:topp"``) or the path of
        a CSV file with columns t, alpha, beta, gamma.
    dt, dwell : float
        Sample spacing and rest time at the end of each cycle, s.

    Raises
    ------
    InputError
        Unknown specification, a problem without a motion, a missing file.
    InfeasibleError, SolverError
        When the planner fails.
    """
    spec = spec.strip()
    if spec == "motion":
        if problem.motion is None:
            raise InputError(f"--cycle motion: the problem {problem.path} has no [motion] table")
        return cycle_from_motion(problem.motion, "motion", dt=dt, dwell=dwell)
    if spec.startswith("plan:") or spec == "plan":
        method = spec.partition(":")[2] if ":" in spec else "topp"
        timing = _timing_module()
        if method not in timing.METHODS:        # before any planning; "plan:" is not a silent topp
            raise InputError(f"--cycle {spec!r}: the method must be one of {', '.join(timing.METHODS)}")
        result = timing.plan(problem, method=method)
        if not getattr(result, "success", False):
            raise InfeasibleError(f"--cycle {spec}: the planner failed: {getattr(result, 'message', '')}")
        return cycle_from_motion(result.trajectory, spec, dt=dt, dwell=dwell)
    if spec.lower().endswith(".csv"):
        return read_cycle_csv(spec, dt=dt, dwell=dwell)
    raise InputError(f"--cycle {spec!r}: must be 'motion', 'plan:METHOD' (e.g. plan:topp) or a .csv file")


@dataclass(frozen=True)
class JointLoad:
    """The load each actuated joint sees along one duty cycle (no rotor inertia in it).

    Attributes
    ----------
    cycle : DutyCycle
    tau : ndarray, shape (N, 3)
        Joint torque from the inverse dynamics (with the problem's joint friction), N*m.
    dtheta, ddtheta : ndarray, shape (N, 3)
        Joint rates and accelerations, rad/s, rad/s^2.
    inertia : ndarray, shape (3,)
        Largest diagonal entry of the joint-space inertia M_theta over the cycle, kg*m^2.
    """

    cycle: DutyCycle
    tau: np.ndarray
    dtheta: np.ndarray
    ddtheta: np.ndarray
    inertia: np.ndarray

    @property
    def weight(self) -> np.ndarray:
        return self.cycle.weight

    def summary(self) -> dict:
        w = self.weight
        return {"cycle": self.cycle.name, "period_s": self.cycle.period,
                "peak_torque_Nm": np.abs(self.tau).max(axis=0),
                "rms_torque_Nm": np.sqrt((w[:, None] * self.tau**2).sum(0) / w.sum()),
                "max_speed_rad_s": np.abs(self.dtheta).max(axis=0),
                "max_acceleration_rad_s2": np.abs(self.ddtheta).max(axis=0),
                "max_joint_inertia_kgm2": self.inertia}


def load_model(problem):
    """The problem's model with the rotor inertia removed (each candidate brings its own)."""
    act = problem.mechanism.actuators
    if np.any(np.asarray(act.rotor_inertia) != 0):
        from ..model import build_model
        bare = dataclasses.replace(act, rotor_inertia=np.zeros(3), gear_ratio=np.ones(3))
        return build_model(problem.mechanism.with_actuators(bare))
    return problem.model


def joint_loads(problem, cycle: DutyCycle, model=None) -> JointLoad:
    """Evaluate the model once, batched, along the duty cycle.

    Parameters
    ----------
    problem : Problem
    cycle : DutyCycle
    model : ShoulderModel, optional
        Default :func:`load_model` (the problem's model without rotor inertia).
    """
    model = model or load_model(problem)
    model.check_posture(cycle.psi[:: max(1, len(cycle.psi) // 200)])
    tau = model.np.inverse_dynamics(cycle.psi, cycle.dpsi, cycle.ddpsi)
    dtheta = model.np.joint_rates(cycle.psi, cycle.dpsi)
    ddtheta = model.np.joint_accelerations(cycle.psi, cycle.dpsi, cycle.ddpsi)
    M_theta = model.np.joint_inertia(cycle.psi)
    inertia = np.einsum("kii->ki", M_theta).max(axis=0)
    out = [np.asarray(a, float).reshape(-1, 3) for a in (tau, dtheta, ddtheta)]
    for label, arr in zip(("tau", "dtheta", "ddtheta"), out):
        if not np.all(np.isfinite(arr)):
            raise InputError(f"cycle {cycle.name!r}: the model gives non-finite {label} (a singular posture?)")
    return JointLoad(cycle, *out, inertia)
