"""Identification data simulated by the package's closed-loop simulator (the tests' and the example's truth).

A "true" shoulder differs from the nominal one (:func:`true_parameters`: every body's density scaled,
friction added); the nominal model's PD + feed-forward law tracks an excitation on the true plant
(:func:`shoulder_ctrl.simulation.simulate`, exact state at the control rate); the recorded joint angles
are quantised like an encoder (rounded to whole counts of 2 pi / counts_per_rev) and the torques get
Gaussian noise. The torque column at t_k is the mean of the torques the drive delivered over the two
ticks around t_k (the zero-order hold's value is constant over [t_k, t_k + dt): their mean is its
continuous-time equivalent at t_k, as a current loop's filtered current would read).
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError
from ..parametric import N_GEOMETRY

#: per body (3 frame links, 3 connecting links, platform): the tests' density factors (+-30 %)
DENSITY_FACTORS = (1.3, 0.7, 1.2, 0.75, 1.25, 0.8, 1.3)


def true_parameters(model, density_factors=DENSITY_FACTORS, viscous=(0.004, 0.003, 0.005),
                    coulomb=(0.006, 0.004, 0.005)) -> np.ndarray:
    """p (N_PARAMETERS,) of ``model`` with body k's 10 parameters x density_factors[k] and the friction given.

    Parameters
    ----------
    density_factors : sequence of 7 float
        Frame links 1-3, connecting links 1-3, platform (the payload's, if any, as the platform's).
    viscous, coulomb : sequence of 3 float
        N*m*s/rad and N*m at the joints (added to the nominal).
    """
    f = np.asarray(density_factors, float)
    if f.shape != (7,) or np.any(~(f > 0)):
        raise InputError(f"density_factors = {f.tolist()}: must be 7 numbers > 0")
    p = np.array(model.parameters, float)
    q = p[N_GEOMETRY:]
    for k in range(8):
        q[10 * k:10 * k + 10] *= f[min(k, 6)]
    q[83:86] += np.asarray(viscous, float)
    q[86:89] += np.asarray(coulomb, float)
    return p


def simulate_measurements(nominal, truth, trajectory, *, rate: float = 1000.0, counts_per_rev: float = 16384,
                          torque_noise: float = 0.002, seed: int = 0, bandwidth: float = 30.0) -> dict:
    """Columns t, theta1..3, tau1..3 (the data file's layout) of a simulated run.

    Parameters
    ----------
    nominal : ShoulderModel
        The controller's model.
    truth : ShoulderModel
        The simulated plant (e.g. ``nominal.with_parameters(true_parameters(nominal))``).
    trajectory : object with ``duration`` and ``sample(t)``
    rate : float
        Control and recording rate, Hz.
    counts_per_rev : float
        Encoder counts per joint revolution (0: no quantisation).
    torque_noise : float
        Standard deviation of the torque noise, N*m.
    bandwidth : float
        The PD loop's bandwidth, rad/s (:func:`shoulder_ctrl.controllers.default_gains`).

    Raises
    ------
    InputError
        The simulation failed (its message).
    """
    from ..controllers import PDFeedforward, default_gains
    from ..simulation import simulate
    from ..simulation.settings import SimulationSettings
    kp, kd = default_gains(nominal, "pd_feedforward", bandwidth)
    ctrl = PDFeedforward(nominal, kp, kd)
    res = simulate(nominal, ctrl, trajectory, SimulationSettings(control_rate=rate), plant_model=truth)
    if not res.success:
        raise InputError(f"the simulated identification run failed: {res.message}")
    rng = np.random.default_rng(seed)
    theta = np.asarray(res.theta, float)
    if counts_per_rev > 0:
        q = 2 * np.pi / counts_per_rev
        theta = np.round(theta / q) * q
    tau = np.asarray(res.tau, float)
    tau = 0.5 * (np.vstack([tau[:1], tau[:-1]]) + tau)
    tau = tau + torque_noise * rng.standard_normal(tau.shape)
    cols = {"t": res.t}
    for j in range(3):
        cols[f"theta{j + 1}"] = theta[:, j]
    for j in range(3):
        cols[f"tau{j + 1}"] = tau[:, j]
    return cols


def measurements_of(columns: dict, path: str = "<simulated>"):
    """The :class:`~shoulder_ctrl.identification.data.Measurements` of :func:`simulate_measurements`' columns."""
    from .data import Measurements
    theta = np.column_stack([columns[f"theta{j}"] for j in (1, 2, 3)])
    tau = np.column_stack([columns[f"tau{j}"] for j in (1, 2, 3)])
    return Measurements(path, np.asarray(columns["t"], float), theta, tau)
