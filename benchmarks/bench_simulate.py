"""Benchmark of the closed-loop simulation: 10 s of simulated time at 1 kHz control.

Run: ``PYTHONPATH=. python3 benchmarks/bench_simulate.py [--repeats N]``

Measured in one run, each as the median of the repeats (wall time of the loop only; set-up and
the one-time C compilation are reported apart):

* ``compiled``: one CasADi Function per tick (controller + saturation + RK4 substeps of the
  plant), ``mapaccum`` over chunks of 500 ticks, compiled to C;
* ``python``: the package's Python loop, one low-overhead call of the compiled plant step and
  one of the compiled control law per tick;
* ``baseline``: a plain Python loop calling the model's CasADi Functions the usual way
  (``fun(numpy...)``) once per RK4 stage and once for the control law (the loop the issue
  calls "about real time"), over 2 s of simulated time;
* the OSQP controller (Python loop), with OSQP's per-tick solve time, and the encoder path
  (quantisation, filtered differences, Newton FK every tick) compiled and in the Python loop;
* the accuracy of the chosen step (1 RK4 step per 1 ms tick) against 8 substeps.
"""

from __future__ import annotations

import argparse
import statistics
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from shoulder_ctrl import load_problem
from shoulder_ctrl.controllers import ComputedTorque, PDFeedforward, QPComputedTorque, default_gains
from shoulder_ctrl.simulation import SensorSettings, SimulationSettings, geodesic_angle, simulate

ROOT = Path(__file__).resolve().parents[1]
SIM_TIME = 10.0
RATE = 1000.0


def baseline_loop(model, controller_law, reference, duration, dt, tau_max):
    """A plain Python loop: RK4 with one Function call per stage, the law called per tick."""
    fd = model.forward_dynamics
    ik, rates = model.ik, model.joint_rates
    n = int(round(duration / dt))
    t = np.arange(n) * dt
    psi_r, dpsi_r, ddpsi_r = reference.sample(t)
    psi, dpsi = psi_r[0].copy(), dpsi_r[0].copy()
    for k in range(n):
        theta = np.asarray(ik(psi)).ravel()
        dtheta = np.asarray(rates(psi, dpsi)).ravel()
        tau = np.asarray(controller_law(psi, dpsi, theta, dtheta, psi_r[k], dpsi_r[k], ddpsi_r[k])).ravel()
        tau = np.clip(tau, -tau_max, tau_max)

        def f(p, v):
            return v, np.asarray(fd(p, v, tau)).ravel()
        k1p, k1v = f(psi, dpsi)
        k2p, k2v = f(psi + 0.5 * dt * k1p, dpsi + 0.5 * dt * k1v)
        k3p, k3v = f(psi + 0.5 * dt * k2p, dpsi + 0.5 * dt * k2v)
        k4p, k4v = f(psi + dt * k3p, dpsi + dt * k3v)
        psi = psi + dt / 6 * (k1p + 2 * k2p + 2 * k3p + k4p)
        dpsi = dpsi + dt / 6 * (k1v + 2 * k2v + 2 * k3v + k4v)
    return psi, dpsi


def median_wall(fn, repeats):
    walls, last = [], None
    for _ in range(repeats):
        last = fn()
        walls.append(last.wall_time)
    return statistics.median(walls), last


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    problem = load_problem(ROOT / "problems" / "zhang2015_shoulder.toml")
    model = problem.model.compile()
    motion = problem.motion
    tau_max = model.mechanism.actuators.max_torque
    pd = PDFeedforward(model, *default_gains(model, "pd_feedforward"))
    ct = ComputedTorque(model, 900.0, 60.0)
    base = SimulationSettings(duration=SIM_TIME, control_rate=RATE, initial_offset=(np.radians(5), 0, 0))
    print(f"closed-loop simulation benchmark: {SIM_TIME:g} s simulated at {RATE:g} Hz "
          f"({int(SIM_TIME * RATE)} ticks), 1 RK4 step per tick, median of {args.repeats}")
    rows = []
    for ctrl in (pd, ct):
        t0 = time.perf_counter()
        first = simulate(model, ctrl, motion, replace(base, method="compiled"))
        first_total = time.perf_counter() - t0
        wc, rc = median_wall(lambda: simulate(model, ctrl, motion,
                                              replace(base, method="compiled")),
                             args.repeats)
        wp, rp = median_wall(lambda: simulate(model, ctrl, motion,
                                              replace(base, method="python")),
                             max(1, args.repeats // 2))
        agree = float(np.abs(rc.psi - rp.psi).max())
        rows.append((ctrl.name, wc, wp, first_total, first.setup_time, agree, rc.metrics()["rms_error_deg"]))
    # baseline: 2 s of simulated time (it is slow), the same law through plain Function calls
    bl_time = 2.0
    bl = []
    for ctrl in (pd, ct):
        t0 = time.perf_counter()
        baseline_loop(model, ctrl.law, motion, bl_time, 1.0 / RATE, tau_max)
        bl.append(time.perf_counter() - t0)

    print(f"\n{'controller':<18}{'compiled s':>12}{'x real time':>13}{'python s':>11}{'x real time':>13}"
          f"{'baseline x':>12}{'speed-up':>10}{'first call s':>14}{'|compiled-python|':>19}")
    for (name, wc, wp, first_total, setup, agree, rms), b in zip(rows, bl):
        rt_b = bl_time / b
        print(f"{name:<18}{wc:>12.4f}{SIM_TIME / wc:>13.0f}{wp:>11.3f}{SIM_TIME / wp:>13.1f}{rt_b:>12.2f}"
              f"{(SIM_TIME / wc) / rt_b:>10.0f}{first_total:>14.2f}{agree:>19.2e}")
    print(f"(baseline: plain Python loop, Function calls per RK4 stage, measured over {bl_time:g} s simulated; "
          "'first call' includes building and loading the compiled code)")

    # accuracy of the step: 1 RK4 step per 1 ms tick against 8
    fine = simulate(model, ct, motion, replace(base, method="compiled", substeps=8))
    coarse = simulate(model, ct, motion, replace(base, method="compiled"))
    dpsi = np.abs(coarse.psi - fine.psi).max()
    dang = np.degrees(geodesic_angle(coarse.psi, fine.psi)).max()
    print(f"\nstep accuracy (computed torque, 10 s): 1 vs 8 RK4 substeps per tick: max |psi diff| {dpsi:.2e} rad, "
          f"max orientation difference {dang:.2e} deg (tracking error itself: rms "
          f"{coarse.metrics()['rms_error_deg']:.3g} deg)")

    # the OSQP controller and the encoder path (Python loop)
    qp = QPComputedTorque(model, 900.0, 60.0)
    wq, rq = median_wall(lambda: simulate(model, qp, motion, base), max(1, args.repeats // 2))
    s = rq.qp
    print(f"\nqp_computed_torque (python loop): {wq:.3f} s for {SIM_TIME:g} s ({SIM_TIME / wq:.1f}x real time); "
          f"OSQP solve per tick: median {s['solve_time_median_s'] * 1e6:.1f} us, p99 "
          f"{s['solve_time_p99_s'] * 1e6:.1f} us, max {s['solve_time_max_s'] * 1e6:.0f} us; iterations median "
          f"{s['iterations_median']:.0f}, max {s['iterations_max']}; {s['active_ticks']} ticks with limits active, "
          f"{s['failures']} failures")
    enc = replace(base, sensors=SensorSettings("encoders", counts_per_rev=131072, velocity_cutoff=200.0))
    for method, reps in (("compiled", args.repeats), ("python", max(1, args.repeats // 2))):
        we, re_ = median_wall(lambda: simulate(model, pd, motion, replace(enc, method=method)), reps)
        print(f"pd_feedforward + 17-bit encoders, FK every tick ({method}): {we:.3f} s for {SIM_TIME:g} s "
              f"({SIM_TIME / we:.1f}x real time, {we / (SIM_TIME * RATE) * 1e6:.1f} us per tick)")


if __name__ == "__main__":
    main()
