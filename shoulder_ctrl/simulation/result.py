"""The immutable result of one closed-loop run, :class:`SimulationResult`."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .angles import _wrap, geodesic_angle
from .metrics import metrics


@dataclass(frozen=True)
class SimulationResult:
    """One closed-loop run. Time series have one row per control tick (at its start), N rows.

    Attributes
    ----------
    success : bool
        The run completed with a finite, non-singular state and no solver failure.
    message : str
    t : (N,) s
    psi, dpsi : (N, 3)
        True platform state, rad and rad/s.
    psi_est, dpsi_est : (N, 3)
        What the controller saw.
    psi_ref, dpsi_ref, ddpsi_ref : (N, 3)
    theta, theta_ref : (N, 3)
        True and reference joint angles, rad.
    tau_cmd : (N, 3)
        The controller's command, N*m.
    tau : (N, 3)
        The torque delivered from the tick's start: the saturated command held over the tick
        (no lag), or the torque loop's state at the tick's start (with lag), N*m.
    tau_max : (3,)
        The plant's torque limits, N*m.
    final_psi, final_dpsi : (3,)
        State at t = N dt.
    dt : float
    controller : dict
    settings : dict
    method : str
    wall_time : float
        Seconds spent in the loop (not counting set-up and compilation).
    setup_time : float
    qp : dict or None
        OSQP statistics (:class:`~shoulder_ctrl.controllers.QPStats`).
    energy : (N,) or None
        Plant's kinetic + potential energy at each tick, J.
    motor : (N, 6) or None
        With backlash (:mod:`~shoulder_ctrl.simulation.backlash`): the motor side at each tick, its
        angle theta_m (rad) and rate omega_m (rad/s) referred to the joint; the gap's deflection is
        wrap(theta_m - theta). None for a rigid drive. ``energy`` is then the link's and the rotors'
        at the joint rates (the model's), not the two-inertia system's.
    """

    success: bool
    message: str
    t: np.ndarray
    psi: np.ndarray
    dpsi: np.ndarray
    psi_est: np.ndarray
    dpsi_est: np.ndarray
    psi_ref: np.ndarray
    dpsi_ref: np.ndarray
    ddpsi_ref: np.ndarray
    theta: np.ndarray
    theta_ref: np.ndarray
    tau_cmd: np.ndarray
    tau: np.ndarray
    tau_max: np.ndarray
    final_psi: np.ndarray
    final_dpsi: np.ndarray
    dt: float
    controller: dict
    settings: dict
    method: str
    wall_time: float
    setup_time: float = 0.0
    qp: dict | None = None
    energy: np.ndarray | None = None
    name: str = "simulation"
    motor: np.ndarray | None = None

    @property
    def error_deg(self) -> np.ndarray:
        """Geodesic orientation error between reference and platform, (N,) degrees."""
        return np.degrees(geodesic_angle(self.psi_ref, self.psi))

    @property
    def joint_error(self) -> np.ndarray:
        """theta_ref - theta wrapped to (-pi, pi], (N, 3) rad."""
        return _wrap(self.theta_ref - self.theta)

    def metrics(self) -> dict:
        """Tracking, torque and energy figures (see :func:`metrics`)."""
        return metrics(self)

    def summary(self) -> dict:
        """JSON-able summary: metrics plus success, message, controller, settings, timing."""
        s = {"name": self.name, "success": bool(self.success), "message": self.message}
        s.update(self.metrics())
        s.update({"controller": self.controller, "settings": self.settings, "method": self.method,
                  "wall_time_s": self.wall_time, "setup_time_s": self.setup_time,
                  "real_time_factor": (len(self.t) * self.dt / self.wall_time) if self.wall_time > 0 else None})
        if self.qp is not None:
            s["qp"] = self.qp
        return s
