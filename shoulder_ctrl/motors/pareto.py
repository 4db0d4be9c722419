"""Co-design: cycle time vs motor mass, each candidate with its own time-optimal cycle; the Pareto front.

:func:`codesign` re-times the problem's path with each candidate's torque and speed limits,
rotor + gearhead inertia and ratio (the same candidate on all three joints), scales the torque
limit down until the cycle passes the checks, and keeps the non-dominated (mass, cycle time)
points (:func:`pareto_front`).
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from .. import interrupts
from ..errors import InfeasibleError, InputError
from .catalog import CandidateSet
from .checks import CHECKS, FAIL, FEASIBLE, REJECTED, SKIP, UNVERIFIED, VERDICTS, _load_features, evaluate_chunk
from .loads import _timing_module, cycle_from_motion, joint_loads, load_model
from .options import SizingOptions
from .runner import _Progress, _Runner


@dataclass(frozen=True)
class CodesignOptions:
    """Settings of the co-design sweep.

    Attributes
    ----------
    method : str
        Timing method of ``timing.plan`` ("topp").
    candidates : str
        ``"mass-known"`` (default: the candidates that can go on the Pareto front) or ``"all"``.
    refine : int
        Bisection steps on the torque-limit scale after the first feasible scale is found.
    min_scale : float
        Smallest torque-limit scale tried before a candidate is declared infeasible.
    margin : float
        The limits given to the planner are this fraction below the candidate's (the planner's
        re-check allows a small violation).
    """

    method: str = "topp"
    candidates: str = "mass-known"
    refine: int = 3
    min_scale: float = 0.02
    margin: float = 0.005

    def __post_init__(self):
        if self.candidates not in ("mass-known", "all"):
            raise InputError(f"codesign candidates = {self.candidates!r}: must be 'mass-known' or 'all'")
        if not (isinstance(self.refine, int) and 0 <= self.refine <= 20):
            raise InputError(f"codesign refine = {self.refine}: must be an integer in [0, 20]")
        if not 0 < self.min_scale < 1:
            raise InputError(f"codesign min_scale = {self.min_scale:g}: must be in (0, 1)")
        if not 0 <= self.margin < 0.5:
            raise InputError(f"codesign margin = {self.margin:g}: must be in [0, 0.5)")


@dataclass(frozen=True)
class CodesignPoint:
    """One candidate (the same on all three joints) with its own time-optimal cycle.

    Attributes
    ----------
    index : int
        Candidate index in the study's CandidateSet.
    cycle_time_s : float
        Duration of the fastest repeated cycle that passes the checks (inf: none found; NaN: skipped).
    torque_scale : float
        Fraction of the candidate's torque limit given to the planner for that cycle.
    verdict : int
        Worst verdict over the joints on that cycle (FEASIBLE / UNVERIFIED / REJECTED), -1 skipped.
    mass_kg : float
        Three motors and three gearheads.
    max_torque, max_speed : ndarray, shape (3,)
        Joint limits given to the planner at scale 1, N*m and rad/s.
    plans : int
        Planner calls spent on this candidate.
    elapsed_s : float
    message : str
    """

    index: int
    motor: str
    gearhead: str
    ratio: float
    cycle_time_s: float
    torque_scale: float
    verdict: int
    mass_kg: float
    max_torque: np.ndarray
    max_speed: np.ndarray
    plans: int
    elapsed_s: float
    message: str


@dataclass(frozen=True)
class CodesignResult:
    """The co-design sweep: one point per candidate and the Pareto front (mass, cycle time).

    Attributes
    ----------
    success : bool
        True when at least one candidate has a checked cycle and a known mass.
    message : str
    points : tuple of CodesignPoint
    pareto : tuple of int
        Indices into ``points`` of the non-dominated ones (lighter or faster than every other),
        among those with a known mass and a verdict other than rejected, by increasing mass.
    time_per_candidate_s : float
        Median wall time per evaluated candidate.
    """

    success: bool
    message: str
    points: tuple
    pareto: tuple
    method: str
    time_per_candidate_s: float
    elapsed_s: float

    def summary(self) -> dict:
        pts = []
        for k, p in enumerate(self.points):
            pts.append({"motor": p.motor, "gearhead": p.gearhead, "ratio": p.ratio, "cycle_time_s": p.cycle_time_s,
                        "torque_scale": p.torque_scale, "verdict": VERDICTS[p.verdict] if p.verdict >= 0 else "skipped",
                        "mass_kg": p.mass_kg, "pareto": k in self.pareto, "plans": p.plans, "message": p.message})
        return {"success": self.success, "message": self.message, "method": self.method,
                "time_per_candidate_s": self.time_per_candidate_s, "elapsed_s": self.elapsed_s,
                "n_points": len(self.points), "pareto": [pts[k] for k in self.pareto], "points": pts}


def _planner_limits(p: dict, margin: float, scale: float = 1.0) -> tuple[float, float, str]:
    """Joint torque and speed limits of one candidate at a torque-limit scale (N*m, rad/s).

    Torque: ``scale * min(N eta tau_m, gear intermittent rating)`` with tau_m the peak rating,
    else the stall torque. Speed: the lowest of the speed-torque line at that torque
    (``omega_0 (1 - tau_m,used / tau_stall)``, 25 degC), the motor's maximum (or recommended)
    speed and the gearhead's maximum input speed, divided by N. Both are reduced by
    ``margin``. Returns NaNs and a reason when a needed value is missing.
    """
    N, eta = p["N"], p["eta"]
    tau_m = p["tau_peak"] if np.isfinite(p["tau_peak"]) else p["tau_stall"]
    missing = [k for k, v in (("motor.peak_torque_Nm or motor.stall_torque_Nm", tau_m),
                              ("motor.no_load_speed_rad_s", p["omega_0"]), ("gearhead.efficiency", eta),
                              ("motor.rotor_inertia_kgm2", p["J_m"]), ("gearhead.inertia_kgm2", p["J_g"]))
               if not np.isfinite(v)]
    if missing:
        return math.nan, math.nan, "skipped: no " + ", ".join(missing)
    tau_j = scale * min(N * eta * tau_m, p["tau_int_g"])
    tau_m_used = tau_j / (N * eta)
    stall = p["tau_stall"] if np.isfinite(p["tau_stall"]) else math.inf
    omega_line = p["omega_0"] * max(1.0 - tau_m_used / stall, 0.0)
    mech = p["omega_max"] if np.isfinite(p["omega_max"]) else (p["omega_rec"] if np.isfinite(p["omega_rec"]) else math.inf)
    omega_m = min(omega_line, mech, p["omega_in_g"] if np.isfinite(p["omega_in_g"]) else math.inf)
    return tau_j * (1 - margin), omega_m / N * (1 - margin), ""


def codesign_one(problem, params: dict, options: SizingOptions, copt: CodesignOptions, dwell: float = 0.0,
                 dt: float = 1e-3) -> dict:
    """Fastest repeated cycle of one candidate (on all joints) that passes the checks.

    Plans the problem's path with the candidate's limits, rotor + gearhead inertia and ratio
    (``timing.plan`` on a copy of the problem), checks the result; while it fails, scales the
    torque limit down (halving, then ``copt.refine`` bisection steps).

    Returns
    -------
    dict
        cycle_time_s, torque_scale, verdict, max_torque, max_speed, plans, message.
    """
    timing = _timing_module()
    t0 = time.perf_counter()
    p = {k: float(np.asarray(v).reshape(-1)[0]) for k, v in params.items()}
    tau_j, omega_j, why = _planner_limits(p, copt.margin)
    out = {"cycle_time_s": math.nan, "torque_scale": math.nan, "verdict": -1, "max_torque": np.full(3, tau_j),
           "max_speed": np.full(3, omega_j), "plans": 0, "message": why}
    if why:
        out["elapsed_s"] = time.perf_counter() - t0
        return out
    act = dataclasses.replace(problem.actuators, rotor_inertia=np.full(3, p["J_m"] + p["J_g"]),
                              gear_ratio=np.full(3, p["N"]), max_acceleration=None)
    bare = dataclasses.replace(problem)
    model = load_model(bare)
    one = {k: np.array([v]) for k, v in p.items()}

    def attempt(scale: float):
        tau_s, omega_s, _ = _planner_limits(p, copt.margin, scale)
        if not omega_s > 0:
            return math.inf, REJECTED, "no speed left on the speed-torque line at this torque"
        a = dataclasses.replace(act, max_torque=np.full(3, tau_s), max_speed=np.full(3, omega_s))
        prob = dataclasses.replace(problem, mechanism=problem.mechanism.with_actuators(a))
        out["plans"] += 1
        try:
            res = timing.plan(prob, method=copt.method)
        except InfeasibleError as exc:
            return math.inf, REJECTED, f"planner: {exc}"
        if not res.success:
            return math.inf, REJECTED, f"planner: {res.message}"
        cyc = cycle_from_motion(res.trajectory, f"plan:{copt.method}@{scale:.3g}", dt=dt, dwell=dwell)
        chk = evaluate_chunk(_load_features(joint_loads(bare, cyc, model), options), one, options)
        st = np.stack([chk[f"{c}.status"][0] for c in CHECKS])               # (n_checks, 3)
        verdict = REJECTED if (st == FAIL).any() else (UNVERIFIED if (st == SKIP).any() else FEASIBLE)
        failing = sorted({c for c in CHECKS if (chk[f"{c}.status"][0] == FAIL).any()})
        return cyc.period, verdict, ("fails " + ", ".join(failing)) if failing else ""

    unfixable = ("inertia_ratio", "gear_input_speed", "motor_speed")   # not helped by less torque
    T, verdict, msg = attempt(1.0)
    best = (T, 1.0, verdict, msg) if verdict != REJECTED else None
    if best is None and not any(u in msg for u in unfixable):
        hi, lo, scale = 1.0, None, 0.5
        while scale >= copt.min_scale:
            T, verdict, msg = attempt(scale)
            if verdict != REJECTED:
                lo, best = scale, (T, scale, verdict, msg)
                break
            if any(u in msg for u in unfixable) or msg.startswith("planner: joint") and "against gravity" in msg:
                break
            hi, scale = scale, scale / 2
        if lo is not None:
            for _ in range(copt.refine):
                mid = 0.5 * (lo + hi)
                T, verdict, msg = attempt(mid)
                if verdict != REJECTED:
                    lo, best = mid, (T, mid, verdict, msg)
                else:
                    hi = mid
    if best is None:
        out.update(cycle_time_s=math.inf, verdict=REJECTED,
                   message=f"no torque scale passes the checks (last: {msg})")
    else:
        out.update(cycle_time_s=best[0], torque_scale=best[1], verdict=best[2],
                   message=f"torque limit x {best[1]:.3g}" + (f"; {best[3]}" if best[3] else ""))
    out["elapsed_s"] = time.perf_counter() - t0
    return out


def pareto_front(mass: np.ndarray, cycle_time: np.ndarray) -> np.ndarray:
    """Indices of the non-dominated points (minimise both), by increasing mass.

    A point is dominated when another is no heavier and no slower and strictly better in one.
    Points with a NaN or infinite coordinate are left out.
    """
    mass, cycle_time = np.asarray(mass, float), np.asarray(cycle_time, float)
    ok = np.nonzero(np.isfinite(mass) & np.isfinite(cycle_time))[0]
    order = ok[np.lexsort((cycle_time[ok], mass[ok]))]
    front, best_t = [], math.inf
    for k in order:
        if cycle_time[k] < best_t:
            front.append(int(k))
            best_t = cycle_time[k]
    return np.array(front, int)


def codesign(problem, cand: CandidateSet, options: SizingOptions, copt: CodesignOptions | None = None, *,
             scheduler=None, progress=False, workers: int | None = None, dwell: float = 0.0,
             dt: float = 1e-3, indices: Sequence[int] | None = None) -> CodesignResult:
    """Cycle time vs mass: every candidate (on all joints) with its own time-optimal cycle.

    Parameters
    ----------
    problem : Problem
        With a ``[path]`` table.
    cand : CandidateSet
    options : SizingOptions
    copt : CodesignOptions
    scheduler : str or distributed.Client, optional
        Run the candidates on a Dask cluster.
    progress : bool or callable
        True: a progress bar on a terminal, else lines on stderr with counts and elapsed time;
        a callable gets ``(description, done, total, elapsed_s)`` per candidate (see ``runner._Progress``).
    workers : int, optional
        Local processes (default 1: sequential; the planner holds the GIL).
    indices : sequence of int, optional
        Candidates to sweep (default: by ``copt.candidates``).
    """
    copt = copt or CodesignOptions()
    t0 = time.perf_counter()
    if "path" not in problem.raw:
        raise InputError(f"co-design: the problem {problem.path} has no [path] table to time")
    if indices is None:
        keep = np.isfinite(cand.mass) if copt.candidates == "mass-known" else np.ones(len(cand), bool)
        indices = np.nonzero(keep)[0]
    indices = [int(i) for i in indices]
    light = dataclasses.replace(problem)                       # no cached model: cheap to ship
    params = [{k: v[i:i + 1] for k, v in cand.params.items()} for i in indices]
    bar = _Progress(progress, len(indices), f"co-design: {len(indices)} candidates")
    results: list[dict] = []
    try:
        if scheduler is not None:
            runner = _Runner(scheduler)
            try:
                pr = runner.client.scatter(light, broadcast=True)
                futs = [runner.client.submit(codesign_one, pr, q, options, copt, dwell, dt, pure=False) for q in params]
                results = interrupts.gather(runner.client, futs, progress=bar)
            finally:
                runner.close()
        elif workers and workers > 1 and len(indices) > 1:
            import multiprocessing as mp
            from concurrent.futures import ProcessPoolExecutor
            with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn")) as pool, \
                    interrupts.on_abort(lambda: [p.kill() for p in list((pool._processes or {}).values())]):
                # (a process ended while stuck in native code: its pool's processes killed, not orphaned)
                futs = [pool.submit(codesign_one, light, q, options, copt, dwell, dt) for q in params]
                for f in futs:
                    results.append(f.result())
                    bar(1)
        else:
            for q in params:
                results.append(codesign_one(light, q, options, copt, dwell, dt))
                bar(1)
    finally:
        bar.close()
    points = []
    for i, r in zip(indices, results):
        points.append(CodesignPoint(i, cand.motor_ids[i], cand.gear_ids[i], float(cand.ratio[i]), r["cycle_time_s"],
                                    r["torque_scale"], r["verdict"], 3 * float(cand.mass[i]), r["max_torque"],
                                    r["max_speed"], r["plans"], r["elapsed_s"], r["message"]))
    mass = np.array([p.mass_kg for p in points])
    ct = np.array([p.cycle_time_s if p.verdict in (FEASIBLE, UNVERIFIED) else math.nan for p in points])
    front = tuple(int(k) for k in pareto_front(mass, ct)) if points else ()
    timed = [p.elapsed_s for p in points if p.plans > 0]
    per = float(np.median(timed)) if timed else math.nan
    n_ok = int(np.isfinite(ct).sum())
    msg = (f"{len(points)} candidates, {n_ok} with a checked cycle, {len(front)} on the Pareto front "
           f"(mass known, not rejected); median {per:.3g} s per candidate")
    return CodesignResult(bool(front), msg, tuple(points), front, copt.method, per, time.perf_counter() - t0)
