"""The immutable results of timing: :class:`TimingResult` (a planned trajectory) and
:class:`CheckResult` (its fine re-check against the limits)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..trajectory import Trajectory
from .limits import Limits


@dataclass(frozen=True)
class CheckResult:
    """The fine re-check of a trajectory against the limits.

    Attributes
    ----------
    max_violation : float
        max(0, max over samples and joints of |value| / limit - 1) (0.001 = 0.1 %).
    ratios : dict
        For "torque", "speed", "acceleration" (and "torque_rate", "jerk" where limited): max |value| /
        limit per joint (0 where a limit is infinite); with a speed-torque envelope also
        "envelope" (see :func:`envelope_ratio`; 0 on joints without).
    worst : dict
        Where the largest ratio occurs: kind, joint (1-based), t.
    n_samples : int
    max_abs_torque, max_abs_joint_rate, max_abs_joint_acceleration : ndarray, shape (3,)
    max_abs_torque_rate, max_abs_jerk : ndarray, shape (3,)
        max |dtau/dt| (N*m/s) and |dddtheta| (rad/s^3) by finite differences on the fine grid.
    """

    max_violation: float
    ratios: dict
    worst: dict
    n_samples: int
    max_abs_torque: np.ndarray
    max_abs_joint_rate: np.ndarray
    max_abs_joint_acceleration: np.ndarray
    max_abs_torque_rate: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    max_abs_jerk: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))


@dataclass(frozen=True)
class TimingResult:
    """Result of :func:`plan`.

    Attributes
    ----------
    success : bool
        True only if the solver succeeded *and* the fine re-check holds.
    message : str
    method : str
    duration_s : float
        Duration of the returned trajectory, s.
    trajectory : Trajectory or None
    max_limit_violation : float
        Relative violation found by the fine re-check (see :class:`CheckResult`).
    max_abs_torque, max_abs_joint_rate : ndarray, shape (3,)
        From the fine re-check, N*m and rad/s.
    limits : Limits
        The nominal limits.
    solve_time_s : float
        Wall time of the planning (all passes and checks), s.
    nominal_duration_s : float
        Duration before re-timing (the first solve at the nominal limits), s.
    retime_cost_s : float
        duration_s - nominal_duration_s.
    retime_iterations : int
    details : dict
        Method-specific figures (grid size, solver statistics, ...).
    interpolation : dict
        The worst use of each limit when a drive interpolates the samples exported at the check
        rate (:func:`~shoulder_ctrl.timing.check.interpolation_check`: linear effort, quintic);
        empty without a trajectory.
    """

    success: bool
    message: str
    method: str
    duration_s: float
    trajectory: Trajectory | None
    max_limit_violation: float
    max_abs_torque: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    max_abs_joint_rate: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    limits: Limits | None = None
    solve_time_s: float = float("nan")
    nominal_duration_s: float = float("nan")
    retime_cost_s: float = 0.0
    retime_iterations: int = 0
    details: dict = field(default_factory=dict)
    interpolation: dict = field(default_factory=dict)

    def summary(self) -> dict:
        """JSON-able summary: method, duration_s, max_abs_torque [3], max_abs_joint_rate [3], ..."""
        out = {
            "method": self.method,
            "success": bool(self.success),
            "message": self.message,
            "duration_s": float(self.duration_s),
            "max_abs_torque": [float(v) for v in self.max_abs_torque],
            "max_abs_joint_rate": [float(v) for v in self.max_abs_joint_rate],
            "max_limit_violation": float(self.max_limit_violation),
            "nominal_duration_s": float(self.nominal_duration_s),
            "retime_cost_s": float(self.retime_cost_s),
            "retime_iterations": int(self.retime_iterations),
            "solve_time_s": float(self.solve_time_s),
        }
        if self.limits is not None:
            out["limits"] = {k: [float(x) for x in v] for k, v in self.limits.as_dict().items()}
        out["details"] = self.details
        if self.interpolation:
            out["interpolation"] = self.interpolation
        return out

