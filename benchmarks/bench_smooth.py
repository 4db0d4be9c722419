"""Figures of merit of the drive-limited planner (``method = "smooth"``, issue 12).

Baseline: the torque-only TOPP optimum of the reference cycle (``problems/zhang2015_shoulder.toml``),
timed in the same run. Printed:

1. with 15 N*m/s torque rate (0 to full torque in 20 ms) and 80 % headroom, zero end
   acceleration: the duration relative to the torque-only optimum;
2. the trade-off curve, duration against torque-rate limit (80 % headroom, zero end
   acceleration), also as a figure ``tradeoff.png`` under ``--out``;
3. the solve time at 400 grid points (whole plan: TOPP warm start, NLP, re-expansions, re-timing,
   fine checks), median of ``--repeat`` runs each: *first* calls (the NLP's cache emptied before
   each: derivatives built, IPOPT from the smoothed TOPP optimum) and *warm* calls (the NLP kept,
   started from the stored solution on this path);
4. an independent check of the torque rate: the plan resampled at 10 kHz, the numpy inverse
   dynamics on the resample, np.diff / dt, max |dtau/dt| / limit;
5. ruckig (full torque, jerk-limited) beside TOPP for the same path and limits: the default
   (the time-optimal profile's via velocities, accelerations and segment times on 7 waypoints),
   the profile's velocities alone on 9 waypoints, and half of them (the old heuristic).

Run: ``PYTHONPATH=. python3 benchmarks/bench_smooth.py [--out DIR]`` (default: a new temporary
folder; the figure is a run's output, never committed).
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from shoulder_ctrl import timing
from shoulder_ctrl.problem import load_problem
from shoulder_ctrl.report.timing import tradeoff_figure

ROOT = Path(__file__).resolve().parents[1]
RATES = (5.0, 10.0, 15.0, 30.0, 60.0, 120.0, np.inf)
HEADROOM = 0.8


def main(argv=None) -> None:
    """Print the figures of merit; write the trade-off figure into ``--out``."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=None, help="folder for tradeoff.png (default: a new temporary folder)")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args(argv)
    out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="bench_smooth_"))
    p = load_problem(ROOT / "problems" / "zhang2015_shoulder.toml")
    base = timing.plan(p, "topp")
    print(f"torque-only TOPP optimum: {base.duration_s:.4f} s ({base.solve_time_s:.2f} s to plan)")

    def smooth(rate):
        return timing.plan(p, "smooth", torque_headroom=HEADROOM, zero_end_acceleration=True,
                           max_torque_rate=None if not np.isfinite(rate) else rate)

    ref = smooth(15.0)          # cold: the NLP built, started from the smoothed TOPP optimum
    print(f"0. first (cold) call at 400 grid points: {ref.solve_time_s:.2f} s (NLP build, IPOPT from the "
          f"smoothed TOPP optimum, {ref.retime_iterations} re-timing pass(es))")
    print(f"1. 15 N*m/s, {HEADROOM:.0%} headroom, zero end acceleration: {ref.duration_s:.4f} s = "
          f"{ref.duration_s / base.duration_s:.4f} x torque-only ({ref.message})")
    print("2. trade-off (80 % headroom, zero end acceleration):")
    print("   max_torque_rate (N*m/s)   duration (s)   / torque-only   success   re-timings")
    durations = []
    for rate in RATES:
        r = ref if rate == 15.0 else smooth(rate)
        durations.append(r.duration_s)
        print(f"   {rate:>24g}   {r.duration_s:12.4f}   {r.duration_s / base.duration_s:13.4f}   "
              f"{str(r.success):>7}   {r.retime_iterations:10d}")
    fig = tradeoff_figure(RATES, durations, base.duration_s, out / "tradeoff.png", headroom=HEADROOM)
    print(f"   figure: {fig}")
    from shoulder_ctrl.timing import smooth as smooth_module
    first, warm = [], []
    for _ in range(args.repeat):
        smooth_module._NLPS.clear()          # the NLP and its stored solutions dropped: a first call
        smooth_module._MEMORY.clear()
        t0 = time.perf_counter()
        smooth(15.0)
        first.append(time.perf_counter() - t0)
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        smooth(15.0)
        warm.append(time.perf_counter() - t0)
    print(f"3. solve time at 400 grid points (15 N*m/s, whole plan incl. TOPP, re-expansions, re-timing, "
          f"fine checks), median of {args.repeat}: first call (NLP built, IPOPT from the smoothed TOPP optimum) "
          f"{statistics.median(first):.2f} s [{', '.join(f'{x:.2f}' for x in first)}]; warm (stored solution) "
          f"{statistics.median(warm):.2f} s [{', '.join(f'{x:.2f}' for x in warm)}]")
    smp = ref.trajectory.evaluate(p.model, rate=10000.0)
    rate = np.abs(np.diff(smp.tau_ff, axis=0) / np.diff(smp.t)[:, None]).max(axis=0)
    print(f"4. 10 kHz resample, numpy inverse dynamics: max |dtau/dt| / limit per joint = "
          f"{np.round(rate / 15.0, 5).tolist()}; max |tau| / (0.8 max_torque) = "
          f"{np.round(np.abs(smp.tau_ff).max(axis=0) / (HEADROOM * 0.3), 5).tolist()}")
    print(f"5. ruckig beside TOPP (full torque, same path and limits; TOPP {base.duration_s:.4f} s):")
    exact_vel = {"via_acceleration": False, "segment_timing": False, "waypoints": 9}
    for label, kw in (("the profile's velocities, accelerations and segment times, 7 waypoints (default)", {}),
                      ("the profile's velocities alone, 9 waypoints", exact_vel),
                      ("half the profile's velocities, 9 waypoints (the old heuristic)",
                       {**exact_vel, "via_speed": 0.5})):
        r = timing.ruckig_plan(p, **kw)
        print(f"   {label}: {r.duration_s:.4f} s = {r.duration_s / base.duration_s:.3f} x TOPP "
              f"({r.details['topp_duration_s']:.4f} s), success {r.success}")


if __name__ == "__main__":
    main()
