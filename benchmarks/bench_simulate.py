"""Benchmark of the closed-loop simulation: 10 s of simulated time at 1 kHz control.

Run: ``PYTHONPATH=. python3 benchmarks/bench_simulate.py [--repeats N] [--baseline REF | --no-baseline]``

First the issue-13 figures: the whole ``simulate()`` call (set-up, loop and post-processing:
posture check, joint angles, energy) for PD + feed-forward and computed torque, the same with
17-bit encoders, and the QP controller, each as the median of the repeats, printed beside the
same figure of the package at git revision REF (default :data:`BASELINE_REF`, the tree before
issue 13), measured in the same run: the script exports that revision's ``shoulder_ctrl`` with
``git archive`` to a temporary folder and runs itself there in a child process
(``--measure-json``). Then, as before (wall time of the loop only; set-up and the one-time C
compilation are reported apart):

* ``compiled``: one CasADi Function per tick (controller + saturation + RK4 substeps of the
  plant), ``mapaccum`` over chunks of 500 ticks, compiled to C;
* ``python``: the package's Python loop, one low-overhead call of the compiled plant step and
  one of the compiled control law per tick;
* ``baseline``: a plain Python loop calling the model's CasADi Functions the usual way
  (``fun(numpy...)``) once per RK4 stage and once for the control law (the loop the issue
  calls "about real time"), over 2 s of simulated time;
* the OSQP controller in its C loop and in the Python loop (same run), with OSQP's per-tick
  solve time and the torque agreement of the two, and the encoder path
  (quantisation, filtered differences, Newton FK every tick) compiled and in the Python loop;
* the accuracy of the chosen step (1 RK4 step per 1 ms tick) against 8 substeps.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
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
#: the tree before issue 13 (the baseline of the whole-call figures)
BASELINE_REF = "dcf8a6f"


def _us(seconds) -> str:
    """A time in microseconds, or "-" when there is none (no tick was solved)."""
    return "-" if seconds is None else f"{seconds * 1e6:.1f} us"


def whole_calls(repeats: int) -> dict:
    """Median wall and CPU time (s) of whole ``simulate()`` calls, 10 s at 1 kHz, after one warm-up call each.

    Keys: ``pd_feedforward``, ``computed_torque`` (compiled loop), ``pd_feedforward_encoders``
    (compiled, 17-bit encoders, 200 Hz rate filter), ``qp_computed_torque`` (OSQP; ``method="auto"``:
    the C loop of ``simulation.qp_compiled`` where the package has it, else the Python loop),
    ``qp_computed_torque_python`` (the same in the Python loop);
    ``<key>_cpu`` the process CPU time (less inflated than wall time on a loaded machine; it
    counts both threads of a threaded map), ``<key>_rms_error_deg`` the run's tracking error.
    Only the API that the baseline revision has too.
    """
    import shoulder_ctrl as pkg
    problem = load_problem(Path(pkg.__file__).parents[1] / "problems" / "zhang2015_shoulder.toml")  # the tree's own
    model = problem.model.compile()
    motion = problem.motion
    pd = PDFeedforward(model, *default_gains(model, "pd_feedforward"))
    ct = ComputedTorque(model, 900.0, 60.0)
    qp = QPComputedTorque(model, 900.0, 60.0)
    base = SimulationSettings(duration=SIM_TIME, control_rate=RATE, initial_offset=(np.radians(5), 0, 0))
    enc = replace(base, sensors=SensorSettings("encoders", counts_per_rev=131072, velocity_cutoff=200.0))
    cases = {"pd_feedforward": (pd, replace(base, method="compiled"), repeats),
             "computed_torque": (ct, replace(base, method="compiled"), repeats),
             "pd_feedforward_encoders": (pd, replace(enc, method="compiled"), repeats),
             "qp_computed_torque": (qp, base, repeats),
             "qp_computed_torque_python": (qp, replace(base, method="python"), max(1, repeats // 2))}
    out = {"package": str(Path(pkg.__file__).parent)}
    for key, (ctrl, settings, reps) in cases.items():
        simulate(model, ctrl, motion, settings)           # warm-up: compiled code loaded, maps built
        walls, cpus = [], []
        for _ in range(reps):
            t0, c0 = time.perf_counter(), time.process_time()
            r = simulate(model, ctrl, motion, settings)
            walls.append(time.perf_counter() - t0)
            cpus.append(time.process_time() - c0)
        out[key] = statistics.median(walls)
        out[key + "_cpu"] = statistics.median(cpus)
        out[key + "_rms_error_deg"] = r.metrics()["rms_error_deg"]
    return out


def measure_at_revision(ref: str, script: str, *args: str) -> dict | None:
    """The JSON that ``script --measure-json args`` prints when run on the package at git revision ``ref``.

    Exports that revision's ``shoulder_ctrl`` and ``problems`` with ``git archive`` to a temporary folder and runs
    the script in a child process with only that folder on ``PYTHONPATH``; None (with a line
    saying why) when the revision cannot be exported or fails, or the child imported another tree.
    """
    with tempfile.TemporaryDirectory(prefix="bench_baseline_") as tmp:
        try:
            archive = subprocess.run(["git", "-C", str(ROOT), "archive", ref, "shoulder_ctrl", "problems"],
                                     capture_output=True, check=True).stdout
            subprocess.run(["tar", "-x", "-C", tmp], input=archive, check=True)
        except (OSError, subprocess.CalledProcessError) as exc:
            print(f"(no baseline: cannot export revision {ref}: {exc})")
            return None
        env = dict(os.environ, PYTHONPATH=tmp)
        proc = subprocess.run([sys.executable, script, "--measure-json", *args],
                              cwd=tmp, env=env, capture_output=True, text=True)
        if proc.returncode != 0:
            print(f"(no baseline: revision {ref} failed: {proc.stderr.strip().splitlines()[-1:]})")
            return None
        out = json.loads(proc.stdout.strip().splitlines()[-1])
        if not out["package"].startswith(tmp):
            print(f"(no baseline: the child imported {out['package']}, not revision {ref})")
            return None
        return out


def print_whole_calls(now: dict, before: dict | None, ref: str) -> None:
    """The issue-13 table: whole-call time and times real time, now and at ``ref``."""
    targets = {"pd_feedforward": 200, "computed_torque": 200, "pd_feedforward_encoders": 100,
               "qp_computed_torque": 100, "qp_computed_torque_python": "-"}
    print(f"\nwhole simulate() call, {SIM_TIME:g} s at {RATE:g} Hz (medians; baseline = revision {ref}, "
          "same run)")
    print(f"{'case':<26}{'now ms':>9}{'x real':>8}{'cpu ms':>9}{'x real':>8}{'target':>8}"
          f"{'base ms':>9}{'x real':>8}{'cpu ms':>9}{'x real':>8}{'speed-up':>10}{'|d rms err|':>13}")
    for key, target in targets.items():
        t, c = now[key], now[key + "_cpu"]
        row = f"{key:<26}{t * 1e3:>9.1f}{SIM_TIME / t:>8.0f}{c * 1e3:>9.1f}{SIM_TIME / c:>8.0f}{target:>8}"
        if before:
            b, bc = before[key], before[key + "_cpu"]
            same = abs(now[key + "_rms_error_deg"] - before[key + "_rms_error_deg"])
            row += (f"{b * 1e3:>9.1f}{SIM_TIME / b:>8.0f}{bc * 1e3:>9.1f}{SIM_TIME / bc:>8.0f}"
                    f"{b / t:>10.1f}{same:>13.1e}")
        print(row)
    print("(x real = simulated time / time taken; speed-up = baseline wall / now wall; "
          "|d rms err| = change of the run's rms tracking error)")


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
    ap.add_argument("--baseline", default=BASELINE_REF, help="git revision of the baseline (default %(default)s)")
    ap.add_argument("--no-baseline", action="store_true", help="skip the baseline child process")
    ap.add_argument("--measure-json", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.measure_json:
        print(json.dumps(whole_calls(args.repeats)))
        return
    before = None if args.no_baseline else measure_at_revision(args.baseline, __file__, "--repeats",
                                                                     str(args.repeats))
    print_whole_calls(whole_calls(args.repeats), before, args.baseline)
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

    # the OSQP controller: the C loop (OSQP's generated solver, simulation.qp_compiled) beside the
    # Python loop, same run; then the encoder path
    qp = QPComputedTorque(model, 900.0, 60.0)
    runs = {}
    print()
    for label, settings, reps in (("C loop", base, args.repeats),
                                  ("python loop", replace(base, method="python"), max(1, args.repeats // 2))):
        wq, rq = median_wall(lambda: simulate(model, qp, motion, settings), reps)
        runs[label] = (wq, rq)
        s = rq.qp
        print(f"qp_computed_torque ({label}, {rq.method}): loop {wq:.3f} s "
              f"for {SIM_TIME:g} s ({SIM_TIME / wq:.1f}x real time, {wq / (SIM_TIME * RATE) * 1e6:.1f} us per tick); "
              f"OSQP solved {s.get('solved_ticks', s['ticks'])} of {s['ticks']} ticks (the others: the computed "
              f"torque within the limits is the optimum): median {_us(s['solve_time_median_s'])}, p99 "
              f"{_us(s['solve_time_p99_s'])}, max {_us(s['solve_time_max_s'])}; iterations median "
              f"{s['iterations_median']}, max {s['iterations_max']}; {s['active_ticks']} ticks with limits active, "
              f"{s['failures']} failures")
    # where the limits bind: the time-optimal cycle (sims/topp_cycle_qp.toml), tracked in the C loop
    from shoulder_ctrl.scenario import build_controller, build_reference, load_scenario
    sc = load_scenario(ROOT / "sims" / "topp_cycle_qp.toml")
    ref = build_reference(sc)
    ctrl = build_controller(sc.controller["kind"], model, sc.controller)
    cyc = replace(sc.settings, duration=float(ref.duration) + sc.extra_time)
    wy, ry = median_wall(lambda: simulate(model, ctrl, ref, cyc), args.repeats)
    s = ry.qp
    sim_t = len(ry.t) / cyc.control_rate
    print(f"qp_computed_torque on the time-optimal cycle ({ry.method}, limits binding): {wy * 1e3:.1f} ms for "
          f"{sim_t:g} s ({sim_t / wy:.0f}x real time); OSQP solved {s['solved_ticks']} of {s['ticks']} ticks "
          f"({s['active_ticks']} with limits active), median {_us(s['solve_time_median_s'])}, iterations median "
          f"{s['iterations_median']}")
    (wc, rc), (wp, rp) = runs["C loop"], runs["python loop"]
    print(f"qp_computed_torque: C loop {wp / wc:.1f}x faster than the Python loop; max |tau_C - tau_python| "
          f"{np.abs(rc.tau_cmd - rp.tau_cmd).max():.2e} N*m")
    enc = replace(base, sensors=SensorSettings("encoders", counts_per_rev=131072, velocity_cutoff=200.0))
    for method, reps in (("compiled", args.repeats), ("python", max(1, args.repeats // 2))):
        we, re_ = median_wall(lambda: simulate(model, pd, motion, replace(enc, method=method)), reps)
        print(f"pd_feedforward + 17-bit encoders, FK every tick ({method}): {we:.3f} s for {SIM_TIME:g} s "
              f"({SIM_TIME / we:.1f}x real time, {we / (SIM_TIME * RATE) * 1e6:.1f} us per tick)")


if __name__ == "__main__":
    main()
