"""Quick drive sizing of design populations (issue 23, the objectives ``drive_mass`` and ``drive_cost``).

Per design and joint, the task's need at the study's ``duration`` (the evaluator's link torques tau,
joint rates and accelerations on the task samples, reused) against every catalogue configuration's
joint-side ratings, vectorised over designs x configurations:

* a configuration c is a motor with a gearhead (every ratio the catalogue gives) or without one, as the
  motor selection pairs them (:func:`shoulder_ctrl.motors.catalog.candidates`), its ratings those of
  its :class:`shoulder_ctrl.drives.Drive` (:func:`~shoulder_ctrl.drives.drive_from_catalog`, the
  package's one definition): ``joint_peak_torque`` = min(N eta motor peak, gear intermittent) and
  ``joint_continuous_torque`` = min(N eta motor nominal, gear continuous), taken term by term (below),
  ``joint_max_speed`` = min(motor max speed, gear max input speed) / N, ``reflected_inertia`` =
  N^2 (J_m + J_g);
* the motor's terms against the joint torque with the drive, tau_c = tau + N^2 (J_m + J_g) ddtheta (the
  model's reflected inertia on the diagonal, as the planner sees a drive through
  :func:`~shoulder_ctrl.drives.drives_actuators`), the gear's against the link torque tau (the rotor's
  inertia torque acts before the gear, as in the full sizing's checks); c covers joint j when
  max |tau_c| <= N eta motor peak, max |tau| <= gear intermittent, the RMS over the task (trapezoid
  weights in time, as the full sizing's duty cycle) of tau_c <= N eta motor nominal and of tau <= gear
  continuous, max |dtheta| <= joint max speed and, as the full sizing's inertia-ratio
  rule (:mod:`shoulder_ctrl.motors.checks`), the largest diagonal of the joint inertia over the task
  (without rotor inertia) <= ``max_inertia_ratio`` N^2 J_m (10 unless ``[selection]`` says otherwise);
* the joint's drive is the lightest covering configuration of known mass (ties: the one with the most
  room, the least of need / rating); ``drive_mass`` the three joints' masses, ``drive_cost`` their costs
  (when every usable row is priced in one currency; NaN else); ``drive_catalog_ratio`` the largest over
  the joints of the least over the configurations of max(need / rating): <= 1 exactly when every joint
  has a covering configuration (the study's constraint when a drive objective is asked).

What it leaves to the full sizing (:mod:`.drives`, every check of :mod:`shoulder_ctrl.motors.checks`
on the front): the motor-side split of the torque (rotor inertia before the gear, the efficiency in
both directions), the ratings at the winding temperature, the thermal model and the voltage line. Configurations the full sizing could not verify (no drive model: a missing peak torque,
speed limit, inertia or efficiency; no continuous torque) and those of unknown mass are not used.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class DriveTable:
    """The catalogue's usable configurations at the joint, shape (C,) each (SI).

    Attributes
    ----------
    motor_peak, motor_continuous : ndarray (C,)
        The motor's terms of ``Drive.joint_peak_torque`` and ``Drive.joint_continuous_torque``: N eta times
        the motor's peak and nominal torque, N*m.
    gear_peak, gear_continuous : ndarray (C,)
        The gear's terms (its intermittent and continuous output ratings, inf without a gearhead), N*m.
    max_speed : ndarray (C,)
        ``Drive.joint_max_speed``, rad/s.
    reflected_inertia : ndarray (C,)
        ``Drive.reflected_inertia`` N^2 (J_m + J_g), kg*m^2.
    rotor_reflected : ndarray (C,)
        N^2 J_m, kg*m^2 (the inertia-ratio rule's denominator).
    mass : ndarray (C,)
        Motor + gearhead, kg (known for every usable configuration).
    cost : ndarray (C,)
        Motor + gearhead cost (NaN where a row has none).
    drives : tuple of Drive
        The configurations' drive models (the plain path checks these).
    motor_ids, gear_ids : tuple of str
    priced : bool
        Every usable configuration has a cost, all in one currency (``currency``).
    catalog : str
        The catalogue's path.
    left_out : int
        Configurations of the catalogue not used (unknown mass, or no complete drive model).
    max_inertia_ratio : float
        The inertia-ratio rule's limit (inf: none).
    """

    motor_peak: np.ndarray
    motor_continuous: np.ndarray
    gear_peak: np.ndarray
    gear_continuous: np.ndarray
    max_speed: np.ndarray
    reflected_inertia: np.ndarray
    rotor_reflected: np.ndarray
    mass: np.ndarray
    cost: np.ndarray
    drives: tuple
    motor_ids: tuple
    gear_ids: tuple
    priced: bool
    currency: str
    catalog: str
    left_out: int
    max_inertia_ratio: float = 10.0

    def __len__(self) -> int:
        return len(self.mass)

    def label(self, c: int) -> str:
        """``motor + gearhead (N = ...)`` of configuration c."""
        return self.drives[c].label


def drive_table(catalog=None, *, direct_drive: bool = True, max_inertia_ratio: float = 10.0) -> DriveTable:
    """The usable configurations of ``catalog`` (default: the shipped one), see the module docstring.

    Parameters
    ----------
    catalog : Catalog, optional
    direct_drive : bool
        Also every motor without a gearhead (the sizing's ``direct_drive``).
    max_inertia_ratio : float
        The sizing's ``max_inertia_ratio`` (inf: no inertia-ratio rule).

    Raises
    ------
    InputError
        No configuration of the catalogue is usable.
    """
    from ..drives import drive_from_catalog
    from ..errors import InputError
    from ..motors.catalog import candidates, load_catalog
    catalog = catalog or load_catalog()
    cand = candidates(catalog, direct_drive=direct_drive)
    keep, drives, currencies = [], [], set()
    for c in range(len(cand)):
        if not np.isfinite(cand.mass[c]):
            continue
        try:
            d = drive_from_catalog(catalog, cand.motor_ids[c], cand.gear_ids[c])
        except InputError:
            continue
        if not math.isfinite(d.motor_continuous_torque):     # the full sizing's rms check could not run
            continue
        keep.append(c)
        drives.append(d)
        m = catalog.motors[cand.motor_index[c]]
        g = None if cand.gear_index[c] < 0 else catalog.gearheads[cand.gear_index[c]]
        currencies |= {r.cost_currency for r in (m, g) if r is not None and "cost" in r.values}
    if not keep:
        raise InputError(f"catalogue {catalog.path}: no motor and gearhead configuration of known mass with a "
                         "complete drive model: the drive objectives need one")
    idx = np.array(keep, int)
    cost = np.asarray(cand.cost, float)[idx]

    def arr(name):
        return np.array([float(getattr(d, name)) for d in drives])

    return DriveTable(np.array([d.ratio * d.efficiency * d.motor_peak_torque for d in drives]),
                      np.array([d.ratio * d.efficiency * d.motor_continuous_torque for d in drives]),
                      arr("gear_peak_torque"), arr("gear_continuous_torque"), arr("joint_max_speed"),
                      arr("reflected_inertia"), np.array([d.rotor_inertia * d.ratio ** 2 for d in drives]),
                      np.asarray(cand.mass, float)[idx], cost, tuple(drives),
                      tuple(cand.motor_ids[c] for c in idx), tuple(cand.gear_ids[c] for c in idx),
                      bool(np.isfinite(cost).all()) and len(currencies) <= 1, next(iter(currencies), ""),
                      str(catalog.path), len(cand) - len(idx), float(max_inertia_ratio))


def design_catalog(problem):
    """The catalogue and the sizing options of a design study: the problem's ``[selection]`` table
    (``catalog``, ``direct_drive``, ``max_inertia_ratio``; default the shipped catalogue), as the main job's
    motor selection reads them.

    Returns
    -------
    (Catalog, SizingOptions)
    """
    from ..motors.catalog import load_catalog
    from ..motors.study import study_settings
    st = study_settings(problem)
    return load_catalog(st.catalog), st.sizing


def unpriced(catalog=None, *, direct_drive: bool = True) -> str:
    """Why ``drive_cost`` cannot be computed with ``catalog`` ('' when it can): the rows without a cost."""
    from ..motors.catalog import load_catalog
    catalog = catalog or load_catalog()
    table = drive_table(catalog, direct_drive=direct_drive)
    if table.priced:
        return ""
    rows = [r for r in tuple(catalog.motors) + tuple(catalog.gearheads) if "cost" not in r.values]
    if rows:
        return (f"the catalogue {catalog.path} gives no cost for {len(rows)} of its "
                f"{len(catalog.motors) + len(catalog.gearheads)} motor and gearhead rows (e.g. {rows[0].id!r})")
    return f"the catalogue {catalog.path} prices its rows in more than one currency"


def task_weights(sigma, duration: float) -> np.ndarray:
    """Trapezoid time weights (Mt,) of the task samples at sigma (Mt,) in [0, 1] run in ``duration`` s;
    they sum to ``duration`` (the full sizing's duty cycle, :func:`.drives.task_cycle`, uses the same)."""
    sigma = np.asarray(sigma, float)
    h = np.diff(sigma) * float(duration)
    w = np.zeros(len(sigma))
    w[:-1] += h / 2
    w[1:] += h / 2
    return w


def quick_sizing(table: DriveTable, tau, dtheta, ddtheta, weights, inertia) -> dict:
    """The lightest covering configuration per design and joint, batched (module docstring).

    Parameters
    ----------
    table : DriveTable
    tau : array_like (N, Mt, 3)
        Link torques along the task (without any rotor inertia), N*m.
    dtheta, ddtheta : array_like (N, Mt, 3)
        Joint rates and accelerations, rad/s, rad/s^2.
    weights : array_like (Mt,)
        Time weights of the samples, s (:func:`task_weights`).
    inertia : array_like (N, 3)
        The largest diagonal entry of the joint inertia (without rotor inertia) over the task, kg*m^2.

    Returns
    -------
    dict
        ``drive_mass`` (N,) kg (inf where a joint has no covering configuration), ``drive_cost`` (N,)
        (NaN unless ``table.priced``; inf where infeasible), ``drive_catalog_ratio`` (N,), ``pick`` (N, 3)
        configuration indices (-1: none), ``joint_mass`` (N, 3) kg.
    """
    tau, dth, ddth = (np.asarray(a, float) for a in (tau, dtheta, ddtheta))
    w = np.asarray(weights, float)
    r = table.reflected_inertia
    N = len(tau)
    # peak |tau + r ddtheta| over the samples, (N, C, 3), one sample at a time into one (N, C, 3) buffer (half
    # the time of the (N, C, Mt, 3) temporary)
    peak = np.zeros((N, len(r), 3))
    buf = np.empty_like(peak)
    rc = r[None, :, None]
    for m in range(tau.shape[1]):
        np.multiply(rc, ddth[:, m, None, :], out=buf)
        buf += tau[:, m, None, :]
        np.maximum(peak, np.abs(buf, out=buf), out=peak)
    W = w.sum()
    Stt, Sta, Saa = (np.einsum("m,nmj,nmj->nj", w, a, b) / W for a, b in ((tau, tau), (tau, ddth), (ddth, ddth)))
    rms = np.sqrt(np.maximum(Stt[:, None] + 2 * r[None, :, None] * Sta[:, None] + (r * r)[None, :, None] * Saa[:, None],
                             0.0))
    speed = np.abs(dth).max(axis=1)                                                   # (N, 3)
    link_peak, link_rms = np.abs(tau).max(axis=1), np.sqrt(Stt)                       # (N, 3): what the gear carries
    col = lambda a: a[None, :, None]          # noqa: E731  (C,) -> (1, C, 1)
    with np.errstate(divide="ignore", invalid="ignore"):
        need = np.maximum.reduce([peak / col(table.motor_peak), rms / col(table.motor_continuous),
                                  link_peak[:, None, :] / col(table.gear_peak),
                                  link_rms[:, None, :] / col(table.gear_continuous),
                                  speed[:, None, :] / col(table.max_speed)])           # (N, C, 3)
        if math.isfinite(table.max_inertia_ratio):
            inertia = np.asarray(inertia, float)
            need = np.maximum(need, inertia[:, None, :] / (table.max_inertia_ratio * table.rotor_reflected[None, :, None]))
    need = np.where(np.isnan(need), np.inf, need)
    ok = need <= 1.0
    m = np.where(ok, table.mass[None, :, None], np.inf)
    least = m.min(axis=1)                                                             # (N, 3)
    pick = np.argmin(np.where(ok & (m == least[:, None]), need, np.inf), axis=1)
    found = np.isfinite(least)
    pick = np.where(found, pick, -1)
    mass = np.where(found.all(axis=1), least.sum(axis=1), np.inf)
    if table.priced:
        cost = np.where(found.all(axis=1), np.where(found, table.cost[np.maximum(pick, 0)], 0.0).sum(axis=1), np.inf)
    else:
        cost = np.full(N, np.nan)
    bad = ~np.isfinite(tau).all(axis=(1, 2)) | ~np.isfinite(ddth).all(axis=(1, 2)) | ~np.isfinite(dth).all(axis=(1, 2))
    ratio = need.min(axis=1).max(axis=1)
    mass[bad], ratio[bad] = np.inf, np.inf
    if table.priced:
        cost[bad] = np.inf
    return {"drive_mass": mass, "drive_cost": cost, "drive_catalog_ratio": ratio, "pick": pick,
            "joint_mass": least}


def plain_sizing(table: DriveTable, tau, dtheta, ddtheta, t, inertia) -> dict:
    """:func:`quick_sizing` of one design the plain way (for tests and the re-check): each configuration's
    :class:`~shoulder_ctrl.drives.Drive` in turn, its ratings read from the drive, the RMS by
    ``numpy.trapezoid`` over the sample times ``t`` (Mt,), s; tau, dtheta, ddtheta (Mt, 3); ``inertia``
    the joint inertia matrices along the task without rotor inertia (Mt, 3, 3), kg*m^2.

    Returns
    -------
    dict
        ``drive_mass``, ``drive_cost``, ``drive_catalog_ratio`` (floats) and ``picks`` (3 configuration
        indices, -1: none).
    """
    tau, dth, ddth, t = (np.asarray(a, float) for a in (tau, dtheta, ddtheta, t))
    load_inertia = np.asarray(inertia, float).diagonal(axis1=-2, axis2=-1).max(axis=0)   # (3,)
    D = t[-1] - t[0]
    if not (np.isfinite(tau).all() and np.isfinite(dth).all() and np.isfinite(ddth).all()):
        return {"drive_mass": math.inf, "drive_cost": math.inf if table.priced else math.nan,
                "drive_catalog_ratio": math.inf, "picks": [-1, -1, -1]}
    picks, ratio = [], 0.0
    for j in range(3):
        best, best_key, least = -1, (math.inf, math.inf), math.inf
        for c, d in enumerate(table.drives):
            tj = tau[:, j] + d.reflected_inertia * ddth[:, j]
            lj = tau[:, j]
            q = max(float(np.max(np.abs(tj))) / (d.ratio * d.efficiency * d.motor_peak_torque),
                    math.sqrt(float(np.trapezoid(tj * tj, t)) / D) / (d.ratio * d.efficiency * d.motor_continuous_torque),
                    float(np.max(np.abs(lj))) / d.gear_peak_torque,
                    math.sqrt(float(np.trapezoid(lj * lj, t)) / D) / d.gear_continuous_torque,
                    float(np.max(np.abs(dth[:, j]))) / d.joint_max_speed)
            if math.isfinite(table.max_inertia_ratio):
                q = max(q, float(load_inertia[j]) / (table.max_inertia_ratio * d.rotor_inertia * d.ratio ** 2))
            least = min(least, q)
            key = (float(table.mass[c]), q)
            if q <= 1.0 and key < best_key:
                best, best_key = c, key
        picks.append(best)
        ratio = max(ratio, least)
    ok = all(c >= 0 for c in picks)
    mass = sum(float(table.mass[c]) for c in picks) if ok else math.inf
    cost = (sum(float(table.cost[c]) for c in picks) if ok else math.inf) if table.priced else math.nan
    return {"drive_mass": mass, "drive_cost": cost, "drive_catalog_ratio": ratio, "picks": picks}
