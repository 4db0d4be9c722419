"""The design study: NSGA-II (pymoo) over the family's free variables, its population evaluated in
batches (:func:`~.evaluate.evaluate_block`) locally or on a Dask cluster, a budget of evaluations
and/or seconds, a fixed seed; the Pareto front re-checked on a finer grid by the plain path, chosen
designs spread along it, optionally refined by a gradient method, and the problem's own design
evaluated the same way for comparison.

Objectives are minimised as ``sense * value`` (:data:`~.settings.OBJECTIVES`); constraints are
``g <= 0``: ``min_reach_margin - reach``, ``min_singularity - singularity``, ``min_dexterity -
dexterity``, ``min_link_angle - link angle`` (when asked for), ``drive_ratio - 1`` and, with a drive
objective (``drive_mass``, ``drive_cost``), ``drive_catalog_ratio - 1`` (some catalogue drive covers each
joint: :mod:`.quick_drives`). A design with a non-finite objective (a task sample out of reach) gets
:data:`PENALTY`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np

from .. import interrupts
from .evaluate import METRICS, Context, evaluate_block, plain_metrics, samples
from .family import Family, family_frame
from .settings import DRIVE_OBJECTIVES, OBJECTIVES, DesignSettings, design_settings

#: objective value given to a design whose objective is not finite
PENALTY = 1e6
#: designs per evaluation block (a block is the unit sent to a Dask worker)
BLOCK = 50
#: relative tolerance of the re-check on the finer grid (the coarse grid's sampling error is not covered)
RECHECK_TOL = 0.0


@dataclass(frozen=True)
class DesignPoint:
    """One evaluated design: its variables (every one of ``family.VARIABLES``, SI) and metrics."""

    variables: dict
    metrics: dict
    feasible: bool
    violations: tuple = ()
    #: the motor selection's sizing on the task (:func:`~.drives.drive_sizing`; empty when not sized)
    drives: dict = field(default_factory=dict)

    def summary(self) -> dict:
        """Plain JSON values (SI)."""
        return {"variables": dict(self.variables), "metrics": {k: _num(v) for k, v in self.metrics.items()},
                "feasible": self.feasible, "violations": list(self.violations), "drives": dict(self.drives)}


def _num(v):
    v = float(v)
    return v if np.isfinite(v) else None


@dataclass(frozen=True)
class DesignStudyResult:
    """The study's outcome.

    Attributes
    ----------
    settings : DesignSettings
    family : Family
    front : tuple of DesignPoint
        The Pareto designs that pass the re-check on the finer grid (plain path), sorted by the first objective.
    rejected : tuple of DesignPoint
        Pareto designs of the study grid that the re-check refused.
    chosen : tuple of int
        Indices into ``front`` of the designs written as problem files (spread along the front;
        the first is the recommended one, the best of the normalised objectives' sum).
    baseline : DesignPoint or None
        The problem's own mechanism evaluated the same way (plain path, finer grid).
    evaluations : int
        Designs evaluated by the optimiser; ``generations`` its generations.
    where : str
        Where they were evaluated ("local" or the Dask scheduler's address and workers).
    wall_s, rate : float
        Wall time of the optimiser, s, and designs evaluated per second.
    history : tuple of (int, float)
        (evaluations, best feasible first objective) after each generation.
    refined : tuple of DesignPoint
        The chosen designs after the gradient refinement (empty when off); ``refine_notes`` how each was
        refined (:func:`~.refine.refine_design`).
    success : bool
    message : str
    """

    problem: str
    settings: DesignSettings
    family: Family
    front: tuple
    rejected: tuple
    chosen: tuple
    baseline: DesignPoint | None
    evaluations: int
    generations: int
    where: str
    wall_s: float
    rate: float
    history: tuple
    refined: tuple = ()
    success: bool = True
    message: str = ""
    samples_study: dict = field(default_factory=dict)
    #: the problem's own geometry (when it is a member of the family) with the family's arcs: separates
    #: what the geometry buys from what the lighter mass model does
    reference: DesignPoint | None = None
    #: per refined design, how it was refined (IPOPT or SLSQP, the objective's change, steps)
    refine_notes: tuple = ()

    def summary(self) -> dict:
        """JSON-able summary (SI units; see docs)."""
        return {"problem": self.problem, "success": self.success, "message": self.message,
                "settings": self.settings.summary(), "free": list(self.family.free),
                "evaluations": self.evaluations, "generations": self.generations, "where": self.where,
                "wall_s": self.wall_s, "designs_per_s": self.rate, "samples": self.samples_study,
                "front": [p.summary() for p in self.front], "rejected_on_recheck": [p.summary() for p in self.rejected],
                "chosen": list(self.chosen), "baseline": None if self.baseline is None else self.baseline.summary(),
                "reference_with_arcs": None if self.reference is None else self.reference.summary(),
                "refined": [p.summary() for p in self.refined], "refine_notes": list(self.refine_notes),
                "history": [list(h) for h in self.history], "units": dict(METRICS)}


def make_family(problem, settings: DesignSettings) -> Family:
    """The :class:`Family` (``settings.family`` "symmetric") or :class:`~.free_family.FreeFamily` ("free") of
    the problem's mechanism and the settings' variables."""
    k, e1 = family_frame(problem.mechanism)
    free = settings.free
    values = {v: (0.5 * (b[0] + b[1]) if isinstance(b, tuple) else b) for v, b in settings.variables.items()}
    cls = Family
    if settings.family == "free":
        from .free_family import FreeFamily as cls
    return cls(problem.mechanism, k, e1, np.asarray(settings.working_mode, float), values, free,
                  np.array([settings.variables[v][0] for v in free]), np.array([settings.variables[v][1] for v in free]))


def _terms(settings: DesignSettings, m: dict) -> list:
    """(name, g) of every constraint the settings impose on metrics ``m``."""
    g = [("min_reach_margin", settings.min_reach_margin - m["min_reach_margin"]),
         ("min_singularity", settings.min_singularity - m["min_singularity"]),
         ("min_dexterity", settings.min_dexterity - m["min_dexterity"]), ("drive_ratio", m["drive_ratio"] - 1.0)]
    if settings.min_link_angle > 0:
        g.append(("min_link_angle", settings.min_link_angle - m["min_link_angle"]))
    if uses_drives(settings):
        g.append(("drive_catalog", m["drive_catalog_ratio"] - 1.0))
    return g


def uses_drives(settings: DesignSettings) -> bool:
    """A drive objective is asked for (the study's evaluations then size the catalogue's drives)."""
    return any(o in DRIVE_OBJECTIVES for o in settings.objectives)


def constraints(settings: DesignSettings, m: dict) -> np.ndarray:
    """g <= 0 of metrics ``m`` (arrays (N,)), shape (N, n_g) (NaN counts as violated)."""
    G = np.stack([np.asarray(x, float) for _, x in _terms(settings, m)], axis=-1)
    return np.where(np.isfinite(G), G, PENALTY)


CONSTRAINT_NAMES = ("min_reach_margin", "min_singularity", "min_dexterity", "drive_ratio", "min_link_angle",
                    "drive_catalog")


def objectives(settings: DesignSettings, m: dict) -> np.ndarray:
    """sense * value of each objective, shape (N, n_obj) (:data:`PENALTY` where not finite)."""
    F = np.stack([OBJECTIVES[o][1] * np.asarray(m[o], float) for o in settings.objectives], axis=-1)
    return np.where(np.isfinite(F), F, PENALTY)


def violations(settings: DesignSettings, m: dict) -> tuple:
    """Names of the constraints that metrics ``m`` (one design, floats) break."""
    m = {k: np.atleast_1d(v) for k, v in m.items()}
    g = constraints(settings, m)[0]
    return tuple(n for (n, _), gi in zip(_terms(settings, m), g) if gi > RECHECK_TOL)


class Runner:
    """Evaluates blocks of designs locally (this process) or on a Dask cluster; the same numbers either way."""

    def __init__(self, ctx: Context, scheduler=None):
        self.ctx, self.client, self._own = ctx, None, False
        if scheduler is not None:
            from ..motors.runner import _Runner
            r = _Runner(scheduler)          # its handshake and one-line errors
            self.client, self._own = r.client, r._own_client
            self._ctx_future = self.client.scatter(ctx, broadcast=True)

    @property
    def where(self) -> str:
        """"local" or "dask (address, n workers)"."""
        if self.client is None:
            return "local"
        return f"dask ({self.client.scheduler.address}, {len(self.client.scheduler_info()['workers'])} workers)"

    def __call__(self, X) -> dict:
        """The metrics of designs X (N, n_free), each (N,)."""
        X = np.atleast_2d(np.asarray(X, float))
        blocks = [X[i:i + BLOCK] for i in range(0, len(X), BLOCK)]
        if self.client is None:
            parts = []
            for b in blocks:
                interrupts.check()
                parts.append(evaluate_block(self.ctx, b))
        else:
            futures = [self.client.submit(evaluate_block, self._ctx_future, b, pure=False) for b in blocks]
            parts = interrupts.gather(self.client, futures)
        return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}

    def close(self):
        """Close a client this runner opened."""
        if self._own:
            self.client.close()


def _point(family: Family, x, m: dict, settings: DesignSettings) -> DesignPoint:
    full = family.full(x)[0]
    viol = violations(settings, m)
    return DesignPoint({v: float(full[i]) for i, v in enumerate(family.names)}, {k: float(v) for k, v in m.items()},
                       not viol, viol)


def optimise(evaluate, lower, upper, n_obj: int, n_constr: int, *, population: int, evaluations: int,
             seed: int, max_seconds: float | None = None, progress=None):
    """NSGA-II (pymoo, ask and tell) of ``evaluate(X) -> (F (N, n_obj), G (N, n_constr))`` in the box
    [lower, upper]; returns (X, F, G) of the final population's non-dominated feasible designs (the
    least infeasible if none), the evaluations done, the generations and the history
    [(evaluations, best first objective)].
    """
    from pymoo.algorithms.moo.nsga2 import NSGA2
    from pymoo.core.problem import Problem
    from pymoo.problems.static import StaticProblem
    from pymoo.operators.sampling.lhs import LHS

    problem = Problem(n_var=len(lower), n_obj=n_obj, n_ieq_constr=n_constr, xl=np.asarray(lower, float),
                      xu=np.asarray(upper, float))
    algorithm = NSGA2(pop_size=population, sampling=LHS(), eliminate_duplicates=True)
    algorithm.setup(problem, termination=("n_eval", evaluations), seed=seed, verbose=False)
    t0, done, history, gen = time.perf_counter(), 0, [], 0
    while algorithm.has_next():
        interrupts.check()
        pop = algorithm.ask()
        X = pop.get("X")
        F, G = evaluate(X)
        algorithm.evaluator.eval(StaticProblem(problem, F=F, G=G), pop)   # counts towards the budget
        algorithm.tell(infills=pop)
        done += len(X)
        gen += 1
        feas = (G <= 0).all(axis=1)
        history.append((done, float(F[feas, 0].min()) if feas.any() else float("nan")))
        if progress is not None:
            progress(done)
        if done >= evaluations or (max_seconds is not None and time.perf_counter() - t0 >= max_seconds):
            break
    opt = algorithm.opt
    return opt.get("X"), opt.get("F"), opt.get("G"), done, gen, history


def spread(F: np.ndarray, k: int) -> list[int]:
    """k indices of rows of F (n, m) spread along the front: the best normalised sum first, then each
    objective's extreme, then farthest-point picks; fewer if F has fewer rows."""
    n = len(F)
    if n == 0:
        return []
    lo, hi = F.min(axis=0), F.max(axis=0)
    Z = (F - lo) / np.where(hi > lo, hi - lo, 1.0)
    picks = [int(np.argmin(Z.sum(axis=1)))]
    for j in range(F.shape[1]):
        i = int(np.argmin(F[:, j]))
        if i not in picks:
            picks.append(i)
    while len(picks) < min(k, n):
        d = np.min(np.linalg.norm(Z[:, None, :] - Z[picks][None, :, :], axis=2), axis=1)
        picks.append(int(np.argmax(d)))
    return picks[:k]


def run_design(problem, settings: DesignSettings | None = None, *, scheduler=None, progress=None) -> DesignStudyResult:
    """The design study of ``problem`` (module docstring).

    Parameters
    ----------
    problem : Problem
        With a ``[design]`` table.
    settings : DesignSettings, optional
        Default: :func:`~.settings.design_settings` of the problem.
    scheduler : str or distributed.Client, optional
        A Dask scheduler's address (or a client): the population's blocks are evaluated there.
    progress : bool or callable, optional
        True: a progress bar (or lines) on stderr; a callable ``(description, done, total, elapsed_s)``.
    """
    from ..motors.runner import _Progress
    settings = design_settings(problem) if settings is None else settings
    family = make_family(problem, settings)
    smp = samples(problem, settings)
    table = study_drives(problem, settings)
    ctx = Context(family, smp, settings.torque_headroom, links=settings.min_link_angle > 0,
                  drives=table if uses_drives(settings) else None)
    fine = Context(family, samples(problem, settings, fine=2), settings.torque_headroom, drives=table)
    runner = Runner(ctx, scheduler)
    bar = _Progress(progress, settings.evaluations, f"design: {settings.population} designs a generation")
    last = [0]

    def step(done):
        bar(done - last[0])
        last[0] = done

    def evaluate(X):
        m = runner(X)
        return objectives(settings, m), constraints(settings, m)

    try:
        t0 = time.perf_counter()
        X, F, G, done, gens, history = optimise(evaluate, family.lower, family.upper, len(settings.objectives),
                                                constraints(settings, {k: np.zeros(1) for k in METRICS}).shape[1],
                                                population=settings.population, evaluations=settings.evaluations,
                                                seed=settings.seed, max_seconds=settings.max_seconds, progress=step)
        wall = time.perf_counter() - t0
        where = runner.where
    finally:
        bar.close()
        runner.close()
    X = np.atleast_2d(X)
    order = np.argsort(F[:, 0], kind="stable")
    front, rejected = [], []
    for i in order:
        pt = _point(family, X[i], plain_metrics(fine, X[i]), settings)
        (front if pt.feasible else rejected).append(pt)
    F_front = np.array([[OBJECTIVES[o][1] * p.metrics[o] for o in settings.objectives] for p in front]).reshape(
        len(front), len(settings.objectives))
    chosen = tuple(spread(F_front, settings.chosen))
    refined, refine_notes = (), ()
    if settings.refine and chosen:
        from .refine import refine_design
        xs, refine_notes = zip(*(refine_design(ctx, settings, _free(family, front[i])) for i in chosen))
        refined = tuple(_point(family, x, plain_metrics(fine, x), settings) for x in xs)
        # a refined design the finer grid refuses is not reported: its front design stands
        refine_notes = tuple(n if r.feasible else n + "; refused by the re-check on the finer grid: the front design stands"
                             for n, r in zip(refine_notes, refined))
        refined = tuple(r if r.feasible else front[i] for r, i in zip(refined, chosen))
    baseline = None
    try:
        base = _baseline(problem, fine)
        baseline = DesignPoint({}, base, not violations(settings, base), violations(settings, base))
    except Exception as exc:          # noqa: BLE001  (a problem whose own design cannot be evaluated: said so)
        baseline = DesignPoint({}, {}, False, (f"not evaluated: {type(exc).__name__}: {str(exc)[:120]}",))
    reference = None
    from .family import family_members
    members = family_members(problem.mechanism, family.axis, family.reference)
    if members is not None:
        ref_family = replace(family, values=dict(family.values) | family.member_values(members))
        x_ref = np.array([ref_family.values[v] for v in family.free])
        reference = _point(ref_family, x_ref, plain_metrics(replace(fine, family=ref_family), x_ref), settings)
    front, baseline, reference = _sized(problem, fine, front, baseline, reference)
    ok = bool(front)
    msg = (f"{problem.name}: {len(front)} Pareto designs pass the re-check on the finer grid "
           f"({len(rejected)} refused), {done} designs evaluated ({where}) in {wall:.1f} s, "
           f"{done / wall:.0f} designs/s" if ok else
           f"{problem.name}: no feasible design found in {done} evaluations ({len(rejected)} refused on re-check)")
    return DesignStudyResult(problem.name, settings, family, tuple(front), tuple(rejected), chosen, baseline, done, gens,
                             where, wall, done / wall if wall > 0 else float("nan"), tuple(history), refined, ok, msg,
                             {"study": len(smp.psi), "recheck": len(fine.samples.psi)}, reference, tuple(refine_notes))


def study_drives(problem, settings: DesignSettings):
    """The catalogue's :class:`~.quick_drives.DriveTable` of the study (``[selection]``'s catalogue and
    options); None when it cannot be built and no drive objective needs it (the re-check then reports no
    quick drive mass)."""
    from ..errors import ShoulderCtrlError
    from .quick_drives import design_catalog, drive_table
    try:
        catalog, options = design_catalog(problem)
        return drive_table(catalog, direct_drive=options.direct_drive, max_inertia_ratio=options.max_inertia_ratio)
    except ShoulderCtrlError:
        if uses_drives(settings):
            raise
        return None


def _free(family: Family, pt: DesignPoint) -> np.ndarray:
    return np.array([pt.variables[v] for v in family.free])


def _baseline(problem, fine: Context) -> dict:
    """The metrics of the problem's own mechanism (its own mass model) on the re-check grid: the same
    plain path with its own parameters (mass moving: its links, platform and payload)."""
    from .evaluate import plain_metrics_of
    return plain_metrics_of(fine, problem.mechanism)


def _sized(problem, fine: Context, front: list, baseline, reference):
    """The front's designs, the problem's own design and its geometry with arcs with their drives sized
    (:mod:`.drives`, on the re-check's task samples); a sizing that cannot run says why in ``drives``."""
    from .drives import drive_sizing, task_cycle
    try:
        from ..motors.catalog import candidates
        from .quick_drives import design_catalog
        catalog, options = design_catalog(problem)
        cand = candidates(catalog, direct_drive=options.direct_drive)
        cycle = task_cycle(fine.samples)
    except Exception as exc:          # noqa: BLE001  (no catalogue: the study stands without drives)
        why = {"error": f"{type(exc).__name__}: {str(exc)[:160]}"}
        mark = lambda pt: pt if pt is None else replace(pt, drives=why)     # noqa: E731
        return [mark(p) for p in front], mark(baseline), mark(reference)
    fam = fine.family

    def size(pt, mech):
        interrupts.check()
        try:
            return replace(pt, drives=drive_sizing(problem, mech, cycle, catalog, cand, options))
        except Exception as exc:      # noqa: BLE001  (one design's sizing failing is said in its row)
            return replace(pt, drives={"error": f"{type(exc).__name__}: {str(exc)[:160]}"})

    front = [size(p, fam.mechanism(_free(fam, p))) for p in front]
    if baseline is not None and baseline.metrics:
        baseline = size(baseline, problem.mechanism)
    if reference is not None:
        ref_family = replace(fam, values=dict(fam.values) | {v: reference.variables[v] for v in fam.values})
        reference = size(reference, ref_family.mechanism(_free(ref_family, reference)))
    return front, baseline, reference
