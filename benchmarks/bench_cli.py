"""Benchmark of the command line's start-up: ``shoulder-ctrl --help`` and ``shoulder-ctrl plan --help``.

Target (issue 10): each <= 0.3 s. Baselines measured in the same run: the bare interpreter
(``python -c pass``) and importing the numeric stack that every command imported before the
numerics moved inside the commands. Medians of repeated runs (the machine is shared). Run:

    python3 benchmarks/bench_cli.py
"""

from __future__ import annotations

import statistics
import subprocess
import sys
import time

REPEAT = 9


def median_wall(argv: list[str]) -> float:
    times = []
    for _ in range(REPEAT):
        t0 = time.perf_counter()
        subprocess.run(argv, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main():
    py = sys.executable
    cases = {
        "python -c pass (interpreter only)": [py, "-c", "pass"],
        "shoulder-ctrl --help": [py, "-m", "shoulder_ctrl.cli", "--help"],
        "shoulder-ctrl plan --help": [py, "-m", "shoulder_ctrl.cli", "plan", "--help"],
        "shoulder-ctrl --version": [py, "-m", "shoulder_ctrl.cli", "--version"],
        "baseline: import the numeric stack": [py, "-c", "import shoulder_ctrl.timing, shoulder_ctrl.tuning, "
                                               "shoulder_ctrl.simulation, shoulder_ctrl.motors, "
                                               "shoulder_ctrl.report.figures, matplotlib.pyplot"],
    }
    res = {name: median_wall(argv) for name, argv in cases.items()}
    base = res["baseline: import the numeric stack"]
    print(f"CLI start-up, median of {REPEAT} runs (wall clock, s); target <= 0.3 s for the --help lines")
    for name, t in res.items():
        verdict = "" if "help" not in name else ("  meets <= 0.3 s" if t <= 0.3 else "  MISSES <= 0.3 s")
        print(f"  {name:40s} {t:7.3f} s   {t / base:5.2f} x baseline{verdict}")


if __name__ == "__main__":
    main()
