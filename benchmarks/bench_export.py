"""Per-tick cost of the exported C controller and the library's size.

For each scenario given (default: one per controller kind) the script exports the controller,
compiles it with the system cc (-O2) together with a small timing driver, and replays the
scenario's own closed-loop run: every tick's encoder angles theta = ik(psi) (for ``step``, with
the forward kinematics) and the exact state (for ``step_state``) go through the library in a C
loop that times each call with clock_gettime(CLOCK_MONOTONIC). Prints the median, 99th
percentile and worst microseconds per step, and the size of the shared library and of its code.

Usage::

    python benchmarks/bench_export.py [sims/a.toml ...] [--repeat 3]
"""

from __future__ import annotations

import argparse
import ctypes
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DEFAULT = ["paper_pd_feedforward", "paper_computed_torque", "arm_payload_mismatch", "paper_qp_computed_torque"]

DRIVER = r'''
#define _POSIX_C_SOURCE 199309L
#include <time.h>
#include "%(P)s.h"
static %(P)s_ctx ctx;
static double now_ns(void) { struct timespec ts; clock_gettime(CLOCK_MONOTONIC, &ts); return ts.tv_sec * 1e9 + ts.tv_nsec; }
/* mode 0: step(theta), mode 1: step_state(psi, dpsi); x, v: n x 3; ns: n timings; returns faults */
long bench_run(int mode, long n, double dt, const double *x, const double *v, const double *psi0, double *ns, double *tau) {
    long k, faults = 0;
    %(P)s_init(&ctx);
    %(P)s_reset(&ctx, psi0, mode == 0 ? x : 0, 0);
    for (k = 0; k < n; k++) {
        double t0 = now_ns();
        int st = mode == 0 ? %(P)s_step(&ctx, k * dt, x + 3 * k, tau + 3 * k)
                           : %(P)s_step_state(&ctx, k * dt, x + 3 * k, v + 3 * k, tau + 3 * k);
        ns[k] = now_ns() - t0;
        if (st & %(P_UP)s_FAULT_MASK) faults++;
    }
    return faults;
}
'''


def _code_size(lib: Path) -> int | None:
    tool = shutil.which("size")
    if tool is None:
        return None
    out = subprocess.run([tool, str(lib)], capture_output=True, text=True).stdout.splitlines()
    return int(out[1].split()[0]) if len(out) > 1 else None


def bench(path: Path, repeat: int) -> dict:
    from shoulder_ctrl.export import build_shared_library, export_controller, find_compiler
    from shoulder_ctrl.scenario import build_reference, load_scenario, run_scenario
    sc = load_scenario(path)
    reference = build_reference(sc)
    run = run_scenario(sc)
    model = sc.problem.model
    with tempfile.TemporaryDirectory() as tmp:
        res = export_controller(sc, Path(tmp) / "exp", reference=reference)
        lib = build_shared_library(res)
        so_bytes, code_bytes = lib.stat().st_size, _code_size(lib)
        drv = Path(tmp) / "exp" / "bench_driver.c"
        drv.write_text(DRIVER % {"P": res.prefix, "P_UP": res.prefix.upper()})
        bench_lib = Path(tmp) / "exp" / "libbench.so"
        cmd = [find_compiler(), "-std=c99", "-O2", "-fPIC", "-fno-math-errno", "-shared",
               *[f"-I{d}" for d in res.include_dirs], *res.sources, drv.name, "-o", bench_lib.name, "-lm"]
        subprocess.run(cmd, cwd=drv.parent, check=True)
        c = ctypes.CDLL(str(bench_lib))
        p = ctypes.POINTER(ctypes.c_double)
        c.bench_run.argtypes = [ctypes.c_int, ctypes.c_long, ctypes.c_double, p, p, p, p, p]
        c.bench_run.restype = ctypes.c_long
        psi = np.ascontiguousarray(run.psi_est)
        dpsi = np.ascontiguousarray(run.dpsi_est)
        theta = np.ascontiguousarray(model.np.ik(run.psi))
        n = len(psi)
        out = {"scenario": sc.name, "kind": res.kind, "ticks": n, "so_bytes": so_bytes, "code_bytes": code_bytes}
        for mode, name, x, v in ((0, "step", theta, dpsi), (1, "step_state", psi, dpsi)):
            best = None
            for _ in range(repeat):
                ns, tau = np.zeros(n), np.zeros((n, 3))
                faults = c.bench_run(mode, n, res.dt, x.ctypes.data_as(p), v.ctypes.data_as(p),
                                     np.ascontiguousarray(res.initial_state["psi"]).ctypes.data_as(p),
                                     ns.ctypes.data_as(p), tau.ctypes.data_as(p))
                us = ns / 1e3
                stats = (float(np.median(us)), float(np.percentile(us, 99)), float(us.max()), int(faults))
                best = stats if best is None or stats[0] < best[0] else best
            out[name] = best
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenarios", nargs="*", help="scenario files (default: one per controller kind)")
    ap.add_argument("--repeat", type=int, default=3, help="replays per scenario (the best median is kept)")
    args = ap.parse_args(argv)
    from shoulder_ctrl.export import find_compiler
    if find_compiler() is None:
        print("no C compiler (cc) found: nothing to measure", file=sys.stderr)
        return 1
    paths = [Path(s) for s in args.scenarios] or [ROOT / "sims" / f"{n}.toml" for n in DEFAULT]
    print(f"{'scenario':28s} {'law':20s} {'call':11s} {'median us':>9s} {'p99 us':>8s} {'worst us':>9s} "
          f"{'faults':>6s} {'lib .so B':>10s} {'code B':>8s}")
    for path in paths:
        r = bench(path, args.repeat)
        for name in ("step", "step_state"):
            med, p99, worst, faults = r[name]
            print(f"{r['scenario']:28s} {r['kind']:20s} {name:11s} {med:9.2f} {p99:8.2f} {worst:9.2f} {faults:6d} "
                  f"{r['so_bytes']:10d} {r['code_bytes'] if r['code_bytes'] is not None else '-':>8}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
