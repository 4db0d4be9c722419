"""Benchmark of the parametric model (issue 22 item 2): a new design's model, and inverse dynamics over designs.

Prints medians (the machine is shared), in process CPU time where marked, each beside its baseline
measured in the same run: the way a new design cost before p was an input, a ShoulderModel built for
the design's Mechanism (its SX expressions, and its own compiled library). Run:

    python benchmarks/bench_parametric.py [--problem problems/spm_symmetric.toml] [--repeats 15]

Figures:

* cold compile of the parametric library (a fresh temporary cache: ``inverse_dynamics_p`` and its
  512-sample block map; once per machine, then from the user's disk cache);
* time to a new design's model, warm: ``model.with_parameters(p)`` (the parameters checked, the
  Mechanism of p built) and its first calls (inverse dynamics, mass matrix, forward dynamics, one
  sample each); baseline: ``ShoulderModel(mechanism)`` and the same calls (SX virtual machine), and
  that model's compile of its inverse dynamics in a fresh cache (code generation + gcc per design);
* batched inverse dynamics over a population of designs, p of shape (N, N_PARAMETERS), one state
  per design, compiled (block map) and interpreted; beside it one design's ShoulderModel batch
  (constants folded: the kernel without p) and the baseline's rate in designs per second.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

import shoulder_ctrl
from shoulder_ctrl import codegen, regressor as rg
from shoulder_ctrl.model import ShoulderModel
from shoulder_ctrl.parametric import N_GEOMETRY, N_PARAMETERS, mechanism_from_parameters, parametric_model

ROOT = Path(__file__).resolve().parents[1]


def median_time(fn, repeat=7, number=1, clock=time.perf_counter):
    """Median over ``repeat`` rounds of the time of one call of ``fn`` (rounds of ``number`` calls)."""
    times = []
    for _ in range(repeat):
        t0 = clock()
        for _ in range(number):
            fn()
        times.append((clock() - t0) / number)
    return statistics.median(times)


def population(model, n, seed=0):
    """n designs around ``model``'s: link angles within +-0.03 rad, bodies scaled in [0.7, 1.3], friction too."""
    rng = np.random.default_rng(seed)
    P = np.tile(model.parameters, (n, 1))
    P[:, 18:24] += rng.uniform(-0.03, 0.03, (n, 6))
    P[:, N_GEOMETRY:N_GEOMETRY + 80] *= np.repeat(rng.uniform(0.7, 1.3, (n, 8)), 10, axis=1)
    P[:, N_GEOMETRY + 80:] *= rng.uniform(0.5, 1.5, (n, 9))
    return P


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--problem", default=str(ROOT / "problems" / "spm_symmetric.toml"))
    ap.add_argument("--repeats", type=int, default=15)
    args = ap.parse_args()
    problem = shoulder_ctrl.load_problem(args.problem)
    model = problem.model
    print(f"problem {Path(args.problem).name}; load average {os.getloadavg()[0]:.2f}; "
          f"compiler {codegen.compiler() or 'none (SX virtual machine only)'}")

    t0 = time.perf_counter()
    pm = parametric_model()
    build_s = time.perf_counter() - t0
    fid = pm.functions["inverse_dynamics"]
    print(f"parametric model built (SX, once per process): {build_s:.2f} s; inverse_dynamics_p "
          f"{fid.n_instructions()} SX instructions (ShoulderModel's of this design: "
          f"{model.functions['inverse_dynamics'].n_instructions()})")

    # -- cold compile of the parametric library, in a fresh cache (then the user's cache serves every run)
    rng = np.random.default_rng(1)
    n_pop = 100_000
    P = population(model, n_pop, seed=2)
    psi0, dpsi0, ddpsi0 = rg.regular_states(model, 200, rng, extent=0.25)
    psi, dpsi, ddpsi = (np.resize(a, (n_pop, 3)) for a in (psi0, dpsi0, ddpsi0))
    user_cache = os.environ.get("SHOULDER_CTRL_CACHE")
    with tempfile.TemporaryDirectory() as tmp:
        os.environ["SHOULDER_CTRL_CACHE"] = tmp
        t0, c0 = time.perf_counter(), time.process_time()
        pm.compile(["inverse_dynamics"], lazy=False)
        kernel_s = time.perf_counter() - t0
        pm.np.inverse_dynamics(psi[:4096], dpsi[:4096], ddpsi[:4096], P[:4096])     # the block map, compiled
        cold_s, cold_cpu = time.perf_counter() - t0, time.process_time() - c0
        # the baseline's per-design cost: this design's own library, generated and compiled
        t0 = time.perf_counter()
        ShoulderModel(model.mechanism).compile(["inverse_dynamics"], lazy=False)
        per_design_compile_s = time.perf_counter() - t0
    if user_cache is None:
        os.environ.pop("SHOULDER_CTRL_CACHE")
    else:
        os.environ["SHOULDER_CTRL_CACHE"] = user_cache
    print(f"cold compile of the parametric inverse dynamics: {cold_s:.2f} s wall ({cold_cpu:.2f} s CPU in this "
          f"process, gcc apart): kernel {kernel_s:.2f} s, block map {cold_s - kernel_s:.2f} s; once per machine")
    print(f"baseline: a design's own inverse dynamics library (code generation + gcc): {per_design_compile_s:.2f} s "
          f"per design")
    print()

    # -- a new design's model, warm
    designs = population(model, 400, seed=3)
    k = iter(range(10 ** 9))

    def new_design():
        p = designs[next(k) % len(designs)]
        b = model.with_parameters(p)
        b.np.inverse_dynamics(psi0[0], dpsi0[0], ddpsi0[0])
        b.np.mass_matrix(psi0[0])
        b.np.forward_dynamics(psi0[0], dpsi0[0], ddpsi0[0])
        return b

    def bind_only():
        return model.with_parameters(designs[next(k) % len(designs)])

    new_design()
    t_new = median_time(new_design, repeat=args.repeats, number=20)
    t_new_cpu = median_time(new_design, repeat=args.repeats, number=20, clock=time.process_time)
    t_bind = median_time(bind_only, repeat=args.repeats, number=20)
    template = model.mechanism

    def old_design():
        m = ShoulderModel(mechanism_from_parameters(designs[next(k) % len(designs)], template))
        m.np.inverse_dynamics(psi0[0], dpsi0[0], ddpsi0[0])
        m.np.mass_matrix(psi0[0])
        m.np.forward_dynamics(psi0[0], dpsi0[0], ddpsi0[0])

    t_old = median_time(old_design, repeat=5)
    print("a new design's model, warm (medians)                        now        baseline (ShoulderModel)")
    print(f"  with_parameters(p) + first ID, M, FD calls, ms        {t_new * 1e3:>8.3f} wall {t_new_cpu * 1e3:>6.3f} CPU"
          f"   {t_old * 1e3:>9.1f} (+ {per_design_compile_s * 1e3:.0f} to compile)   target <= 10 ms")
    print(f"  with_parameters(p) alone, ms                          {t_bind * 1e3:>8.3f}")
    print(f"  ratio (baseline without its compile / now)            {t_old / t_new:>8.0f}x")
    print()

    # -- batched inverse dynamics over a population of designs
    pm.np.inverse_dynamics(psi, dpsi, ddpsi, P)
    rate = n_pop / median_time(lambda: pm.np.inverse_dynamics(psi, dpsi, ddpsi, P), repeat=args.repeats,
                               clock=time.process_time)
    rate_wall = n_pop / median_time(lambda: pm.np.inverse_dynamics(psi, dpsi, ddpsi, P), repeat=args.repeats)
    n_vm = 2000                                 # below BLOCK_MIN: one compiled map call ...
    rate_map = n_vm / median_time(lambda: pm.np.inverse_dynamics(psi[:n_vm], dpsi[:n_vm], ddpsi[:n_vm], P[:n_vm]),
                                  repeat=args.repeats, clock=time.process_time)
    fvm = fid.map(n_vm)                         # ... and CasADi's SX virtual machine (nothing compiled)
    cols = [np.ascontiguousarray(a[:n_vm]).T for a in (psi, dpsi, ddpsi, P)]
    rate_vm = n_vm / median_time(lambda: fvm(*cols), repeat=5, clock=time.process_time)
    one = ShoulderModel(model.mechanism).compile(["inverse_dynamics"])   # one design, constants folded
    one.np.inverse_dynamics(psi, dpsi, ddpsi)
    rate_one = n_pop / median_time(lambda: one.np.inverse_dynamics(psi, dpsi, ddpsi), repeat=args.repeats,
                                   clock=time.process_time)
    tau = pm.np.inverse_dynamics(psi, dpsi, ddpsi, P)
    check = [int(i) for i in np.linspace(0, n_pop - 1, 5)]
    err = max(float(np.max(np.abs(tau[i] - model.with_parameters(P[i]).np.inverse_dynamics(psi[i], dpsi[i], ddpsi[i]))))
              for i in check)
    print(f"batched inverse dynamics over a population of designs (p {n_pop:,} x {N_PARAMETERS}, one state each)")
    print(f"  compiled block map, M samples/s            {rate / 1e6:>7.2f} CPU  {rate_wall / 1e6:>6.2f} wall   target >= 1")
    print(f"  compiled map N = {n_vm:,}, M samples/s        {rate_map / 1e6:>7.2f} CPU")
    print(f"  SX virtual machine N = {n_vm:,}, M samples/s  {rate_vm / 1e6:>7.3f} CPU")
    print(f"  one design's ShoulderModel (no p), M/s     {rate_one / 1e6:>7.2f} CPU (the kernel with the design's "
          f"constants folded)")
    print(f"  baseline: a ShoulderModel per design       {1 / t_old:>7.1f} designs/s warm, "
          f"{1 / (t_old + per_design_compile_s):.2f} with its compile")
    print(f"  population rows against per-design calls: max |diff| {err:.1e} N*m over {len(check)} designs")
    print(f"  finite: {np.isfinite(tau).all()}")


if __name__ == "__main__":
    main()
