"""Benchmarks of shoulder_ctrl.timing (median wall times, baselines measured in the same run).

1. TOPP of the reference cycle on a 1000-point grid, torque and speed limits, end to end
   (grid, batched coefficients, toppra, fine re-check at 1 kHz + 10 samples per interval),
   against toppra driven the usual way: ``SecondOrderConstraint`` with a per-point Python
   ``inv_dyn`` (the model's compiled inverse dynamics called one grid point at a time), the
   joint-speed bound computed per point, the same grid and the same fine re-check.
2. Free minimum-time point-to-point, N = 100 intervals: first call (warm disk cache) and warm
   call, each beside the same calls of HEAD's code (``git archive HEAD`` unpacked in a temporary
   folder, run in a child process) in the same run; durations compared (same optimum to 0.1 %).
3. ``plan()`` fixed cost with the path reused: plan() on a 100-point grid minus its toppra solve
   and fine re-check, beside HEAD's code in a child process.

Run: ``PYTHONPATH=. python3 benchmarks/bench_timing.py [--p2p-only] [--repeats N]``.
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import tarfile
import tempfile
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


_CHILD = r"""
import json, sys, time, statistics
from shoulder_ctrl import timing
from shoulder_ctrl.problem import load_problem
p2p = load_problem(sys.argv[1]); ref = load_problem(sys.argv[2])
timing.model_for(p2p)
c0, t0 = time.process_time(), time.perf_counter(); r = timing.plan(p2p, "collocation")
first, first_cpu = time.perf_counter() - t0, time.process_time() - c0
warm, warm_cpu = [], []
for _ in range(5):
    c0, t0 = time.process_time(), time.perf_counter(); timing.plan(p2p, "collocation")
    warm.append(time.perf_counter() - t0); warm_cpu.append(time.process_time() - c0)
for _ in range(3): timing.plan(ref, "topp", grid_points=100, max_retime=0)
fixed = []
for _ in range(15):
    t0 = time.perf_counter(); res = timing.plan(ref, "topp", grid_points=100, max_retime=0); total = time.perf_counter() - t0
    path = timing.problem_path(ref); s = timing.curvature_grid(path, 100); model = timing.model_for(ref)
    co = timing.coefficients(model, path, s); lim = timing.Limits.from_actuators(ref.actuators)
    t1 = time.perf_counter(); timing.reachability._toppra_solve(co, s, lim, ref.actuators)
    timing.check_trajectory(model, res.trajectory, lim); work = time.perf_counter() - t1
    fixed.append((total, total - work))
fixed.sort()
print(json.dumps({"first_s": first, "warm_s": statistics.median(warm), "duration_s": r.duration_s,
                  "first_cpu_s": first_cpu, "warm_cpu_s": statistics.median(warm_cpu),
                  "plan_ms": 1e3 * fixed[7][0], "fixed_ms": 1e3 * statistics.median(f for _, f in fixed)}))
"""


def _child(root) -> dict:
    """Run the timing child with the package at ``root``; its JSON line."""
    env = dict(os.environ, PYTHONPATH=str(root))
    out = subprocess.run([sys.executable, "-c", _CHILD, str(ROOT / "problems" / "shoulder_point_to_point.toml"),
                          str(ROOT / "problems" / "zhang2015_shoulder.toml")], env=env, cwd=root,
                         capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def compare_with_head(repeats: int = 1):
    """Point-to-point first / warm call and plan() fixed cost: this tree against HEAD (each child
    run ``repeats`` times, interleaved, medians)."""
    with tempfile.TemporaryDirectory(prefix="bench_timing_head_") as tmp:
        archive = Path(tmp) / "head.tar"
        subprocess.run(["git", "archive", "-o", str(archive), "HEAD", "shoulder_ctrl"], cwd=ROOT, check=True)
        with tarfile.open(archive) as tar:
            tar.extractall(tmp, filter="data")
        for root in (Path(tmp), ROOT):        # first runs warm the disk cache of each
            _child(root)
        runs = [(_child(Path(tmp)), _child(ROOT)) for _ in range(repeats)]
    base, ours = ({k: statistics.median(r[i][k] for r in runs) for k in runs[0][i]} for i in (0, 1))
    print(f"Free point-to-point N = 100 (new process, warm disk cache) and plan() fixed cost, vs HEAD "
          f"(medians of {repeats} interleaved child runs; wall / process CPU time)")
    print(f"  first call:  {ours['first_s']:7.2f} s / {ours['first_cpu_s']:.2f} s CPU   HEAD {base['first_s']:7.2f} s / "
          f"{base['first_cpu_s']:.2f} s CPU   target <= 1.5 s")
    print(f"  warm call:   {ours['warm_s']:7.2f} s / {ours['warm_cpu_s']:.2f} s CPU   HEAD {base['warm_s']:7.2f} s / "
          f"{base['warm_cpu_s']:.2f} s CPU   target <= 0.5 s")
    print(f"  duration:    {ours['duration_s']:.6f} s   HEAD {base['duration_s']:.6f} s   "
          f"({100 * abs(ours['duration_s'] / base['duration_s'] - 1):.3g} % apart, target <= 0.1 %)")
    print(f"  plan() fixed cost (100 points, path reused): {ours['fixed_ms']:6.1f} ms   HEAD {base['fixed_ms']:6.1f} ms"
          f"   (whole plan {ours['plan_ms']:.1f} vs {base['plan_ms']:.1f} ms)   target <= 5 ms")


if __name__ == "__main__":
    import argparse
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--p2p-only", action="store_true", help="only the comparison with HEAD (items 2 and 3)")
    ap.add_argument("--repeats", type=int, default=1, help="child runs per tree in the comparison (median)")
    cli = ap.parse_args()
    if not cli.p2p_only:
        main()
    compare_with_head(cli.repeats)
