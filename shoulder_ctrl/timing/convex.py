"""The time-optimal timing transcribed as a convex program in CasADi and solved by IPOPT:
:func:`convex_topp`, the independent check of :func:`~shoulder_ctrl.timing.topp` (Verscheure
et al. 2009: b = sdot^2, a = sddot; another grid, another discretisation, friction and the
speed-torque envelope imposed exactly)."""

from __future__ import annotations

import time

import casadi as ca
import numpy as np

from .. import interrupts
from ..errors import InfeasibleError
from ..paths import Path
from ..trajectory import PathTrajectory
from .check import check_trajectory, tightened_scale
from .feasibility import _check_rest_ends, _diagnose, fixed_path_inputs
from .limits import Limits
from .options import DEFAULTS
from .path_dynamics import _xbound, coefficients
from .result import TimingResult


def convex_topp(problem, path: Path | None = None, *, casadi_grid_points: int = DEFAULTS["casadi_grid_points"],
                limits: Limits | None = None, sd_start: float = 0.0, sd_end: float = 0.0,
                check_rate: float = DEFAULTS["check_rate"], tolerance: float = DEFAULTS["tolerance"],
                max_retime: int = DEFAULTS["max_retime"], ipopt_options: dict | None = None, **_ignored) -> TimingResult:
    """The time-optimal timing transcribed in CasADi (Verscheure et al. 2009) and solved by IPOPT.

    Variables b_i = sdot^2 at a uniform grid s_i (i = 0..N), b_0, b_N fixed by the boundary
    velocities; a = sddot constant on each interval, a_i = (b_{i+1} - b_i) / (2 ds). Torque
    (and acceleration) limits are imposed at the interval *midpoints* with b at the midpoint
    (b_i + b_{i+1}) / 2, friction exactly (viscous F_v k sqrt(b), Coulomb F_c tanh(k sqrt(b)/eps));
    speed limits at the grid points. Objective: T = sum 2 ds / (sqrt(b_i) + sqrt(b_{i+1})),
    convex in b. Grid, discretisation and friction handling all differ from :func:`topp`, so
    its optimum (``nominal_duration_s``) is an independent check of toppra's. Its trajectory may
    exceed the limits between grid points (the midpoint rule: 0.48 % in torque on the reference
    cycle); like :func:`topp` it is then re-timed: the fine re-check's violated limits are
    tightened by :func:`~.check.tightened_scale` and the program re-solved (at most
    ``max_retime`` times), so ``success`` means the returned trajectory passed the fine re-check.
    """
    t0 = time.perf_counter()
    model, path, act, limits = fixed_path_inputs(problem, path, limits)
    n = int(casadi_grid_points)
    s = np.linspace(0.0, 1.0, n + 1)
    mid = 0.5 * (s[1:] + s[:-1])
    cm = coefficients(model, path, mid)
    cg = coefficients(model, path, s)
    _check_rest_ends(cg, s, limits, sd_start, sd_end)
    opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.tol": 1e-10, "ipopt.max_iter": 3000,
            "ipopt.mu_strategy": "adaptive", "ipopt.sb": "yes"}
    opts.update(ipopt_options or {})
    scale = {"torque": np.ones(3), "speed": np.ones(3), "acceleration": np.ones(3), "envelope": np.ones(3)}
    nominal, history = None, []
    for it in range(int(max_retime) + 1):
        lim = limits.tightened(scale)
        status, stats, bsol, objective = _solve(cm, cg, s, lim, act, sd_start, sd_end, opts)
        details = {"grid_points": n + 1, "ipopt_status": status, "ipopt_iterations": stats.get("iter_count"),
                   "objective_s": objective, "solver": "CasADi + IPOPT, midpoint (Verscheure 2009)",
                   "history": history}
        if status == "Infeasible_Problem_Detected":   # IPOPT proved the constraints inconsistent
            err = _diagnose(cg, s, lim, None)
            raise InfeasibleError(f"IPOPT: {status}; {err}", joint=err.joint, s=err.s, psi=err.psi,
                                  needed=err.needed, limit=err.limit)
        if not stats.get("success", False):
            return TimingResult(False, f"IPOPT failed: {status}", "casadi", float("nan"), None, float("nan"),
                                limits=limits, solve_time_s=time.perf_counter() - t0, details=details)
        traj = PathTrajectory(path, s, np.sqrt(np.maximum(bsol, 0.0)))
        chk = check_trajectory(model, traj, limits, rate=check_rate)
        nominal = traj.duration if nominal is None else nominal
        history.append({"duration_s": traj.duration, "violation": chk.max_violation, "worst": chk.worst})
        if chk.max_violation <= tolerance:
            break
        for kind, ratio in chk.ratios.items():        # the rule of every planner (check.tightened_scale)
            if kind in scale:
                scale[kind] = tightened_scale(scale[kind], ratio, kind, tolerance)
    ok = chk.max_violation <= tolerance
    msg = (f"convex transcription: {traj.duration:.4f} s on {n + 1} grid points (IPOPT: {status}); "
           f"fine re-check max violation {100 * chk.max_violation:.3g} % (tolerance {100 * tolerance:.3g} %)")
    if it:
        msg += (f"; re-timed {it} time(s) (its optimum {nominal:.4f} s exceeds the limits between grid "
                f"points), cost {traj.duration - nominal:.4g} s ({100 * (traj.duration / nominal - 1):.3g} %)")
    if not ok:
        msg = (f"FAILED the fine re-check: {msg} after {it} re-timing pass(es) (max_retime = {max_retime}); "
               f"worst: {chk.worst}")
    return TimingResult(ok, msg, "casadi", traj.duration, traj, chk.max_violation, chk.max_abs_torque,
                        chk.max_abs_joint_rate, limits, time.perf_counter() - t0, nominal,
                        traj.duration - nominal, it, details)


def _solve(cm, cg, s, limits: Limits, act, sd_start, sd_end, opts):
    """One IPOPT solve of the transcription under ``limits``: (status, stats, b (N + 1,), objective s)."""
    n = len(s) - 1
    ds = 1.0 / n
    xb, _ = _xbound(cg, limits)
    bvar = ca.SX.sym("b", n - 1)
    b = ca.vertcat(sd_start**2, bvar, sd_end**2)
    bl, br = b[:-1], b[1:]
    u = (br - bl) / (2 * ds)
    bm = 0.5 * (bl + br)
    gs, lo, hi = [], [], []
    fv, fc = np.asarray(act.viscous_friction), np.asarray(act.coulomb_friction)
    for j in range(3):
        tau = ca.DM(cm["a"][:, j]) * u + ca.DM(cm["b"][:, j]) * bm + ca.DM(cm["c"][:, j])
        if act.has_friction:
            sdm = ca.sqrt(bm + 1e-12)
            tau = tau + fv[j] * ca.DM(cm["k"][:, j]) * sdm + fc[j] * ca.tanh(ca.DM(cm["k"][:, j]) * sdm / act.coulomb_smoothing)
        gs.append(tau)
        lo.append(np.full(n, -limits.max_torque[j]))
        hi.append(np.full(n, limits.max_torque[j]))
        if np.isfinite(limits.no_load_speed[j]):
            # speed-torque envelope, exact: |tau| + (T / w0) |k| sqrt(b) <= T at the midpoints
            Tj = float(limits.envelope_torque[j])
            speed_term = (Tj / limits.no_load_speed[j]) * ca.DM(np.abs(cm["k"][:, j])) * ca.sqrt(bm + 1e-12)
            for sign in (1.0, -1.0):
                gs.append(sign * tau + speed_term)
                lo.append(np.full(n, -np.inf))
                hi.append(np.full(n, Tj))
        if np.isfinite(limits.max_acceleration[j]):
            gs.append(ca.DM(cm["k"][:, j]) * u + ca.DM(cm["j"][:, j]) * bm)
            lo.append(np.full(n, -limits.max_acceleration[j]))
            hi.append(np.full(n, limits.max_acceleration[j]))
    sq = ca.sqrt(b + 1e-14)
    T = ca.sum1(2 * ds / (sq[:-1] + sq[1:]))
    ubx = np.minimum(xb[1:-1, 1], 1e8)
    x0 = 0.5 * np.minimum(ubx, np.percentile(ubx, 10))
    solver = interrupts.nlpsol("convex_topp", "ipopt", {"x": bvar, "f": T, "g": ca.vertcat(*gs)}, opts)
    sol = solver(x0=x0, lbx=0.0, ubx=ubx, lbg=np.concatenate(lo), ubg=np.concatenate(hi))
    stats = solver.stats()
    bsol = np.concatenate([[sd_start**2], np.asarray(sol["x"]).ravel(), [sd_end**2]])
    return stats.get("return_status", ""), stats, bsol, float(sol["f"])

