"""Jerk-limited motion through the path's waypoints, chained from ruckig segments and made
torque-feasible by bisection on the kinematic limits: :func:`ruckig_plan`."""

from __future__ import annotations

import time

import numpy as np

from ..errors import InfeasibleError, SolverError
from ..paths import Path, problem_path
from .check import check_trajectory
from .limits import Limits
from .options import DEFAULTS
from .path_dynamics import model_for
from .reachability import topp
from .result import TimingResult


def _ruckig_segment(ruckig, start, v0, goal, v1, vmax, amax, jmax):
    """One ruckig (Community, offline) rest/velocity-to-velocity segment as a PPoly piece list."""
    from ruckig import InputParameter, Result, Ruckig, Synchronization, Trajectory as RTrajectory
    inp = InputParameter(3)
    inp.current_position, inp.current_velocity, inp.current_acceleration = list(start), list(v0), [0.0] * 3
    inp.target_position, inp.target_velocity, inp.target_acceleration = list(goal), list(v1), [0.0] * 3
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = list(vmax), list(amax), list(jmax)
    inp.synchronization = Synchronization.Time
    otg = Ruckig(3)
    traj = RTrajectory(3)
    res = otg.calculate(inp, traj)
    if res not in (Result.Working, Result.Finished):
        raise SolverError(f"ruckig failed on a segment: {res}", status=str(res))
    # constant-jerk pieces: the union of every DOF's phase boundaries (brake phases included)
    cuts = {0.0, traj.duration}
    for prof in traj.profiles[0]:
        tb = prof.brake.duration
        cuts.update(np.cumsum(prof.brake.t).tolist() if tb > 0 else [])
        cuts.update((tb + np.cumsum(prof.t)).tolist())
    cuts = np.array(sorted(c for c in cuts if 0.0 <= c <= traj.duration))
    cuts = cuts[np.concatenate([[True], np.diff(cuts) > 1e-12])]
    states = [traj.at_time(float(c)) for c in cuts]
    coeffs = []
    for k in range(len(cuts) - 1):
        p, v, a = (np.asarray(x) for x in states[k])
        a_next = np.asarray(states[k + 1][2])
        jerk = (a_next - a) / (cuts[k + 1] - cuts[k])
        coeffs.append(np.stack([jerk / 6, a / 2, v, p]))
    return cuts, np.stack(coeffs, axis=1), traj.duration


def _ruckig_chain(points, vias, vmax, amax, jmax):
    """Chain ruckig segments through ``points`` with via velocities ``vias``; returns PolyTrajectory."""
    from scipy.interpolate import PPoly
    from ..trajectory import PolyTrajectory
    breaks, blocks, t0 = [0.0], [], 0.0
    for k in range(len(points) - 1):
        cuts, c, dur = _ruckig_segment(None, points[k], vias[k], points[k + 1], vias[k + 1], vmax, amax, jmax)
        breaks.extend((t0 + cuts[1:]).tolist())
        blocks.append(c)
        t0 += dur
    return PolyTrajectory(PPoly(np.concatenate(blocks, axis=1), np.array(breaks)), "ruckig")


def ruckig_plan(problem, path: Path | None = None, *, limits: Limits | None = None,
                check_rate: float = DEFAULTS["check_rate"], tolerance: float = DEFAULTS["tolerance"],
                ruckig_jerk_factor: float = DEFAULTS["ruckig_jerk_factor"], via_speed: float = 0.5,
                bisection_steps: int = 14, **_ignored) -> TimingResult:
    """Jerk-limited motion through the path's waypoints with ruckig, made torque-feasible.

    ruckig Community computes waypoint trajectories only through its cloud service, so the
    motion is chained here: one ruckig segment per pair of consecutive waypoints (the path's
    waypoints; 9 samples of an expression path), each ending at the next waypoint with a via
    velocity along the path's tangent (``via_speed`` times the largest that the TOPP profile
    has there) and zero acceleration; start and goal at rest with zero acceleration (no torque
    step for a computed-torque controller). Kinematic limits in psi are lam * (v, a, j) with
    (v, a) the peak platform rates and accelerations of the TOPP solution along the same path
    and j = ``ruckig_jerk_factor`` * a; lam is maximised by bisection subject to the fine
    re-check (torque, speed and acceleration of the joints on the 1 kHz + 10-per-piece grid).
    """
    t0 = time.perf_counter()
    model = model_for(problem)
    path = path or problem_path(problem)
    limits = limits or Limits.from_actuators(problem.mechanism.actuators)
    ref = topp(problem, path, limits=limits, check_rate=check_rate, tolerance=tolerance)
    smp = ref.trajectory.sample(ref.trajectory.time_grid(2000.0))
    v_base = np.maximum(np.abs(smp[1]).max(axis=0), 1e-6)
    a_base = np.maximum(np.abs(smp[2]).max(axis=0), 1e-6)
    j_base = ruckig_jerk_factor * a_base
    if path.kind == "waypoints":
        pts = path.points
        s_k = path.knots
    elif path.kind == "point_to_point":
        pts = np.array([path.start, path.goal])
        s_k = np.array([0.0, 1.0])
    else:
        s_k = np.linspace(0.0, 1.0, 9)
        pts = path.evaluate(s_k)[0]
    # via velocities: the TOPP profile's velocity at the waypoint, scaled
    s_state = ref.trajectory
    t_at = np.interp(s_k, s_state.s, s_state.t_knots)
    vel_topp = s_state.sample(t_at)[1]
    vias = via_speed * vel_topp
    vias[0], vias[-1] = path.start_velocity * 0, path.goal_velocity * 0

    def attempt(lam):
        tr = _ruckig_chain(pts, vias * min(lam, 1.0), lam * v_base, lam**2 * a_base, lam**3 * j_base)
        return tr, check_trajectory(model, tr, limits, rate=check_rate, knots=tr.ppoly.x)

    lo, hi, best = 0.0, 1.0, None
    # grow hi while feasible (ruckig's path differs from TOPP's: it may allow larger limits)
    tr, chk = attempt(hi)
    while chk.max_violation <= tolerance and hi < 8:
        lo, best = hi, (tr, chk)
        hi *= 1.5
        tr, chk = attempt(hi)
    if best is None:
        lam = 0.5
        while lam > 1e-3:
            tr, chk = attempt(lam)
            if chk.max_violation <= tolerance:
                lo, best = lam, (tr, chk)
                break
            hi, lam = lam, lam / 2
        if best is None:
            raise InfeasibleError(f"ruckig: no kinematic-limit scale down to 1e-3 gives a torque-feasible motion "
                                  f"(worst: {chk.worst})", joint=chk.worst["joint"], s=0.0, psi=pts[0])
    for _ in range(bisection_steps):
        mid = 0.5 * (lo + hi)
        tr, chk = attempt(mid)
        if chk.max_violation <= tolerance:
            lo, best = mid, (tr, chk)
        else:
            hi = mid
    tr, chk = best
    ok = chk.max_violation <= tolerance
    msg = (f"ruckig through {len(pts)} waypoints: {tr.duration:.4f} s with kinematic-limit scale {lo:.4g} "
           f"(TOPP along the path: {ref.duration_s:.4f} s); fine re-check max violation "
           f"{100 * chk.max_violation:.3g} %; zero acceleration at both ends")
    return TimingResult(ok, msg, "ruckig", tr.duration, tr, chk.max_violation, chk.max_abs_torque,
                        chk.max_abs_joint_rate, limits, time.perf_counter() - t0, tr.duration, 0.0, 0,
                        {"scale": lo, "waypoints": len(pts), "topp_duration_s": ref.duration_s,
                         "max_velocity": lo * v_base, "max_acceleration": lo**2 * a_base,
                         "max_jerk": lo**3 * j_base, "via_velocities": vias * min(lo, 1.0),
                        "waypoint_postures": pts, "worst": chk.worst})

