"""Benchmark of the selection's closed loop alone on both cores: ``closed_loop_selection`` on the paper's
problem (its default 4 configurations, after the sizing), ``workers=1`` (one after the other in this
process) against the default (``workers=None``: this process and a forked child), interleaved, each
measurement in a fresh process (as the main job runs it once: the compiled libraries of each drive loaded
from the disk cache there, python-control imported before the timing in both cases: the main job imports it
once either way, in the first configuration's tuning or before the fork).
Prints each run (wall, CPU of the process and its reaped children, the backend, the pick, each
configuration's seconds) and the medians. Run:

    python benchmarks/bench_selection_fork.py [--repeats 3]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _cpu() -> float:
    a, b = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return a.ru_utime + a.ru_stime + b.ru_utime + b.ru_stime


def one(workers: str) -> dict:
    """One measurement in this process."""
    from shoulder_ctrl.imports import python_control
    from shoulder_ctrl.motors import stage_study, study_settings
    from shoulder_ctrl.problem import load_problem
    from shoulder_ctrl.selection_loop import closed_loop_selection
    p = load_problem(ROOT / "problems" / "zhang2015_shoulder.toml")
    st = study_settings(p)
    res = stage_study(p, st)
    python_control()                      # imported outside the timing, for both (see the docstring)
    c0, t0 = _cpu(), time.perf_counter()
    loop = closed_loop_selection(p, res, workers=None if workers == "auto" else int(workers), dt=st.dt,
                                 dwell=st.dwell)
    wall, cpu = time.perf_counter() - t0, _cpu() - c0
    return {"workers": workers, "wall_s": wall, "cpu_s": cpu, "backend": loop.backend, "selected": loop.selected,
            "status": [c.status for c in loop.candidates], "elapsed_s": [round(c.elapsed_s, 2) for c in loop.candidates]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--one", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.one:
        print(json.dumps(one(args.one)))
        return
    print(f"load average at start: {os.getloadavg()[0]:.2f}")
    rows: dict[str, list] = {"1": [], "auto": []}
    for _ in range(args.repeats):
        for w in rows:
            out = subprocess.run([sys.executable, __file__, "--one", w], capture_output=True, text=True, check=True)
            d = json.loads(out.stdout.strip().splitlines()[-1])
            rows[w].append(d)
            print(f"  workers={w:4s} {d['wall_s']:6.2f} s wall {d['cpu_s']:6.2f} s CPU  {d['backend']}  pick "
                  f"{d['selected']}  {d['status']}  {d['elapsed_s']}", flush=True)
    print(f"load average at end: {os.getloadavg()[0]:.2f}")
    for w, ds in rows.items():
        print(f"workers={w:4s} median {statistics.median(d['wall_s'] for d in ds):.2f} s wall, "
              f"{statistics.median(d['cpu_s'] for d in ds):.2f} s CPU (n={len(ds)})")


if __name__ == "__main__":
    main()
