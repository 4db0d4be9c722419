"""Figures of a run (tracking, torque, work, energy) and its time series as named columns.

Pure functions of a :class:`~shoulder_ctrl.simulation.result.SimulationResult`; writing the
columns to CSV is :func:`shoulder_ctrl.report.simulation.write_outputs`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from .angles import AXES, geodesic_angle

if TYPE_CHECKING:
    from .result import SimulationResult


def metrics(result: SimulationResult) -> dict:
    """Figures of a run.

    Returns
    -------
    dict
        ``rms_error_deg``, ``max_error_deg`` (geodesic orientation error), ``final_error_deg``,
        ``rms_error_second_half_deg``, ``joint_rms_error`` and ``joint_max_error`` (3, rad),
        ``peak_torque``, ``rms_torque`` (3, N*m, delivered), ``peak_command`` (3, N*m),
        ``saturated_fraction`` (3: fraction of ticks whose command exceeded the limit),
        ``positive_work_J`` (sum over joints of the positive mechanical work),
        ``net_work_J``, ``estimation_rms_error_deg``, ``duration``, ``ticks``.
    """
    r = result
    n = len(r.t)
    if n == 0:
        return {"rms_error_deg": None, "max_error_deg": None, "peak_torque": [None] * 3,
                "rms_torque": [None] * 3, "saturated_fraction": [None] * 3, "ticks": 0}
    err = r.error_deg
    je = np.abs(r.joint_error)
    dtheta = _joint_rates_from(r)
    power = r.tau * dtheta
    est = np.degrees(geodesic_angle(r.psi, r.psi_est))
    half = err[n // 2:]
    out = {
        "rms_error_deg": float(np.sqrt(np.mean(err**2))),
        "max_error_deg": float(err.max()),
        "final_error_deg": float(err[-1]),
        "rms_error_second_half_deg": float(np.sqrt(np.mean(half**2))),
        "joint_rms_error": np.sqrt(np.mean(je**2, axis=0)).tolist(),
        "joint_max_error": je.max(axis=0).tolist(),
        "peak_torque": np.abs(r.tau).max(axis=0).tolist(),
        "rms_torque": np.sqrt(np.mean(r.tau**2, axis=0)).tolist(),
        "peak_command": np.abs(r.tau_cmd).max(axis=0).tolist(),
        "tau_max": r.tau_max.tolist(),
        "saturated_fraction": np.mean(np.abs(r.tau_cmd) > r.tau_max, axis=0).tolist(),
        "positive_work_J": float(np.sum(np.clip(power, 0, None)) * r.dt),
        "net_work_J": float(np.sum(power) * r.dt),
        "estimation_rms_error_deg": float(np.sqrt(np.mean(est**2))),
        "duration": float(n * r.dt),
        "ticks": int(n),
    }
    if r.energy is not None and len(r.energy):
        out["energy_drift_J"] = float(r.energy[-1] - r.energy[0])
    return out


def _joint_rates_from(r: SimulationResult) -> np.ndarray:
    # true joint rates by differencing the (continuous) joint angles; the plant's K dpsi is
    # not stored, and the difference is accurate to O(dt^2) at the tick midpoints
    th = np.unwrap(r.theta, axis=0)
    d = np.gradient(th, r.dt, axis=0) if len(th) > 2 else np.zeros_like(th)
    return d


def time_series(result: SimulationResult) -> dict[str, np.ndarray]:
    """The CSV columns of a run: t, references, states, estimates, errors, torques."""
    r = result
    cols: dict[str, np.ndarray] = {"t": r.t}
    for name in ("psi_ref", "psi", "psi_est", "dpsi_ref", "dpsi", "dpsi_est"):
        arr = getattr(r, name)
        for j, a in enumerate(AXES):
            cols[f"{name}_{a}"] = arr[:, j]
    cols["error_deg"] = r.error_deg
    for name, arr in (("theta_ref", r.theta_ref), ("theta", r.theta), ("joint_error", r.joint_error),
                      ("tau_cmd", r.tau_cmd), ("tau", r.tau)):
        for j in range(3):
            cols[f"{name}{j + 1}"] = arr[:, j]
    if r.energy is not None:
        cols["energy"] = r.energy
    return cols
