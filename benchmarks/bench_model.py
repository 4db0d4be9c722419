"""Benchmark of the model's inverse dynamics: single calls and batches.

Prints median figures (the machine is shared: medians of repeated runs), with a Python loop
over single calls measured in the same run as the baseline. Run:

    python3 benchmarks/bench_model.py [--baseline REF | --no-baseline]

First the issue-13 figures: one sample through the numpy adapter (``model.np.inverse_dynamics``
on (3,) arrays) and batches of 1,000 and 100,000 samples through it, compiled, beside the same
figures of the package at git revision REF (default :data:`BASELINE_REF`, the tree before
issue 13), measured in the same run: the script exports that revision's ``shoulder_ctrl`` with
``git archive`` and runs itself there in a child process (``--measure-json``).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

import shoulder_ctrl
from bench_simulate import measure_at_revision   # the same baseline child process
from shoulder_ctrl import codegen

ROOT = Path(__file__).resolve().parents[1]
#: the tree before issue 13 (the baseline of the adapter figures)
BASELINE_REF = "dcf8a6f"


def median_time(fn, repeat=7, number=1, clock=time.perf_counter):
    """Median over ``repeat`` rounds of the time of one call of ``fn`` (rounds of ``number`` calls)."""
    times = []
    for _ in range(repeat):
        t0 = clock()
        for _ in range(number):
            fn()
        times.append((clock() - t0) / number)
    return statistics.median(times)


def adapter_figures() -> dict:
    """Median single-call time (s) and batch rates (samples/s) of the compiled numpy adapter.

    Timed in process CPU time (the machine is shared: wall time counts the other jobs' turns;
    a threaded map's CPU time counts both threads). Keys: ``single_s``, ``fastcall_s`` (:class:`~shoulder_ctrl.batch.FastCall` on the same Function), ``batch_1000``, ``batch_100000``, ``package``. Only the API that the
    baseline revision has too; the cache is the user's (compiled once, warm afterwards).
    """
    # the problem file of the package's own tree (the baseline's file may not know today's keys)
    problem = shoulder_ctrl.load_problem(Path(shoulder_ctrl.__file__).parents[1] / "problems" / "zhang2015_shoulder.toml")
    model = shoulder_ctrl.build_model(problem.mechanism).compile(["inverse_dynamics"])
    rng = np.random.default_rng(0)
    out = {"package": str(Path(shoulder_ctrl.__file__).parent)}
    p, v, a = rng.uniform(-0.6, 0.6, 3), rng.uniform(-4, 4, 3), rng.uniform(-40, 40, 3)
    f = model.np.inverse_dynamics
    f(p, v, a)
    out["single_s"] = median_time(lambda: f(p, v, a), repeat=15, number=5000, clock=time.process_time)
    from shoulder_ctrl.batch import FastCall      # the floor: copy in, evaluate, no output copy
    fast = FastCall(model.np._fun("inverse_dynamics"))
    out["fastcall_s"] = median_time(lambda: fast(p, v, a), repeat=15, number=5000, clock=time.process_time)
    for n in (1_000, 100_000):
        args = (rng.uniform(-0.6, 0.6, (n, 3)), rng.uniform(-4, 4, (n, 3)), rng.uniform(-40, 40, (n, 3)))
        f(*args)
        out[f"batch_{n}"] = n / median_time(lambda: f(*args), repeat=15, number=max(1, 20_000 // n),
                                            clock=time.process_time)
    return out


def print_adapter_figures(now: dict, before: dict | None, ref: str) -> None:
    """The issue-13 table: adapter single call and batch rates, now and at ``ref``."""
    print(f"numpy adapter, compiled inverse_dynamics (medians of CPU time; baseline = revision {ref}, same run)")
    rows = [("single sample, us", "single_s", 1e6, "<= 2"),
            ("  FastCall alone, us", "fastcall_s", 1e6, ""),
            ("batch N = 1,000, M samples/s", "batch_1000", 1e-6, ""),
            ("batch N = 100,000, M samples/s", "batch_100000", 1e-6, ">= 3")]
    print(f"{'figure':<32}{'now':>9}{'target':>8}{'baseline':>10}{'ratio':>8}")
    for label, key, scale, target in rows:
        row = f"{label:<32}{now[key] * scale:>9.2f}{target:>8}"
        if before:
            ratio = before[key] / now[key] if key.endswith("_s") else now[key] / before[key]
            row += f"{before[key] * scale:>10.2f}{ratio:>7.1f}x"
        print(row)
    print()


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--baseline", default=BASELINE_REF, help="git revision of the baseline (default %(default)s)")
    ap.add_argument("--no-baseline", action="store_true", help="skip the baseline child process")
    ap.add_argument("--measure-json", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.measure_json:
        print(json.dumps(adapter_figures()))
        return
    before = None if args.no_baseline else measure_at_revision(args.baseline, __file__)
    print_adapter_figures(adapter_figures(), before, args.baseline)
    problem = shoulder_ctrl.load_problem(ROOT / "problems" / "zhang2015_shoulder.toml")
    rng = np.random.default_rng(0)
    n_max = 100_000
    psi, dpsi, ddpsi = (rng.uniform(-0.6, 0.6, (n_max, 3)), rng.uniform(-4, 4, (n_max, 3)),
                        rng.uniform(-40, 40, (n_max, 3)))

    vm = shoulder_ctrl.build_model(problem.mechanism)          # SX virtual machine
    fast = shoulder_ctrl.build_model(problem.mechanism)
    with tempfile.TemporaryDirectory() as tmp:                 # measure the one-time compile cost
        os.environ["SHOULDER_CTRL_CACHE"] = tmp
        t0 = time.perf_counter()
        fast.compile(["inverse_dynamics"])
        compile_s = time.perf_counter() - t0
        have_cc = codegen.compiler() is not None
        print(f"compiler: {codegen.compiler() or 'none (SX virtual machine only)'}")
        print(f"one-time code generation + compile of inverse_dynamics: {compile_s:.2f} s "
              f"({vm.inverse_dynamics.n_instructions()} SX instructions)")

        # single calls
        f = vm.inverse_dynamics
        p, v, a = psi[0], dpsi[0], ddpsi[0]
        t_cas = median_time(lambda: f(p, v, a), number=2000)
        t_np = median_time(lambda: vm.np.inverse_dynamics(p, v, a), number=2000)
        t_np_c = median_time(lambda: fast.np.inverse_dynamics(p, v, a), number=2000)
        print(f"single call, casadi.Function from Python: {t_cas * 1e6:.1f} us")
        print(f"single call, numpy adapter (VM):          {t_np * 1e6:.1f} us")
        print(f"single call, numpy adapter (compiled):    {t_np_c * 1e6:.1f} us   target <= 150 us")

        # baseline: Python loop over single calls
        n_loop = 2000
        t_loop = median_time(lambda: [f(psi[k], dpsi[k], ddpsi[k]) for k in range(n_loop)], repeat=3)
        base_rate = n_loop / t_loop
        print(f"baseline Python loop over single casadi calls: {base_rate:,.0f} samples/s")

        for n in (1_000, 100_000):
            args = (psi[:n], dpsi[:n], ddpsi[:n])
            vm.np.inverse_dynamics(*args)
            fast.np.inverse_dynamics(*args)   # build the maps once
            t_vm = median_time(lambda: vm.np.inverse_dynamics(*args), repeat=5)
            t_c = median_time(lambda: fast.np.inverse_dynamics(*args), repeat=7)
            err = np.max(np.abs(vm.np.inverse_dynamics(*args) - fast.np.inverse_dynamics(*args)))
            print(f"N = {n:>7,}: batched VM {n / t_vm:>12,.0f} samples/s | batched "
                  f"{'compiled' if have_cc else 'VM'} {n / t_c:>12,.0f} samples/s "
                  f"({n / t_c / base_rate:.0f}x the loop; target >= 400,000) | max |diff| {err:.1e} N*m")
        os.environ.pop("SHOULDER_CTRL_CACHE")


if __name__ == "__main__":
    main()
