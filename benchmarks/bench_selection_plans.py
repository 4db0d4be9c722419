"""Benchmark of the selection loop's smooth plans: the paper's problem with its direct drive, then the four
configurations the main job's closed loop takes (their own drives), one after the other as the loop plans
them (each starting from the previous one's solution), with the speed rows left out where the speed cannot
bind (``SPEED_ROWS_ABOVE`` = 0.9, the default) and kept everywhere (0: the baseline), interleaved in one
process. Prints the medians of the CPU and wall time of the chain of five plans, the pairwise ratio and the
durations (equal to 1e-6). Run:

    python benchmarks/bench_selection_plans.py [--repeats 5]
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: the main job's four closed-loop configurations on problems/zhang2015_shoulder.toml (motor, gearhead per joint)
CONFIGURATIONS = (
    (("faulhaber-3564K024B", "maxon-GP26B-144043"),) * 3,
    (("faulhaber-3564K012B", "maxon-GP32C-166936"), ("faulhaber-3564K024B", "maxon-GP32C-166936"),
     ("faulhaber-3564K012B", "maxon-GP32C-166936")),
    (("faulhaber-3564K012B", "maxon-GP32A-166167"),) * 3,
    (("faulhaber-3564K012B", "robotis-DYD-11-033"), ("faulhaber-3564K024B", "robotis-DYD-11-033"),
     ("faulhaber-3564K012B", "robotis-DYD-11-033")),
)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    from shoulder_ctrl.drives import drive_from_catalog
    from shoulder_ctrl.motors.catalog import load_catalog
    from shoulder_ctrl.problem import load_problem
    from shoulder_ctrl.selection_loop import problem_with_drives
    from shoulder_ctrl.timing import plan, smooth
    p = load_problem(ROOT / "problems" / "zhang2015_shoulder.toml")
    cat = load_catalog()
    qs = [problem_with_drives(p, tuple(drive_from_catalog(cat, m, g) for m, g in c)) for c in CONFIGURATIONS]

    def chain(above: float):
        smooth.SPEED_ROWS_ABOVE = above
        smooth._MEMORY.clear()
        c, w = time.process_time(), time.perf_counter()
        durations = [plan(x).duration_s for x in (p, *qs)]
        return time.process_time() - c, time.perf_counter() - w, durations

    for above in (0.9, 0.0):             # warm: transcriptions built, libraries loaded
        chain(above)
    runs = {0.9: [], 0.0: []}
    for _ in range(args.repeats):
        for above in runs:
            runs[above].append(chain(above))
    for above, name in ((0.9, "speed rows where they can bind"), (0.0, "speed rows everywhere (baseline)")):
        v = runs[above]
        print(f"{name:34s} CPU median {statistics.median(x[0] for x in v):.3f} s, wall median "
              f"{statistics.median(x[1] for x in v):.3f} s over {len(v)} chains of {len(qs) + 1} plans")
    ratio = statistics.median(a[0] / b[0] for a, b in zip(runs[0.9], runs[0.0]))
    print(f"CPU ratio (pairwise median): {ratio:.3f}")
    a, b = runs[0.9][0][2], runs[0.0][0][2]
    print("durations (s):", " ".join(f"{x:.9f}" for x in a))
    print("max relative difference of the durations:", max(abs(x - y) / y for x, y in zip(a, b)))
    smooth.SPEED_ROWS_ABOVE = 0.9


if __name__ == "__main__":
    main()
