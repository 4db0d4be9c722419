"""Jerk-limited motion through the path's waypoints, chained from ruckig segments and made
torque-feasible by bisection on the kinematic limits: :func:`ruckig_plan`."""

from __future__ import annotations

import time

import numpy as np

from .. import interrupts
from ..errors import InfeasibleError, InputError, SolverError
from ..paths import Path, problem_path
from .check import check_trajectory
from .limits import Limits
from .options import DEFAULTS
from .path_dynamics import model_for
from .reachability import topp
from .result import TimingResult


def _ruckig_segment(start, v0, a0, goal, v1, a1, vmax, amax, jmax, min_duration=None):
    """One ruckig (Community, offline) segment from (start, v0, a0) to (goal, v1, a1) as PPoly pieces
    (lasting at least ``min_duration`` s when given)."""
    from ruckig import InputParameter, Result, Ruckig, Synchronization, Trajectory as RTrajectory
    inp = InputParameter(3)
    inp.current_position, inp.current_velocity, inp.current_acceleration = list(start), list(v0), list(a0)
    inp.target_position, inp.target_velocity, inp.target_acceleration = list(goal), list(v1), list(a1)
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = list(vmax), list(amax), list(jmax)
    inp.synchronization = Synchronization.Time
    if min_duration is not None:
        inp.minimum_duration = float(min_duration)
    otg = Ruckig(3)
    traj = RTrajectory(3)
    interrupts.point("ruckig")           # each segment is milliseconds of native code: a signal waits for it
    try:
        res = otg.calculate(inp, traj)
    except Exception as exc:             # ruckig.RuckigError (an Exception): a multi-line dump of its input
        first = next((ln.strip() for ln in str(exc).splitlines() if ln.strip()), type(exc).__name__)
        raise SolverError(f"ruckig refused a segment: {first[:200]} (try other [timing] ruckig options, "
                          "e.g. fewer waypoints or a smaller ruckig_jerk_factor)", status="RuckigError") from None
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


def _ruckig_chain(points, vias, vmax, amax, jmax, accs=None, durations=None):
    """Chain ruckig segments through ``points`` with via velocities ``vias`` (and via accelerations
    ``accs``, default zero), each (K, 3), segment k lasting at least ``durations[k]`` s when given;
    returns a PolyTrajectory."""
    from scipy.interpolate import PPoly
    from ..trajectory import PolyTrajectory
    accs = np.zeros_like(vias) if accs is None else accs
    breaks, blocks, t0 = [0.0], [], 0.0
    for k in range(len(points) - 1):
        cuts, c, dur = _ruckig_segment(points[k], vias[k], accs[k], points[k + 1], vias[k + 1], accs[k + 1],
                                       vmax, amax, jmax, None if durations is None else durations[k])
        breaks.extend((t0 + cuts[1:]).tolist())
        blocks.append(c)
        t0 += dur
    return PolyTrajectory(PPoly(np.concatenate(blocks, axis=1), np.array(breaks)), "ruckig")


def ruckig_plan(problem, path: Path | None = None, *, limits: Limits | None = None,
                check_rate: float = DEFAULTS["check_rate"], tolerance: float = DEFAULTS["tolerance"],
                ruckig_jerk_factor: float = DEFAULTS["ruckig_jerk_factor"], via_speed: float = DEFAULTS["via_speed"],
                via_acceleration: bool = DEFAULTS["via_acceleration"],
                segment_timing: bool = DEFAULTS["segment_timing"], waypoints: int = DEFAULTS["waypoints"],
                bisection_steps: int = 14,
                **_ignored) -> TimingResult:
    """Jerk-limited motion through the path's waypoints with ruckig, made torque-feasible.

    ruckig Community computes waypoint trajectories only through its cloud service, so the
    motion is chained here: one ruckig segment per pair of consecutive waypoints (the path's
    waypoints; ``waypoints`` samples, uniform in s, of an expression path), each ending at the
    next waypoint in the state the time-optimal (TOPP) profile along the same path and limits has
    there: its velocity times ``via_speed`` (default 1: the profile's velocity, as issue 12 asks)
    and, with ``via_acceleration``, its acceleration times ``via_speed``^2 (capped per coordinate
    at sqrt(2 j (v - |dpsi|)), the largest a state ruckig can reach and leave without exceeding
    its velocity limit; else zero). With ``segment_timing`` each segment lasts at least the
    profile's time between its waypoints (over min(lam, 1)). Start and goal at rest with zero
    acceleration (no torque step for a computed-torque controller). Kinematic limits in psi are
    lam * v, lam^2 * a, lam^3 * j with (v, a) the peak platform rates and accelerations of the
    TOPP solution and j = ``ruckig_jerk_factor`` * a; the via states are scaled like a time
    scaling by min(lam, 1); lam is maximised by bisection subject to the fine re-check (torque,
    speed and acceleration of the joints on the 1 kHz + 10-per-piece grid).

    Measured on the reference cycle (``problems/zhang2015_shoulder.toml``, TOPP 0.5706 s;
    ruckig duration / largest distance of psi from the path): on 7 waypoints with the profile's
    velocities, accelerations and segment times (the defaults, :data:`~.options.DEFAULTS`)
    0.7328 s / 2.1 deg; on 9 waypoints the velocities alone 1.1543 s / 5.5 deg, half of them (the
    former heuristic) 0.9977 s / 1.9 deg, with the accelerations 1.1146 s / 2.7 deg; on 5 waypoints
    with accelerations and segment times 0.6705 s / 6.9 deg; 13 waypoints 1.87-2.23 s
    (segments of ~45 ms, shorter than the 50 ms the jerk limit needs from 0 to the peak
    acceleration). Exact via states cost time: every coordinate must reach its via velocity at
    the segment's common end time, so the coordinates that could arrive earlier overshoot and
    come back.

    Parameters
    ----------
    problem : Problem
    path : Path, optional
        Default: the problem's ``[path]``.
    limits : Limits, optional
        Default: the actuators'.
    check_rate, tolerance
        The fine re-check (:mod:`.check`).
    ruckig_jerk_factor : float
        Jerk limit over acceleration limit, 1/s.
    via_speed : float
        Fraction of the TOPP profile's velocity at the waypoints, in [0, 1] (0: stop at every waypoint).
    via_acceleration : bool
        Pass the TOPP profile's acceleration at the waypoints (ruckig's target acceleration) too.
    segment_timing : bool
        Each segment lasts at least the TOPP profile's time between its waypoints (ruckig's
        minimum duration).
    waypoints : int
        Waypoints of an expression path (>= 2), uniform in s.
    bisection_steps : int
        Bisection steps on lam.

    Returns
    -------
    TimingResult
        ``method = "ruckig"``; its message gives TOPP's duration along the same path and limits
        beside ruckig's; ``details`` holds ``topp_duration_s``, ``scale`` (lam), the kinematic
        limits, ``via_velocities`` / ``via_accelerations`` (K, 3) and ``waypoint_postures`` (K, 3).

    Raises
    ------
    InfeasibleError
        When no scale down to 1e-3 gives a torque-feasible motion.
    InputError
        For ``via_speed`` < 0 or ``waypoints`` < 2.
    """
    t0 = time.perf_counter()
    if not 0 <= via_speed <= 1:
        raise InputError(f"via_speed = {via_speed!r}: must be in [0, 1] (a fraction of the TOPP profile's velocity)")
    if int(waypoints) < 2:
        raise InputError(f"waypoints = {waypoints!r}: must be >= 2")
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
        s_k = np.linspace(0.0, 1.0, int(waypoints))
        pts = path.evaluate(s_k)[0]
    # via states: the TOPP profile's velocity (and acceleration) at the waypoints, scaled
    s_state = ref.trajectory
    t_at = np.interp(s_k, s_state.s, s_state.t_knots)
    _, vel_topp, acc_topp = s_state.sample(t_at)
    vias = via_speed * vel_topp
    accs = via_speed**2 * acc_topp if via_acceleration else np.zeros_like(vias)
    # a via state ruckig can reach and leave: |a| <= sqrt(2 j (v_max - |v|)) per coordinate, else the
    # velocity overshoots v_max while the acceleration ramps to 0 (both sides scale alike with lam)
    cap = np.sqrt(2 * j_base * np.maximum(v_base - np.abs(vias), 0.0)) * (1 - 1e-6)
    accs = np.clip(accs, -cap, cap)
    vias[0] = vias[-1] = accs[0] = accs[-1] = 0.0

    def attempt(lam):
        c = min(lam, 1.0)
        tr = _ruckig_chain(pts, vias * c, lam * v_base, lam**2 * a_base, lam**3 * j_base, accs * c**2,
                           np.diff(t_at) / c if segment_timing else None)
        return tr, check_trajectory(model, tr, limits, rate=check_rate, knots=tr.ppoly.x)

    # the bisection keeps half the tolerance for the peaks between the check's samples (at the edge, a
    # 10x denser resample found 0.1003 % where the check saw 0.0994 %)
    accept = 0.5 * tolerance
    lo, hi, best = 0.0, 1.0, None
    # grow hi while feasible (ruckig's path differs from TOPP's: it may allow larger limits)
    tr, chk = attempt(hi)
    while chk.max_violation <= accept and hi < 8:
        lo, best = hi, (tr, chk)
        hi *= 1.5
        tr, chk = attempt(hi)
    if best is None:
        lam = 0.5
        while lam > 1e-3:
            tr, chk = attempt(lam)
            if chk.max_violation <= accept:
                lo, best = lam, (tr, chk)
                break
            hi, lam = lam, lam / 2
        if best is None:
            raise InfeasibleError(f"ruckig: no kinematic-limit scale down to 1e-3 gives a torque-feasible motion "
                                  f"(worst: {chk.worst})", joint=chk.worst["joint"], s=0.0, psi=pts[0])
    for _ in range(bisection_steps):
        mid = 0.5 * (lo + hi)
        tr, chk = attempt(mid)
        if chk.max_violation <= accept:
            lo, best = mid, (tr, chk)
        else:
            hi = mid
    tr, chk = best
    ok = chk.max_violation <= tolerance
    via = (f"via velocities {via_speed:g} x the TOPP profile's"
           + (", with its accelerations" if via_acceleration else "")
           + (", its segment times" if segment_timing else ""))
    msg = (f"ruckig through {len(pts)} waypoints ({via}): {tr.duration:.4f} s with kinematic-limit scale {lo:.4g}; "
           f"TOPP along the same path and limits: {ref.duration_s:.4f} s "
           f"(ruckig x {tr.duration / ref.duration_s:.3f}); fine re-check max violation "
           f"{100 * chk.max_violation:.3g} %; zero acceleration at both ends")
    return TimingResult(ok, msg, "ruckig", tr.duration, tr, chk.max_violation, chk.max_abs_torque,
                        chk.max_abs_joint_rate, limits, time.perf_counter() - t0, tr.duration, 0.0, 0,
                        {"scale": lo, "waypoints": len(pts), "topp_duration_s": ref.duration_s,
                         "max_velocity": lo * v_base, "max_acceleration": lo**2 * a_base,
                         "max_jerk": lo**3 * j_base, "via_velocities": vias * min(lo, 1.0),
                         "via_accelerations": accs * min(lo, 1.0) ** 2, "via_speed": float(via_speed),
                         "via_acceleration": bool(via_acceleration), "segment_timing": bool(segment_timing),
                         "segment_durations": np.diff(t_at) / min(lo, 1.0) if segment_timing else None,
                        "waypoint_postures": pts, "worst": chk.worst})

