"""Selection closes the loop: the top candidates re-planned, re-tuned and re-simulated with their own drive.

The quick sizing (:func:`shoulder_ctrl.motors.select`) checks every catalogue candidate on a cycle
planned with the problem's own ``[actuators]``. Its ranked, feasible candidates are then taken
through the main job once each (:func:`evaluate_configuration`): the problem built with that drive
at every joint (:func:`problem_with_drives`: the joint torque and speed limits of the motor and the
gearhead, the reflected inertia N^2 (J_m + J_g) in the model, the efficiency, the backlash and the
encoder where it sits), the same plan method under those limits, the gains designed for that plant,
the PD + feedforward loop simulated with the problem's sensing, and the sizing checks repeated on
the candidate's own planned cycle. A configuration passes in closed loop when none of its verdicts
fails (the plan, the feedback headroom, the tuning's criteria, the tracking error and saturation,
and every sizing check with the four margins on its own cycle).

:func:`closed_loop_selection` evaluates the top :data:`DEFAULT_CANDIDATES` configurations
(``[selection] closed_loop_candidates``) on both cores (this process and one child forked from it, a
static share each: :func:`shoulder_ctrl.forked.run_forked`), or as the blocks of a Dask cluster when a
scheduler is given (the same function on the same inputs, the same numbers), and picks by the objective
among the passing ones (:func:`objective_scores`); the main job then plans, tunes and simulates the pick
(``context["selected_problem"]``, with the pick's own plan and tuning), so what is verified is what is
recommended. Computation only: nothing here draws or writes.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field

import numpy as np

from .criteria import Verdict, worst
from .errors import InputError

#: configurations taken through the closed loop by default (``[selection] closed_loop_candidates``)
DEFAULT_CANDIDATES = 4
#: the most configurations a closed-loop selection evaluates
MAX_CANDIDATES = 8
#: objectives of the closed-loop pick
LOOP_OBJECTIVES = ("mass", "cost", "cycle_time", "margin", "weighted")
#: what a weighted objective may weigh (``[selection] weights``)
WEIGHT_KEYS = ("mass", "cost", "cycle_time")


@dataclass(frozen=True)
class ClosedLoopCandidate:
    """One configuration (a drive per joint) through plan, tuning and closed-loop simulation.

    Attributes
    ----------
    rank : int
        0-based: the configuration of the sizing's ``rank``-th feasible candidate at each joint.
    candidates : tuple of 3 int
        Index of each joint's candidate in the sizing's :class:`~shoulder_ctrl.motors.catalog.CandidateSet`.
    labels : tuple of 3 str
        ``motor + gearhead (N = ...)`` per joint.
    drives : tuple of 3 Drive
    mass_kg, cost : float
        Sum over the joints (NaN when some joint's is unknown).
    cycle_s : float
        The planned cycle's duration with this drive, s (NaN without a plan).
    joint_max_torque_Nm, reflected_inertia_kgm2 : tuple of 3 float
        The joint torque limit it was planned with and N^2 (J_m + J_g).
    max_error_deg, rms_error_deg : float
        Orientation tracking error of the PD + feedforward loop with this drive and its encoder, deg.
    saturated_fraction : float
        Worst joint's fraction of saturated ticks.
    gear_deflection_deg : float
        Backlash-induced error: the largest |theta_m - theta| across the gear (gap and contact), deg
        at the joint (0 for a rigid drive): what a motor-side encoder does not see.
    margins : tuple of 3 dict
        Per joint on its own cycle: ``peak_margin``, ``rms_margin``, ``thermal_margin``,
        ``speed_margin`` (rating / need), ``binding_check`` and ``binding_margin`` (the smallest
        rating / need over every check that ran).
    verdicts : tuple of Verdict
        Every criterion of the configuration, worst first.
    status : str
        ``pass``, ``warn`` or ``fail`` (the worst verdict).
    reason : str
        The failing verdicts in words ('' when it passes).
    gains : dict or None
        The PD + feedforward gains designed for it (``kp``, ``kd``).
    elapsed_s : float
    """

    rank: int
    candidates: tuple
    labels: tuple
    drives: tuple
    mass_kg: float
    cost: float
    cycle_s: float = math.nan
    joint_max_torque_Nm: tuple = ()
    reflected_inertia_kgm2: tuple = ()
    max_error_deg: float = math.nan
    rms_error_deg: float = math.nan
    saturated_fraction: float = math.nan
    gear_deflection_deg: float = math.nan
    margins: tuple = ()
    verdicts: tuple = ()
    status: str = "fail"
    reason: str = ""
    gains: dict | None = None
    elapsed_s: float = field(default=0.0, compare=False)
    #: the plan, tuning and runs of a local evaluation (not shipped back from Dask)
    artifacts: dict | None = field(default=None, compare=False, repr=False)

    @property
    def passes(self) -> bool:
        return self.status != "fail"

    @property
    def label(self) -> str:
        """The three joints' drives, once when they are the same."""
        return self.labels[0] if len(set(self.labels)) == 1 else "; ".join(
            f"joint {j + 1}: {s}" for j, s in enumerate(self.labels))

    @property
    def min_margin(self) -> float:
        """Smallest rating / need over the joints and checks (NaN when none ran)."""
        vals = [m["binding_margin"] for m in self.margins if m.get("binding_margin") is not None]
        return min(vals) if vals else math.nan

    def summary(self) -> dict:
        """JSON-able numbers (NaN as None)."""
        def num(x):
            return None if x is None or not math.isfinite(float(x)) else float(x)
        return {"rank": self.rank + 1, "drives": [d.summary() for d in self.drives], "labels": list(self.labels),
                "mass_kg": num(self.mass_kg), "cost": num(self.cost), "cycle_s": num(self.cycle_s),
                "joint_max_torque_Nm": [num(x) for x in self.joint_max_torque_Nm],
                "reflected_inertia_kgm2": [num(x) for x in self.reflected_inertia_kgm2],
                "max_error_deg": num(self.max_error_deg), "rms_error_deg": num(self.rms_error_deg),
                "saturated_fraction": num(self.saturated_fraction),
                "gear_deflection_deg": num(self.gear_deflection_deg),
                "margins": [dict(m) for m in self.margins], "status": self.status, "reason": self.reason,
                "verdicts": [v.to_dict() for v in self.verdicts], "gains": self.gains,
                "elapsed_s": float(self.elapsed_s)}


@dataclass(frozen=True)
class ClosedLoopSelection:
    """The closed-loop pick among the top configurations.

    Attributes
    ----------
    success : bool
        Some configuration passes in closed loop.
    message : str
        The pick and why (or why none passes).
    candidates : tuple of ClosedLoopCandidate
        In the sizing's rank order.
    selected : int or None
        Index into ``candidates`` of the pick.
    objective : str
    runner_up : str
        Why the best-placed other configuration lost ('' when there is none).
    backend : str
    elapsed_s : float
    """

    success: bool
    message: str
    candidates: tuple
    selected: int | None
    objective: str
    runner_up: str = ""
    backend: str = ""
    elapsed_s: float = 0.0

    @property
    def pick(self) -> ClosedLoopCandidate | None:
        return None if self.selected is None else self.candidates[self.selected]

    def verdict(self) -> Verdict:
        """``closed_loop_selection``: the number of configurations that pass in closed loop, >= 1 passes
        (the detail names the pick, or why none passes)."""
        n = sum(c.passes for c in self.candidates)
        return Verdict("closed_loop_selection", "pass" if self.success else "fail", float(n), 1.0,
                       f">= 1 of the top {len(self.candidates)} configurations passes in closed loop", self.message,
                       "select-motors")

    def summary(self) -> dict:
        return {"success": self.success, "message": self.message, "objective": self.objective,
                "selected": None if self.selected is None else self.selected + 1, "runner_up": self.runner_up,
                "backend": self.backend, "elapsed_s": float(self.elapsed_s),
                "candidates": [c.summary() for c in self.candidates]}


# ------------------------------------------------------------------------------------------ settings
@dataclass(frozen=True)
class LoopSettings:
    """``[selection]`` keys of the closed loop.

    Attributes
    ----------
    candidates : int
        Configurations to evaluate (0: the loop is off and the main job keeps the problem's own drive).
    objective : str
        One of :data:`LOOP_OBJECTIVES` (default: the sizing's objective).
    weights : dict
        For ``weighted``: weight per :data:`WEIGHT_KEYS` (each term the candidate's value over the best
        passing one's, so 1 is the best).
    """

    candidates: int = DEFAULT_CANDIDATES
    objective: str = "mass"
    weights: dict = field(default_factory=lambda: {"mass": 1.0, "cost": 0.0, "cycle_time": 1.0})


def loop_settings(problem, sizing_objective: str = "mass") -> LoopSettings:
    """Read ``closed_loop_candidates``, ``closed_loop_objective`` and ``weights`` of ``[selection]``."""
    from .config import Node
    raw = problem.raw.get("selection", {})
    node = Node(raw if isinstance(raw, dict) else {}, str(problem.path), "selection")
    n = node.int("closed_loop_candidates", DEFAULT_CANDIDATES, ge=0, le=MAX_CANDIDATES) \
        if node.has("closed_loop_candidates") else DEFAULT_CANDIDATES
    objective = (node.str("closed_loop_objective", choices=LOOP_OBJECTIVES) if node.has("closed_loop_objective")
                 else sizing_objective if sizing_objective in LOOP_OBJECTIVES else "mass")
    weights = dict(LoopSettings().weights)
    if node.has("weights"):
        w = node.table("weights")
        for key in w.keys():
            if key not in WEIGHT_KEYS:
                raise w.error(key, w.data[key], "must be one of " + ", ".join(WEIGHT_KEYS))
            weights[key] = w.float(key, ge=0, le=1e6)
        if not any(weights.values()):
            raise node.error("weights", raw["weights"], "at least one weight must be > 0")
    return LoopSettings(n, objective, weights)


# ------------------------------------------------------------------------------------------ problems
def problem_with_drives(problem, drives):
    """The problem with ``drives`` at its joints: what the plan, the tuning and the simulator see.

    The problem's own joint friction, Coulomb smoothing and acceleration limit stay (the drive adds its
    gear friction); the encoder sits where the problem's drive has it (``Drive.encoder``), with the
    problem's ``[sensors]`` counts per revolution of that shaft. The result has ``drives_given`` True.

    Parameters
    ----------
    problem : Problem
    drives : sequence of 3 Drive

    Returns
    -------
    Problem
        A new problem (its model built on first use; compiled code is shared through the disk cache).
    """
    from .drives import drives_actuators
    act = problem.actuators
    drives = tuple(drives)
    if len(drives) != 3:
        raise InputError(f"drives: {len(drives)} given: one per joint (3) is needed")
    own = problem.drives if len(problem.drives) == 3 else (None,) * 3
    drives = tuple(dataclasses.replace(
        d, viscous_friction=d.viscous_friction + float(act.viscous_friction[j]),
        coulomb_friction=d.coulomb_friction + float(act.coulomb_friction[j]),
        encoder=own[j].encoder if own[j] is not None else d.encoder) for j, d in enumerate(drives))
    actuators = drives_actuators(drives, coulomb_smoothing=act.coulomb_smoothing, max_acceleration=act.max_acceleration)
    mech = problem.mechanism.with_actuators(actuators)
    return dataclasses.replace(problem, mechanism=mech, drives=drives, drives_given=True)


def configurations(result, n: int) -> list[tuple]:
    """The sizing's top ``n`` configurations, one gearhead each: configuration k takes, at each joint,
    the best feasible candidate (by the sizing's ranking, variant groups counted once) whose gearhead no
    earlier configuration used at that joint, while every joint has one.

    Candidates that differ only in the motor behave alike in closed loop (the gearhead sets the ratio,
    the backlash and the efficiency: two motors on one GP 26 B measured 1.733 and 1.759 deg of tracking
    error on the paper's shoulder), so the loop spends its few evaluations on different gears.

    Returns
    -------
    list of tuple of 3 int
        Candidate indices per joint.
    """
    from .motors.checks import FEASIBLE
    cs = result.candidates
    heads = [[c for v, c, _ in result._grouped(j) if v == FEASIBLE] for j in range(3)]
    used: list[set] = [set(), set(), set()]
    out: list[tuple] = []
    while len(out) < n:
        conf = []
        for j in range(3):
            c = next((c for c in heads[j] if cs.gear_ids[c] not in used[j]), None)
            if c is None:
                return out
            conf.append(int(c))
        for j, c in enumerate(conf):
            used[j].add(cs.gear_ids[c])
        out.append(tuple(conf))
    return out


# ------------------------------------------------------------------------------------------ one configuration
def evaluate_configuration(problem, drives, *, rank: int = 0, candidates=(), labels=(), mass_kg=math.nan,
                           cost=math.nan, catalog=None, cand=None, sizing=None, dt: float = 1e-3,
                           dwell: float = 0.0, keep: bool = True) -> ClosedLoopCandidate:
    """Plan, tune and simulate ``problem`` with ``drives``; size the drive again on its own cycle.

    Parameters
    ----------
    problem : Problem
        The problem as given (its own drive; the sizing's loads are computed without rotor inertia).
    drives : sequence of 3 Drive
    rank, candidates, labels, mass_kg, cost
        The configuration's place in the sizing (see :class:`ClosedLoopCandidate`).
    catalog : Catalog, cand : CandidateSet, sizing : SizingOptions
        For the sizing on the configuration's own cycle (skipped when ``cand`` is None).
    dt, dwell : float
        Sampling and rest of that cycle, s.
    keep : bool
        Keep the plan, tuning and runs in ``artifacts`` (False on Dask: numbers only).

    Returns
    -------
    ClosedLoopCandidate
    """
    from .decision import plan_verdicts, tracking_verdicts
    from .errors import InfeasibleError, SolverError
    from .simulation import simulate_controllers
    from .simulation.stage import realistic_sensors
    from .timing import plan
    from .tuning import DesignTarget, tune_and_verify
    t0 = time.perf_counter()
    q = problem_with_drives(problem, drives)
    act = q.actuators
    base = dict(rank=rank, candidates=tuple(candidates), labels=tuple(labels) or tuple(d.label for d in q.drives),
                drives=q.drives, mass_kg=float(mass_kg), cost=float(cost),
                joint_max_torque_Nm=tuple(float(x) for x in act.max_torque),
                reflected_inertia_kgm2=tuple(float(d.reflected_inertia) for d in q.drives))
    verdicts: list[Verdict] = []
    trajectory = timing = None
    cycle_s = math.nan
    if "path" in q.raw:
        try:
            timing = plan(q)
        except (InfeasibleError, SolverError) as exc:
            timing = None
            verdicts.append(Verdict("closed_loop_plan", "fail", math.nan, math.nan, "the path can be timed", str(exc)))
        if timing is not None:
            if timing.success:
                trajectory, cycle_s = timing.trajectory, float(timing.duration_s)
                verdicts.extend(plan_verdicts(q, timing))
            else:
                verdicts.append(Verdict("closed_loop_plan", "fail", math.nan, math.nan, "the path can be timed",
                                        timing.message))
    reference = trajectory if trajectory is not None else q.motion
    out = dict(base, cycle_s=cycle_s)
    artifacts = {"problem": q, "timing": timing} if keep else None
    if reference is None:
        verdicts.append(Verdict("closed_loop_simulation", "fail", math.nan, math.nan, "a reference to track",
                                "no planned cycle and no [motion]"))
        return _finish(out, verdicts, t0, artifacts)
    sensing = q.sensing
    target = DesignTarget(delay_ticks=sensing.delay_ticks, velocity_filter_hz=sensing.velocity_cutoff)
    tuning = tune_and_verify(q, target, trajectory=trajectory, simulate=False)     # the design
    gains = tuning.gains()
    runs = simulate_controllers(q, trajectory, gains, sensors=realistic_sensors(tuning, sensing),
                                kinds=("pd_feedforward",))
    verdicts.extend(tracking_verdicts(q, runs))
    if not runs.skipped:
        r = runs.results[0]
        s = r.summary()
        out.update(max_error_deg=_nan(s["max_error_deg"]), rms_error_deg=_nan(s["rms_error_deg"]),
                   saturated_fraction=float(np.nanmax([_nan(x) for x in s["saturated_fraction"]])))
        if r.motor is not None:
            gap = np.angle(np.exp(1j * (np.asarray(r.motor)[:, :3] - np.asarray(r.theta))))
            out["gear_deflection_deg"] = float(np.degrees(np.abs(gap).max()))
        else:
            out["gear_deflection_deg"] = 0.0
    out["gains"] = {"kp": [float(x) for x in gains["pd_feedforward"]["kp"]],
                    "kd": [float(x) for x in gains["pd_feedforward"]["kd"]]}
    if cand is not None and catalog is not None:
        from .motors.own_cycle import own_cycle_margins
        margins, vs, own = own_cycle_margins(problem, reference, catalog, cand, candidates, sizing, dt=dt,
                                             dwell=dwell)
        out["margins"] = margins
        verdicts.extend(vs)
        if artifacts is not None:       # the report's figures of the pick show it on this cycle
            artifacts["own_cycle"] = own
    # the gains verified in simulation as the tune stage verifies them (its criteria judged here too); a
    # configuration that fails already is not verified (the most expensive step: it cannot pass anyway)
    if any(v.status == "fail" for v in verdicts) or any(v.status == "fail" for v in tuning.verdicts):
        verdicts.extend(v for v in tuning.verdicts if v.status in ("fail", "warn"))
        verdicts.append(Verdict("tune_verification", "skipped", math.nan, math.nan, "the gains verified in "
                                "simulation", "not run: the configuration fails already"))
    else:
        tuning = _verified(tuning, q, trajectory)
        verdicts.extend(v for v in tuning.verdicts if v.status in ("fail", "warn"))
    if artifacts is not None:
        artifacts.update(tuning=tuning if tuning.verification else None, simulation=runs)
    return _finish(out, verdicts, t0, artifacts)


def _verified(tuning, problem, trajectory):
    """``tuning`` verified in simulation exactly as :func:`~shoulder_ctrl.tuning.tune_and_verify` does."""
    from dataclasses import replace

    from .tuning import judged, verify
    try:
        return verify(tuning, problem, cycle=trajectory)
    except (ImportError, RuntimeError, ValueError) as exc:
        return judged(replace(tuning, verification={"rows": [], "note": f"verification in simulation failed: {exc}"}))


def _nan(x) -> float:
    return math.nan if x is None else float(x)


def _finish(out: dict, verdicts: list, t0: float, artifacts) -> ClosedLoopCandidate:
    from .criteria import ordered
    verdicts = ordered(dataclasses.replace(v, stage=v.stage or "select-motors") for v in verdicts)
    status = worst(verdicts)
    status = "pass" if status == "skipped" else status
    reason = "; ".join(f"{v.name} = {'n/a' if not math.isfinite(v.value) else f'{v.value:.4g}'} ({v.rule})"
                       + (f": {v.detail}" if v.detail else "") for v in verdicts if v.status == "fail")
    return ClosedLoopCandidate(**out, verdicts=verdicts, status=status, reason=reason,
                               elapsed_s=time.perf_counter() - t0, artifacts=artifacts)


# ------------------------------------------------------------------------------------------ the pick
def objective_scores(cands, objective: str, weights: dict | None = None) -> np.ndarray:
    """Score of each configuration (lower is better; inf when the objective's value is unknown).

    ``mass`` and ``cost``: the sum over the joints; ``cycle_time``: the planned cycle, s; ``margin``:
    minus the smallest rating / need; ``weighted``: sum of ``weights[k] * value_k / best_k`` over
    :data:`WEIGHT_KEYS` (best_k the smallest known value among ``cands``; a weighted value unknown: inf).
    """
    def values(key):
        return np.array([{"mass": c.mass_kg, "cost": c.cost, "cycle_time": c.cycle_s}[key] for c in cands], float)
    if objective in ("mass", "cost", "cycle_time"):
        v = values(objective)
    elif objective == "margin":
        v = -np.array([c.min_margin for c in cands], float)
    elif objective == "weighted":
        v = np.zeros(len(cands))
        for key, w in (weights or LoopSettings().weights).items():
            if w:
                x = values(key)
                best = np.nanmin(x) if np.isfinite(x).any() else math.nan
                v = v + w * (x / best if best > 0 else np.where(np.isfinite(x), 1.0, math.nan))
    else:
        raise InputError(f"objective = {objective!r}: must be one of {', '.join(LOOP_OBJECTIVES)}")
    return np.where(np.isfinite(v), v, np.inf)


def pick(cands, objective: str, weights: dict | None = None) -> tuple:
    """The best passing configuration by the objective, and why the runner-up lost.

    Ties (and unknown values) go to the sizing's order. Returns ``(index or None, runner_up text)``.
    """
    scores = objective_scores(cands, objective, weights)
    ok = [i for i, c in enumerate(cands) if c.passes]
    if not ok:
        return None, ""
    order = sorted(ok, key=lambda i: (scores[i], cands[i].rank))
    best = order[0]
    others = sorted((i for i in range(len(cands)) if i != best),
                    key=lambda i: (not cands[i].passes, scores[i], cands[i].rank))
    if not others:
        return best, ""
    r = others[0]
    c, b = cands[r], cands[best]
    if not c.passes:
        why = f"fails in closed loop: {c.reason}"
    elif not np.isfinite(scores[r]):
        why = f"{objective} unknown"
    else:
        why = f"{objective} {_value(c, objective)} against {_value(b, objective)}"
    return best, f"{c.label}: {why}"


def _value(c, objective: str) -> str:
    if objective == "mass":
        return f"{c.mass_kg:.4g} kg"
    if objective == "cost":
        return f"{c.cost:.4g}"
    if objective == "cycle_time":
        return f"{c.cycle_s:.4g} s"
    if objective == "margin":
        return f"min rating/need {c.min_margin:.3g}"
    return "weighted score"


def closed_loop_selection(problem, result, settings: LoopSettings | None = None, *, scheduler=None,
                          workers: int | None = None, dt: float = 1e-3, dwell: float = 0.0) -> ClosedLoopSelection:
    """Take the sizing's top configurations through the closed loop and pick among the passing ones.

    Parameters
    ----------
    problem : Problem
        As given (its own drive: the sizing's reference).
    result : SelectionResult
        The quick sizing (every joint with a feasible candidate, else no configuration).
    settings : LoopSettings, optional
        Default :func:`loop_settings` of the problem.
    scheduler : str or distributed.Client, optional
        Dask scheduler: each configuration is one task (numbers only come back).
    workers : int, optional
        Local processes. Default (None): :func:`auto_workers`, 2 on a Linux machine with 2 cores (this
        process and a forked child, the same decision as 1); 1: in this process, one configuration after
        the other; n > 1: this process and n - 1 forked children (spawned processes where ``fork`` does not
        exist: numbers only). Either way each candidate keeps its plan, tuning and runs in ``artifacts``
        (but from spawned processes); threads cannot share CasADi's Functions.
    dt, dwell : float
        The own cycles' sampling and rest, s (as the sizing's).

    Returns
    -------
    ClosedLoopSelection
    """
    from .drives import drive_from_catalog
    t0 = time.perf_counter()
    settings = settings or loop_settings(problem, result.options.objective)
    confs = configurations(result, settings.candidates)
    cs = result.candidates
    if not confs:
        return ClosedLoopSelection(False, "no configuration to take through the closed loop: the sizing has no "
                                   "feasible candidate at some joint", (), None, settings.objective)
    # no cached model, a fresh motion (a called one holds compiled buffers): cheap to ship, picklable
    light = dataclasses.replace(problem, motion=None if problem.motion is None else dataclasses.replace(problem.motion))
    jobs = []
    for k, conf in enumerate(confs):
        drives = tuple(drive_from_catalog(result.catalog, cs.motor_ids[c], cs.gear_ids[c]) for c in conf)
        mass = float(sum(cs.mass[c] for c in conf))
        cost = float(sum(cs.cost[c] for c in conf))
        jobs.append(dict(drives=drives, rank=k, candidates=conf, labels=tuple(cs.label(c) for c in conf),
                         mass_kg=mass, cost=cost, catalog=result.catalog, cand=cs, sizing=result.options,
                         dt=dt, dwell=dwell))
    cands, backend = _run(light, jobs, scheduler, workers)
    best, runner_up = pick(cands, settings.objective, settings.weights)
    n_ok = sum(c.passes for c in cands)
    if best is None:
        msg = (f"no configuration of the top {len(cands)} passes in closed loop: "
               + "; ".join(f"{c.label}: {c.reason}" for c in cands))
    else:
        b = cands[best]
        msg = (f"{n_ok} of {len(cands)} configurations pass in closed loop; by {settings.objective}: {b.label} "
               f"(cycle {b.cycle_s:.4g} s, max tracking error {b.max_error_deg:.3g} deg, "
               f"{'mass unknown' if not math.isfinite(b.mass_kg) else f'mass {b.mass_kg:.4g} kg'})")
        if runner_up:
            msg += f"; runner-up {runner_up}"
    return ClosedLoopSelection(best is not None, msg, tuple(cands), best, settings.objective, runner_up, backend,
                               time.perf_counter() - t0)


def _evaluate_remote(problem, job: dict) -> ClosedLoopCandidate:
    """:func:`evaluate_configuration` on a Dask worker: numbers only (no plan, tuning or runs)."""
    return evaluate_configuration(problem, keep=False, **job)


def _evaluate_local(problem, job: dict) -> ClosedLoopCandidate:
    from . import interrupts
    interrupts.check()
    return evaluate_configuration(problem, **job)


def auto_workers(n_jobs: int) -> int:
    """The local processes ``workers=None`` means: 2 when ``fork`` exists, this process may run on at
    least 2 cores and there are at least 2 jobs; else 1 (one after the other in this process)."""
    import multiprocessing as mp
    import os
    if n_jobs < 2 or "fork" not in mp.get_all_start_methods():
        return 1
    try:
        cores = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        cores = os.cpu_count() or 1
    return 2 if cores >= 2 else 1


def _run(problem, jobs: list, scheduler, workers) -> tuple:
    """Every job's :class:`ClosedLoopCandidate`, in order, and the backend's name.

    ``workers`` None: :func:`auto_workers`; 1: in this process, one job after the other; n > 1: n
    processes forked from this one (:func:`~shoulder_ctrl.forked.run_forked`), or where ``fork`` does not
    exist a pool of n spawned processes (numbers only come back: no artifacts).
    """
    from . import interrupts
    if scheduler is not None:
        from .motors.runner import _Runner
        runner = _Runner(scheduler)
        try:
            pr = runner.client.scatter(problem, broadcast=True)
            futures = [runner.client.submit(_evaluate_remote, pr, job, pure=False) for job in jobs]
            out = interrupts.gather(runner.client, futures)
            return [dataclasses.replace(c, artifacts=None) for c in out], runner.backend
        finally:
            runner.close()
    import multiprocessing as mp
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, (int, np.integer))
                                or workers < 1):
        raise InputError(f"workers = {workers!r}: must be an integer >= 1 (local processes), or None (automatic)")
    n = auto_workers(len(jobs)) if workers is None else int(workers)
    n = min(n, len(jobs))
    if n <= 1:
        return [_evaluate_local(problem, job) for job in jobs], "local (1 process)"
    if "fork" in mp.get_all_start_methods():
        from .forked import run_forked
        _preload()
        return run_forked(_evaluate_local, problem, jobs, n)
    # no fork: spawned processes; measured on the paper's shoulder (2 cores, loaded), 2 spawned processes took
    # 22.3 s for two configurations that take 6.7 s in this process (each process imports and loads the libraries)
    from concurrent.futures import ProcessPoolExecutor
    pool = ProcessPoolExecutor(n, mp_context=mp.get_context("spawn"))
    try:
        with interrupts.deferred():
            futures = [pool.submit(_evaluate_remote, problem, job) for job in jobs]
        return [f.result() for f in futures], f"local ({n} processes)"
    finally:
        with interrupts.deferred():
            pool.shutdown(wait=True, cancel_futures=True)


def _preload() -> None:
    """What a job imports on first use, imported here once before the fork (:func:`shoulder_ctrl.preload.finish`)."""
    from .preload import finish
    finish()


def with_closed_loop(result, loop: ClosedLoopSelection):
    """The sizing ``result`` with the closed loop's pick as its decision: success, message, the per-joint
    margin verdicts (on the pick's own cycle; every one fails, saying why, when nothing passes)."""
    from .motors.decision import MARGIN_CHECKS
    pick = loop.pick
    verdicts = []
    for j in range(3):
        if pick is None:
            verdicts.append(tuple(Verdict(f"{n}_margin", "fail", math.nan, result.motor_margin,
                                          f">= {result.motor_margin:g} (joint {j + 1})",
                                          "no configuration passes in closed loop", "select-motors")
                                  for n in MARGIN_CHECKS))
        else:
            verdicts.append(tuple(v for v in pick.verdicts if v.name.endswith("_margin")
                                  and f"joint {j + 1}," in v.rule))
    return dataclasses.replace(result, success=bool(result.success and loop.success), closed_loop=loop,
                               message=f"{result.message}. Closed loop: {loop.message}", verdicts=tuple(verdicts),
                               notes=_pick_notes(result, pick))


def _pick_notes(result, pick) -> tuple:
    """The sizing's notes with its "the pick of joints ... rests on stated assumptions" lines about the
    closed-loop pick's candidates instead of the sizing's best (none when nothing passes: no pick)."""
    from .motors.checks import pick_assumptions

    def picks(columns) -> dict:
        out: dict = {}
        for j, c in enumerate(columns):
            if c is not None:
                out.setdefault(int(c), []).append(j + 1)
        return out

    if result.catalog is None:
        return tuple(result.notes)
    sizing = set(pick_assumptions(result.catalog, result.candidates, picks(r.best for r in result.rankings)))
    kept = [n for n in result.notes if n not in sizing]
    if pick is not None:
        kept += pick_assumptions(result.catalog, result.candidates, picks(pick.candidates))
    return tuple(kept)
