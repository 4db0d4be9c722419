"""Benchmarks of shoulder_ctrl.timing (median wall times, baselines measured in the same run).

1. TOPP of the reference cycle on a 1000-point grid, torque and speed limits, end to end
   (grid, batched coefficients, toppra, fine re-check at 1 kHz + 10 samples per interval),
   against toppra driven the usual way: ``SecondOrderConstraint`` with a per-point Python
   ``inv_dyn`` (the model's compiled inverse dynamics called one grid point at a time), the
   joint-speed bound computed per point, the same grid and the same fine re-check.
2. Free minimum-time point-to-point, N = 100 intervals: IPOPT solve time (NLP built once).

Run: ``PYTHONPATH=. python3 benchmarks/bench_timing.py``.
"""

from __future__ import annotations

import statistics
import time
from pathlib import Path

import numpy as np

from shoulder_ctrl import timing
from shoulder_ctrl.problem import load_problem
from shoulder_ctrl.trajectory import PathTrajectory

ROOT = Path(__file__).resolve().parents[1]


def median_time(fn, repeat=7):
    fn()
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def baseline_topp(problem, path, n):
    """toppra with a per-point Python inv_dyn and a per-point speed bound (same grid, same check)."""
    import casadi as ca
    import toppra
    from toppra.algorithm import TOPPRA
    from toppra.constraint import DiscretizationType, LinearConstraint, SecondOrderConstraint
    model = timing.model_for(problem)
    ID = model.np._fun("inverse_dynamics")
    Kf = model.np._fun("velocity_map")
    lim = timing.Limits.from_actuators(problem.actuators)
    s = timing.curvature_grid(path, n)

    def inv_dyn(q, qd, qdd):
        return np.asarray(ID(ca.DM(q), ca.DM(qd), ca.DM(qdd))).ravel()

    F = np.vstack([np.eye(3), -np.eye(3)])
    g = np.concatenate([lim.max_torque, lim.max_torque])
    torque = SecondOrderConstraint(inv_dyn, lambda q: F, lambda q: g, dof=3,
                                   discretization_scheme=DiscretizationType.Interpolation)

    class Speed(LinearConstraint):
        def compute_constraint_params(self, tpath, gridpoints, *args, **kwargs):
            xb = np.zeros((len(gridpoints), 2))
            for i, si in enumerate(gridpoints):
                k = np.abs(np.asarray(Kf(ca.DM(tpath(si)))) @ tpath(si, 1))
                xb[i, 1] = np.min((lim.max_speed / np.maximum(k, 1e-12)) ** 2)
            return None, None, None, None, None, None, xb

    tpath = timing.reachability._ToppraPath(path)
    inst = TOPPRA([torque, Speed()], tpath, gridpoints=s, solver_wrapper="seidel")
    _, sd, _, _ = inst.compute_parameterization(0.0, 0.0, return_data=True)
    traj = PathTrajectory(path, s, sd)
    chk = timing.check_trajectory(model, traj, lim)
    return traj.duration, chk.max_violation


def main():
    prob = load_problem(ROOT / "problems" / "zhang2015_shoulder.toml")
    path = timing.problem_path(prob)
    res = timing.plan(prob, grid_points=1000)
    ours = median_time(lambda: timing.plan(prob, grid_points=1000))
    s = timing.curvature_grid(path, 1000)
    model = timing.model_for(prob)
    co = timing.coefficients(model, path, s)
    lim = timing.Limits.from_actuators(prob.actuators)
    t_toppra = median_time(lambda: timing.reachability._toppra_solve(co, s, lim, prob.actuators))
    t_check = median_time(lambda: timing.check_trajectory(model, res.trajectory, lim))
    base_dur, base_viol = baseline_topp(prob, path, 1000)
    base = median_time(lambda: baseline_topp(prob, path, 1000), repeat=3)
    print("TOPP, reference cycle, 1000 grid points, torque + speed limits, end to end incl. fine re-check")
    print(f"  shoulder_ctrl.timing.plan:       {1e3 * ours:8.1f} ms  (duration {res.duration_s:.5f} s, "
          f"violation {100 * res.max_limit_violation:.4f} %, {res.details['check_samples']} check samples)")
    print(f"    of which toppra itself:        {1e3 * t_toppra:8.1f} ms; fine re-check {1e3 * t_check:.1f} ms")
    print(f"  baseline (per-point inv_dyn):    {1e3 * base:8.1f} ms  (duration {base_dur:.5f} s, "
          f"violation {100 * base_viol:.4f} %)")
    print(f"  speed-up: {base / ours:.1f}x   target: <= 100 ms and >= 5x")

    p2p = load_problem(ROOT / "problems" / "shoulder_point_to_point.toml")
    t0 = time.perf_counter()
    col = timing.plan(p2p, "collocation")
    first = time.perf_counter() - t0
    solves = []
    for _ in range(3):
        r = timing.plan(p2p, "collocation")
        solves.append(r.details["ipopt_solve_s"][0])
    print("Free minimum-time point-to-point, N = 100 intervals (IPOPT, exact Hessian, SX)")
    print(f"  first call (builds the NLP):     {first:8.2f} s  (build {col.details['build_s']:.2f} s)")
    print(f"  IPOPT solve, median of 3:        {statistics.median(solves):8.3f} s  "
          f"(duration {col.duration_s:.5f} s vs TOPP on the geodesic {col.details['geodesic_topp_duration_s']:.5f} s; "
          f"{len(col.details['history'])} solve(s))   target: <= 1 s")


if __name__ == "__main__":
    main()
