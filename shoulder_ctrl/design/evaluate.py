"""Evaluation of design populations: the task and the cone as samples, every design's measures in one
batch through the parametric model (no code generation per design), and the plain per-design
recomputation the batch is checked against.

Per design (rows of X, the free variables), over the samples of the required workspace (the cone grid
of :func:`~shoulder_ctrl.workspace.geometry.cone_grid` and the home posture) and of the task:

* **reach margin**: the least :func:`~shoulder_ctrl.workspace.geometry.cone_margin` of any limb, rad;
* **singularity**: the least of the model's serial measures and its parallel measure (the inverse
  condition number of A), raw (no normalisation to home: a design's home is no reference);
* **dexterity** 1/kappa of the omega -> dtheta map (the workspace's definition), its least value, its
  value at home and the GCI over the cone (Haar weights);
* **link angle**: the least angle between links of different limbs (great-circle arcs);
* **task dynamics**: with the task as psi(sigma), sigma in [0, 1] (the path at the quintic
  smoothstep s = 10 sigma^3 - 15 sigma^4 + 6 sigma^5, or the motion at sigma = t / duration), run
  in time T, the joint torque is tau = b u^2 + c + f_v k u + f_c tanh(k u / eps) with u = 1 / T
  (b, c, k of the parametric ``path_coefficients`` at (psi, dpsi/dsigma, d2psi/dsigma2), the friction
  of the actuators). Peak and RMS torque at T = duration; the drive ratio
  max(|tau| / (headroom max_torque), |dtheta| / max_speed, |ddtheta| / max_acceleration) at T =
  duration; ``scaled_time``, the least T of this uniform scaling: the largest u = 1/T for which every
  slower scaling keeps |b u^2 + f_v k u + c| <= headroom max_torque - |f_c| (the Coulomb term bounded by
  its magnitude), |k| u <= max_speed and |j| u^2 <= max_acceleration (closed-form roots per sample);
* **drive mass and cost** (when the context has a catalogue's :class:`~.quick_drives.DriveTable`): the
  lightest catalogue configuration per joint covering the task's peak and RMS torque (with the drive's
  reflected inertia) and peak speed at T = duration (:func:`~.quick_drives.quick_sizing`), NaN without;
* **cycle time**: the time-optimal timing of the task's geometric path (the [path], or the motion's
  psi(t / duration)) from rest to rest under the same limits, by :func:`~.topp.min_time` on a grid of
  ``grid_points`` intervals, batched over the designs.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass

import numpy as np

from ..workspace.geometry import (arc_distance, chart, cone_grid, cone_margin, euler_rate_inverse_product,
                                  inverse_condition, tilt_torsion_rotation, zyx_angles)
from .family import Family, middle_axes   # or a free_family.FreeFamily (the same interface)

#: per-design metrics of :func:`evaluate_block`, with their units
METRICS = {"moving_mass": "kg", "cycle_time": "s", "scaled_time": "s", "peak_torque": "N*m", "rms_torque": "N*m",
           "min_dexterity": "1",
           "gci": "1", "home_dexterity": "1", "min_reach_margin": "rad", "min_singularity": "1",
           "min_link_angle": "rad", "drive_ratio": "1", "drive_mass": "kg", "drive_cost": "cost",
           "drive_catalog_ratio": "1"}
#: a process's evaluations one at a time (the numpy adapters' buffers are shared)
_LOCK = threading.Lock()


def smoothstep(sigma) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """s, ds/dsigma, d2s/dsigma2 of the quintic 10 sigma^3 - 15 sigma^4 + 6 sigma^5 (rest to rest)."""
    x = np.asarray(sigma, float)
    return (x ** 3 * (10 - 15 * x + 6 * x * x), 30 * x * x * (1 - x) ** 2, 60 * x * (1 - x) * (1 - 2 * x))


@dataclass(frozen=True)
class Samples:
    """The orientations a design is judged on.

    Attributes
    ----------
    cone_psi : ndarray (Mc, 3)
        ZYX angles of the cone grid's cells, rad; ``cone_weights`` (Mc,) their Haar measure.
    task_sigma : ndarray (Mt,)
        Task abscissa in [0, 1]; ``task_psi``, ``task_d1``, ``task_d2`` (Mt, 3): psi (rad) and its
        first and second derivatives in sigma (rad, rad).
    duration : float
        s.
    """

    cone_psi: np.ndarray
    cone_weights: np.ndarray
    task_sigma: np.ndarray
    task_psi: np.ndarray
    task_d1: np.ndarray
    task_d2: np.ndarray
    duration: float
    #: the time-optimal timing's grid: s (Mg,) uniform on [0, 1], the task's geometric path psi(s) and its
    #: first and second derivatives in s (Mg, 3)
    grid_s: np.ndarray = None
    grid_psi: np.ndarray = None
    grid_d1: np.ndarray = None
    grid_d2: np.ndarray = None

    @property
    def psi(self) -> np.ndarray:
        """Every kinematic sample: home, the cone's cells, the task's samples, (1 + Mc + Mt, 3)."""
        return np.vstack([np.zeros((1, 3)), self.cone_psi, self.task_psi])


def task_samples(problem, task: str, duration: float, n: int, *, geometric: bool = False):
    """(sigma, psi, dpsi/dsigma, d2psi/dsigma2) of the problem's path or motion at n samples (``geometric``:
    the path without the quintic time scaling, sigma = s)."""
    sigma = np.linspace(0.0, 1.0, n)
    if task == "path" and geometric:
        from ..paths import problem_path
        psi, p1, p2 = (np.asarray(a, float) for a in problem_path(problem).evaluate(sigma))
        return sigma, psi, p1, p2
    if task == "path":
        from ..paths import problem_path
        s, s1, s2 = smoothstep(sigma)
        psi, p1, p2 = (np.asarray(a, float) for a in problem_path(problem).evaluate(s))
        return sigma, psi, p1 * s1[:, None], p2 * (s1 ** 2)[:, None] + p1 * s2[:, None]
    D = problem.motion.duration
    psi, dpsi, ddpsi = (np.asarray(a, float) for a in problem.motion.sample(sigma * D))
    return sigma, psi, dpsi * D, ddpsi * D * D


def samples(problem, settings, *, fine: int = 1) -> Samples:
    """The study's :class:`Samples` (``fine`` > 1: ``fine`` x the cone's resolution and 4 ``fine`` - 3 x
    the task's samples, for the re-check)."""
    grid = cone_grid(settings.max_tilt, settings.torsion, settings.resolution * fine)
    T, D, S = np.meshgrid(grid.tilt, grid.direction, grid.torsion, indexing="ij")
    R = tilt_torsion_rotation(T.ravel(), D.ravel(), S.ravel(), settings.torsion_axis)
    n = settings.task_samples if fine == 1 else (settings.task_samples - 1) * (4 * fine - 3) + 1
    sigma, psi, d1, d2 = task_samples(problem, settings.task, settings.duration, n)
    gs, gpsi, g1, g2 = task_samples(problem, settings.task, settings.duration, settings.grid_points * fine + 1,
                                    geometric=True)
    return Samples(zyx_angles(R), grid.weights.ravel(), sigma, psi, d1, d2, settings.duration, gs, gpsi, g1, g2)


@dataclass(frozen=True)
class Context:
    """Everything a worker needs to evaluate designs (picklable): the family, the samples, the limits."""

    family: Family
    samples: Samples
    headroom: float
    #: compute the link clearance (the study does when a min_link_angle is asked for)
    links: bool = True
    #: the catalogue's configurations for the drive mass and cost (:func:`~.quick_drives.drive_table`; None: NaN)
    drives: object = None

    @property
    def limits(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(max_torque, max_speed, max_acceleration (inf if none)), each (3,)."""
        act = self.family.template.actuators
        acc = np.full(3, np.inf) if act.max_acceleration is None else np.asarray(act.max_acceleration, float)
        return np.asarray(act.max_torque, float), np.asarray(act.max_speed, float), acc


#: the parametric Functions a design evaluation uses (compiled once per process, shared by every design)
NEEDED = ("ik", "velocity_map", "singularity", "path_coefficients")
_READY: dict = {}


def _parametric():
    """The process's parametric model, its :data:`NEEDED` Functions compiled (at the first call only)."""
    pm = _READY.get("pm")
    if pm is None:
        from ..parametric import parametric_model
        pm = parametric_model()
        pm.compile(list(NEEDED))
        _READY["pm"] = pm
    return pm


def kinematics(family: Family, X, psi, pm=None, *, links: bool = True) -> dict:
    """Batched kinematic measures of designs X (N, n_free) at orientations psi (M, 3): each (N, M)
    (margin and serial (N, M, 3)); see the module docstring. ``links`` False: no link clearance (NaN)."""
    pm = pm or _parametric()
    X = np.atleast_2d(np.asarray(X, float))
    N, M = len(X), len(psi)
    P = family.parameters(X)
    a1, a2 = family.link_angles(X)                                 # (N, limb)
    U, V0 = family.axes(X)                                         # (N, limb, 3)
    R, E = chart(psi)                                               # (M, 3, 3)
    V = np.einsum("mij,nlj->nmli", R, V0)                           # (N, M, limb, 3)
    Ucf = np.moveaxis(U, -1, 0)[:, :, None, :]                      # (3, N, 1, limb)
    margin = cone_margin(Ucf, np.moveaxis(V, -1, 0), a1[:, None, :], a2[:, None, :])   # (N, M, limb)
    rows_psi = np.tile(psi, (N, 1))
    rows_p = np.repeat(P, M, axis=0)
    serial, A, _ = pm.np.call("singularity", rows_psi, rows_p)
    K = np.asarray(pm.np.call("velocity_map", rows_psi, rows_p)).reshape(-1, 3, 3)
    theta = np.asarray(pm.np.call("ik", rows_psi, rows_p)).reshape(N, M, 3)
    J = euler_rate_inverse_product(K, np.tile(E, (N, 1, 1)))
    dex = inverse_condition(J).reshape(N, M)
    parallel = inverse_condition(np.asarray(A).reshape(-1, 3, 3)).reshape(N, M)
    serial = np.asarray(serial).reshape(N, M, 3)
    # link clearance: W_i = rotation of W_i0 about U_i by theta_i
    W0 = middle_axes(U, V0, np.broadcast_to(family.working_mode, (N, 3)), a1, a2)   # (N, limb, 3)
    c, s = np.cos(theta)[..., None], np.sin(theta)[..., None]
    Ub, W0b = U[:, None], W0[:, None]
    W = W0b * c + np.cross(Ub, W0b) * s + np.sum(Ub * W0b, -1, keepdims=True) * Ub * (1 - c)   # (N, M, limb, 3)
    link = np.full((N, M), np.nan)
    if links:
        def cf(a, i):                                                # limb i's vectors, component-first (3, N, M)
            return np.ascontiguousarray(np.moveaxis(np.broadcast_to(a, W.shape)[..., i, :], -1, 0))
        arcs = [[(cf(Ub, i), cf(W, i)), (cf(W, i), cf(V, i))] for i in range(3)]
        link[:] = np.inf
        for i in range(3):
            for j in range(i + 1, 3):
                for a in arcs[i]:
                    for b in arcs[j]:
                        link = np.minimum(link, arc_distance(a[0], a[1], b[0], b[1]))
    reach = margin.min(axis=2)
    unreachable = ~(reach > 0)
    for arr in (dex, parallel, link):
        arr[unreachable] = np.nan
    serial[unreachable] = np.nan
    return {"margin": margin, "reach": reach, "dexterity": dex, "serial": serial, "parallel": parallel, "link": link}


def torques(family: Family, X, smp: Samples, limits, headroom: float, pm=None) -> dict:
    """Batched task dynamics of designs X (N, n_free) (module docstring): peak and RMS torque (N*m), drive
    ratio, the uniformly scaled quintic's least duration ``scaled_time`` and the time-optimal
    ``cycle_time`` (s, :func:`~.topp.min_time` on the grid), each (N,); tau (N, Mt, 3) at the duration."""
    from .topp import min_time
    pm = pm or _parametric()
    X = np.atleast_2d(np.asarray(X, float))
    N, M = len(X), len(smp.task_psi)
    G = 0 if smp.grid_psi is None else len(smp.grid_psi)
    P = family.parameters(X)
    rows = [np.vstack([a, b]) if G else a for a, b in ((smp.task_psi, smp.grid_psi), (smp.task_d1, smp.grid_d1),
                                                        (smp.task_d2, smp.grid_d2))]
    out = np.asarray(pm.np.call("path_coefficients", *(np.tile(r, (N, 1)) for r in rows),
                                np.repeat(P, M + G, axis=0))).reshape(N, M + G, 15)
    act = family.template.actuators
    fv, fc = np.asarray(act.viscous_friction, float), np.asarray(act.coulomb_friction, float)
    tmax, vmax, amax = limits
    res = scaled_task(out[:, :M], smp.duration, (tmax, vmax, amax), headroom, fv, fc, act.coulomb_smoothing)
    if G:
        co = {k: out[:, M:, 3 * i:3 * i + 3] for i, k in enumerate("abckj")}
        T, _ = min_time(co, smp.grid_s, headroom * tmax, vmax, amax, fv, fc)
        res["cycle_time"] = T
    else:
        res["cycle_time"] = np.full(N, np.nan)
    return res


def scaled_task(abckj, duration, limits, headroom, fv, fc, eps) -> dict:
    """tau, peak and RMS torque, drive ratio at ``duration`` and ``scaled_time`` (the least duration of the
    uniform scaling) from the task's coefficients ``abckj`` (N, Mt, 15) (module docstring)."""
    b, c, k, jj = abckj[..., 3:6], abckj[..., 6:9], abckj[..., 9:12], abckj[..., 12:15]
    tmax, vmax, amax = limits
    u = 1.0 / duration
    tau = b * u * u + c + fv * k * u + fc * np.tanh(k * u / eps)
    L = headroom * tmax
    ratio = np.maximum.reduce([np.abs(tau) / L, np.abs(k) * u / vmax, np.abs(jj) * u * u / amax])
    peak = np.abs(tau).max(axis=(1, 2))
    rms = np.sqrt(np.mean(tau * tau, axis=1)).max(axis=1)
    # the largest u with |b u^2 + f_v k u + c| <= L - |f_c| on [0, u], speed and acceleration
    Le = L - np.abs(fc)
    beta = fv * k
    umax = np.where(np.abs(c) < Le, np.inf, 0.0)
    for r in (Le - c, -(Le + c)):
        umax = np.minimum(umax, _first_root(b, beta, r))
    with np.errstate(divide="ignore"):
        umax = np.minimum(umax, vmax / np.abs(k))
        umax = np.minimum(umax, np.sqrt(amax / np.abs(jj)))
    umax = np.where(np.isnan(umax), 0.0, umax)
    with np.errstate(divide="ignore"):
        scaled = 1.0 / umax.min(axis=(1, 2))
    bad = ~np.isfinite(tau).all(axis=(1, 2))
    for arr in (peak, rms, scaled):
        arr[bad] = np.inf
    return {"tau": tau, "dtheta": k * u, "ddtheta": jj * u * u, "peak_torque": peak, "rms_torque": rms,
            "drive_ratio": np.where(bad, np.inf, ratio.max(axis=(1, 2))), "scaled_time": scaled}


def _first_root(a, b, r) -> np.ndarray:
    """Least u > 0 with a u^2 + b u = r (inf if none), elementwise (r != 0)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        d = b * b + 4 * a * r
        sq = np.sqrt(np.where(d >= 0, d, np.nan))
        q = -0.5 * (b + np.where(b >= 0, sq, -sq))             # roots q / a and -r / q (stable)
        r1 = np.where(a != 0, q / a, np.nan)
        r2 = np.where(q != 0, -r / q, np.nan)
        lin = np.where(b != 0, r / b, np.nan)                  # a = 0: the linear root
        r1 = np.where(a == 0, lin, r1)
        r2 = np.where(a == 0, np.nan, r2)
        out = np.full(np.shape(d), np.inf)
        for root in (r1, r2):
            out = np.where((root > 0) & (root < out), root, out)
    return out


def evaluate_block(ctx: Context, X) -> dict:
    """Every metric of :data:`METRICS` for designs X (N, n_free), each (N,): one batch through the
    parametric model. The same numbers whichever process runs it."""
    with _LOCK:
        pm = _parametric()
        smp = ctx.samples
        X = np.atleast_2d(np.asarray(X, float))
        kin = kinematics(ctx.family, X, smp.psi, pm, links=ctx.links)
        dyn = torques(ctx.family, X, smp, ctx.limits, ctx.headroom, pm)
        drv = _drives(ctx, dyn["tau"], dyn["dtheta"], dyn["ddtheta"], ctx.family.parameters(X))
    mc = len(smp.cone_psi)
    cone = slice(1, 1 + mc)
    dex = kin["dexterity"]
    w = smp.cone_weights
    ok = np.isfinite(dex[:, cone])
    with np.errstate(invalid="ignore", divide="ignore"):
        gci = np.where(ok, dex[:, cone] * w, 0.0).sum(axis=1) / np.where(ok, w, 0.0).sum(axis=1)
    nan_min = lambda a: np.where(np.isfinite(a).any(axis=1), np.nanmin(np.where(np.isfinite(a), a, np.inf), axis=1), np.nan)   # noqa: E731
    sing = np.minimum(kin["serial"].min(axis=2), kin["parallel"])
    return drv | {"moving_mass": ctx.family.link_mass(X) + ctx.family.fixed_mass(), "cycle_time": dyn["cycle_time"],
            "scaled_time": dyn["scaled_time"],
            "peak_torque": dyn["peak_torque"], "rms_torque": dyn["rms_torque"], "min_dexterity": nan_min(dex),
            "gci": gci, "home_dexterity": dex[:, 0], "min_reach_margin": kin["reach"].min(axis=1),
            "min_singularity": nan_min(sing), "min_link_angle": nan_min(kin["link"]), "drive_ratio": dyn["drive_ratio"]}


def _reflected(act) -> np.ndarray:
    """The actuators' reflected rotor inertia N^2 J (3,), kg*m^2: the part of the model's torque the
    catalogue's drives replace with their own."""
    return np.asarray(act.rotor_inertia, float) * np.asarray(act.gear_ratio, float) ** 2


def _drives(ctx: Context, tau, dtheta, ddtheta, P) -> dict:
    """drive_mass, drive_cost, drive_catalog_ratio (n,) of the batch of parameters P (n, N_PARAMETERS)
    (NaN without a drive table)."""
    n = len(P)
    if ctx.drives is None:
        return {k: np.full(n, np.nan) for k in ("drive_mass", "drive_cost", "drive_catalog_ratio")}
    from .quick_drives import quick_sizing, task_weights
    smp = ctx.samples
    r0 = _reflected(ctx.family.template.actuators)
    pm = _parametric()
    pm.compile(["joint_inertia"])
    M = len(smp.task_psi)
    Mth = np.asarray(pm.np.call("joint_inertia", np.tile(smp.task_psi, (n, 1)), np.repeat(P, M, axis=0))).reshape(n, M, 3, 3)
    inertia = np.einsum("nmjj->nmj", Mth).max(axis=1) - r0
    q = quick_sizing(ctx.drives, tau - r0 * ddtheta, dtheta, ddtheta, task_weights(smp.task_sigma, smp.duration),
                     inertia)
    return {k: q[k] for k in ("drive_mass", "drive_cost", "drive_catalog_ratio")}


# ----------------------------------------------------------------------------- the plain path
def plain_metrics(ctx: Context, x, *, bisection: int = 44) -> dict:
    """The metrics of one design x (n_free,) the plain way: its :class:`Mechanism` (arc bodies), its
    own bound model, :func:`~shoulder_ctrl.workspace.evaluate_orientations` for the kinematics, the
    model's ``inverse_dynamics`` along the task, and the cycle time by bisection of that torque's check
    (no closed form). For tests and the re-check of reported designs."""
    return plain_metrics_of(ctx, ctx.family.mechanism(x), bisection=bisection)


def plain_metrics_of(ctx: Context, mech, *, bisection: int = 44) -> dict:
    """:func:`plain_metrics` of any :class:`Mechanism` (e.g. the problem's own design) on ``ctx``'s samples
    and limits; its moving mass is its links' and the family's platform and payload."""
    from ..parametric import bind, parameter_vector
    from ..workspace import evaluate_orientations
    from ..workspace.analysis import home_measures
    fam, smp = ctx.family, ctx.samples
    with _LOCK:
        model = bind(parameter_vector(mech), mech)
        home = home_measures(model)
        m = evaluate_orientations(model, smp.psi, home=home)
        D = smp.duration
        tmax, vmax, amax = ctx.limits

        # the task at T: the model's inverse dynamics at dpsi = d1 / T, ddpsi = d2 / T^2; the joint rates and
        # accelerations scale exactly as 1 / T and 1 / T^2 (kinematics), evaluated once
        dth1 = np.asarray(model.np.joint_rates(smp.task_psi, smp.task_d1))
        ddth1 = np.asarray(model.np.joint_accelerations(smp.task_psi, smp.task_d1, smp.task_d2))

        def torque(T):
            return np.asarray(model.np.inverse_dynamics(smp.task_psi, smp.task_d1 / T, smp.task_d2 / T ** 2))

        tau, dth, ddth = torque(D), dth1 / D, ddth1 / D ** 2
        # the time-optimal timing from the coefficients the model's inverse dynamics gives (not path_coefficients)
        gp, g1, g2 = smp.grid_psi, smp.grid_d1, smp.grid_d2
        z = np.zeros_like(gp)
        c0 = np.asarray(model.np.inverse_dynamics(gp, z, z))
        kk = np.asarray(model.np.joint_rates(gp, g1))
        act = mech.actuators
        fric = act.viscous_friction * kk + act.coulomb_friction * np.tanh(kk / act.coulomb_smoothing)
        co = {"a": np.asarray(model.np.inverse_dynamics(gp, z, g1)) - c0,
              "b": np.asarray(model.np.inverse_dynamics(gp, g1, g2)) - c0 - fric, "c": c0, "k": kk,
              "j": np.asarray(model.np.joint_accelerations(gp, g1, g2))}
        from .topp import min_time
        topp_T, _ = min_time({k: v[None] for k, v in co.items()}, smp.grid_s, ctx.headroom * tmax, vmax, amax,
                             np.asarray(act.viscous_friction, float), np.asarray(act.coulomb_friction, float))
        fc = np.abs(np.asarray(act.coulomb_friction, float))

        def ok(T):
            fr = act.coulomb_friction * np.tanh(dth1 / T / act.coulomb_smoothing)
            return bool(np.all(np.abs(torque(T) - fr) <= ctx.headroom * tmax - fc) and np.all(np.abs(dth1) / T <= vmax)
                        and np.all(np.abs(ddth1) / T ** 2 <= amax))
        lo, hi = 1e-3, 1e3                                      # infeasible, feasible (if at all)
        cycle = np.inf
        if np.isfinite(tau).all() and ok(hi):
            for _ in range(bisection):
                mid = np.sqrt(lo * hi)
                lo, hi = (lo, mid) if ok(mid) else (mid, hi)
            cycle = hi
    L = ctx.headroom * tmax
    ratio = max(float(np.max(np.abs(tau) / L)), float(np.max(np.abs(dth) / vmax)), float(np.max(np.abs(ddth) / amax)))
    mc = len(smp.cone_psi)
    dex = m.dexterity
    okc = np.isfinite(dex[1:1 + mc])
    w = smp.cone_weights[okc]
    mass = sum(b.mass for b in mech.frame_links + mech.connecting_links) + fam.fixed_mass()
    drv = {k: math.nan for k in ("drive_mass", "drive_cost", "drive_catalog_ratio")}
    if ctx.drives is not None:
        from .quick_drives import plain_sizing
        r0 = _reflected(mech.actuators)
        Mth = np.asarray(model.np.joint_inertia(smp.task_psi)).reshape(-1, 3, 3) - np.diag(r0)
        q = plain_sizing(ctx.drives, tau - r0 * ddth, dth, ddth, smp.task_sigma * D, Mth)
        drv = {k: q[k] for k in drv}
    return drv | {"moving_mass": mass, "cycle_time": float(topp_T[0]), "scaled_time": cycle,
            "peak_torque": float(np.max(np.abs(tau))),
            "rms_torque": float(np.sqrt(np.mean(tau * tau, axis=0)).max()), "min_dexterity": float(np.nanmin(dex)),
            "gci": float(np.sum(dex[1:1 + mc][okc] * w) / w.sum()) if w.size else np.nan,
            "home_dexterity": float(dex[0]), "min_reach_margin": float(m.reach_margin.min()),
            "min_singularity": float(np.nanmin(np.minimum(m.raw_serial.min(axis=1), m.raw_parallel))),
            "min_link_angle": float(np.nanmin(m.link_angle)), "drive_ratio": ratio}
