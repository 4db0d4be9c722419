"""The one-call study: settings from ``[selection]`` and the command line, then catalogue to ranking.

:func:`study_settings` merges the problem's ``[selection]`` table with command-line overrides;
:func:`run_study` loads the catalogue, sizes every candidate on the cycles and optionally runs
the co-design; :func:`stage_study` is the main job's variant (it reuses the plan stage's
trajectory and falls back to the other cycles when the reference cycle cannot be planned).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

from ..config import Node, _fmt, resolve_inside
from ..errors import InfeasibleError, InputError, ProblemFileError, SolverError
from .catalog import load_catalog
from .loads import DutyCycle, cycle_from_motion, read_cycle_csv
from .options import MAX_AMBIENT_C, OBJECTIVES, SizingOptions
from .pareto import CodesignOptions, codesign
from .selection import SelectionResult, select


#: smallest sample spacing of a duty cycle, s
MIN_DT_S = 1e-6
#: largest sample spacing of a duty cycle, s (a coarser grid steps over the torque peaks)
MAX_DT_S = 1.0
#: the longest rest at the final posture per cycle, s (one day)
MAX_DWELL_S = 86_400.0
#: ``[selection] catalog`` value naming the shipped catalogue (any other value is a file
#: relative to the problem's folder)
SHIPPED_CATALOG = "shipped"
#: the most bins of the thermal model's loss profile per cycle: its work holds (samples x bins)
#: floats, 0.8 GB at MAX_CYCLE_SAMPLES; the thermal time constants are seconds, so a bin of a
#: thousandth of the period resolves them
MAX_THERMAL_BINS = 1000
#: the most duty cycles a study sizes on (each is a full evaluation of every candidate)
MAX_CYCLES = 20
#: every key of a problem's ``[selection]`` table (its one definition; messages list them all)
SELECTION_KEYS = ("catalog", "cycles", "dt", "dwell", "objective", "ambient_temperature_C", "copper_coefficient",
                  "magnet_coefficient", "max_inertia_ratio", "supply_voltage_V", "direct_drive", "thermal_bins",
                  "codesign", "codesign_method", "codesign_candidates", "codesign_refine",
                  # the closed loop over the top candidates (shoulder_ctrl.selection_loop.loop_settings)
                  "closed_loop_candidates", "closed_loop_objective", "weights")


@dataclass(frozen=True)
class StudySettings:
    """Everything a study needs besides the problem (from ``[selection]`` and the CLI).

    Attributes
    ----------
    catalog : Path or None
        None: the shipped catalogue.
    cycles : tuple of str
    dt, dwell : float
        s.
    sizing : SizingOptions
    codesign : CodesignOptions or None
        None: no co-design.
    """

    catalog: Path | None = None
    cycles: tuple = ()
    dt: float = 1e-3
    dwell: float = 0.0
    sizing: SizingOptions = field(default_factory=SizingOptions)
    codesign: CodesignOptions | None = None
    #: (cycle, message start) of each CSV cycle the problem file names: its confined path and the key
    #: that names it (``p.toml: selection.cycles[0] = 'a.csv'``), for messages that blame that key
    cycle_keys: tuple = ()


def default_cycles(problem) -> tuple:
    """The reference cycle (the problem's [path] timed by the problem's own method, ``"plan:METHOD"``:
    the plan the main job's plan stage makes) and the problem's motion, when present."""
    out = []
    if "path" in problem.raw:
        from ..timing.options import default_method
        out.append(f"plan:{default_method(problem)}")
    if problem.motion is not None:
        out.append("motion")
    return tuple(out)


def study_settings(problem, *, catalog=None, cycles=None, objective=None, dt=None, dwell=None,
                   ambient=None, codesign=None, max_inertia_ratio=None) -> StudySettings:
    """Merge the problem's ``[selection]`` table (validated) with command-line overrides.

    ``[selection]`` keys: catalog (a file inside the problem file's folder, relative to it, or
    ``"shipped"``), cycles (list of specifications), dt, dwell (s), objective, ambient_temperature_C, copper_coefficient,
    magnet_coefficient, max_inertia_ratio, supply_voltage_V, direct_drive, thermal_bins,
    codesign (bool), codesign_method, codesign_candidates, codesign_refine.
    """
    raw = problem.raw.get("selection", {})
    if not isinstance(raw, dict):
        raise ProblemFileError(f"{problem.path}: selection = {raw!r}: must be a table")
    node = Node(raw, str(problem.path), "selection")
    node.allow(*SELECTION_KEYS)
    cat_path = None
    if node.has("catalog") and node.str("catalog") != SHIPPED_CATALOG:   # confined like a CSV reference
        cat_path = resolve_inside(node, "catalog", Path(problem.path).parent)
    cyc, cycle_keys = _file_cycles(node, Path(problem.path).parent)
    base = SizingOptions()
    kw = {}
    for key, lo in (("ambient_temperature_C", {"gt": -273.15, "le": MAX_AMBIENT_C}), ("copper_coefficient", {"ge": 0}),
                    ("magnet_coefficient", {"le": 0}), ("max_inertia_ratio", {"gt": 0}),
                    ("supply_voltage_V", {"gt": 0})):
        if node.has(key):
            if key == "max_inertia_ratio" and node.data.get(key) == "inf":
                node.str(key)
                kw[key] = math.inf
            else:
                kw[key] = node.float(key, **lo)
    if node.has("objective"):
        kw["objective"] = node.str("objective", choices=OBJECTIVES)
    if node.has("direct_drive"):
        kw["direct_drive"] = node.bool("direct_drive")
    if node.has("thermal_bins"):
        kw["thermal_bins"] = node.int("thermal_bins", ge=4, le=MAX_THERMAL_BINS)
    f_dt = node.float("dt", 1e-3, ge=MIN_DT_S, le=MAX_DT_S)
    f_dwell = node.float("dwell", 0.0, ge=0, le=MAX_DWELL_S)
    do_codesign = node.bool("codesign", False)
    ckw = {}
    if node.has("codesign_method"):
        from ..timing.options import METHODS      # checked here, before any sizing work
        ckw["method"] = node.str("codesign_method", choices=METHODS)
    if node.has("codesign_candidates"):
        ckw["candidates"] = node.str("codesign_candidates", choices=("mass-known", "all"))
    if node.has("codesign_refine"):
        ckw["refine"] = node.int("codesign_refine", ge=0, le=20)
    from ..selection_loop import loop_settings     # its keys checked here too, with the others
    loop_settings(problem)
    node.ignore("closed_loop_candidates", "closed_loop_objective", "weights")
    node.finish(SELECTION_KEYS)
    if objective is not None:
        kw["objective"] = objective
    if ambient is not None:
        kw["ambient_temperature_C"] = ambient
    if max_inertia_ratio is not None:
        kw["max_inertia_ratio"] = max_inertia_ratio
    sizing = dataclasses.replace(base, **kw)
    if dt is not None:
        f_dt = dt
    if dwell is not None:
        f_dwell = dwell
    if not (f_dt > 0 and math.isfinite(f_dt)):
        raise InputError(f"--dt = {f_dt:g} s: must be a finite number > 0")
    if f_dt < MIN_DT_S:         # refused before any planning; longer grids meet MAX_CYCLE_SAMPLES later
        raise InputError(f"--dt = {f_dt:g} s: must be >= {MIN_DT_S:g} s (finer sampling adds nothing to the checks)")
    if f_dt > MAX_DT_S:
        raise InputError(f"--dt = {f_dt:g} s: must be <= {MAX_DT_S:g} s (a coarser grid steps over the torque peaks)")
    if not 0 <= f_dwell <= MAX_DWELL_S:
        raise InputError(f"--dwell = {f_dwell:g} s: must be a number in [0, {MAX_DWELL_S:g}] s")
    if codesign is not None:
        do_codesign = codesign
    cycles_ = tuple(cycles) if cycles else (cyc or default_cycles(problem))
    if not cycles_:
        raise InputError(f"{problem.path}: no duty cycle: the problem has neither [path] nor [motion]; give --cycle FILE.csv")
    return StudySettings(Path(catalog) if catalog else cat_path, cycles_, float(f_dt), float(f_dwell), sizing,
                         CodesignOptions(**ckw) if do_codesign else None, () if cycles else cycle_keys)


def _file_cycles(node: Node, base: Path) -> tuple:
    """The ``cycles`` of ``[selection]``: each 'motion', 'plan' / 'plan:METHOD' or a CSV file confined to
    the problem's folder (as ``catalog``).

    Returns
    -------
    cycles : tuple of str or None
        None when the key is absent; a CSV entry becomes its resolved path.
    keys : tuple of (str, str)
        (resolved path, message start naming ``selection.cycles[i]``) of each CSV entry.
    """
    if not node.has("cycles"):
        return None, ()
    specs = node.strings("cycles")
    if not 1 <= len(specs) <= MAX_CYCLES:
        raise node.error("cycles", specs, f"must list 1 to {MAX_CYCLES} cycles")
    from ..timing.options import METHODS
    out, keys = [], []
    for i, spec in enumerate(specs):
        key = f"cycles[{i}]"
        text = spec.strip()
        if text == "motion" or text == "plan" or (text.startswith("plan:") and text[5:] in METHODS):
            out.append(text)
        elif text.startswith("plan:"):
            raise node.error(key, spec, "the method must be one of " + ", ".join(METHODS))
        elif text.lower().endswith(".csv"):
            target = str(resolve_inside(node, key, base, value=text))
            out.append(target)
            keys.append((target, f"{node.file}: {node.key_path(key)} = {_fmt(spec)}"))
        else:
            raise node.error(key, spec, "must be 'motion', 'plan:METHOD' (e.g. plan:topp) or a .csv file "
                             "relative to the problem file's folder")
    return tuple(out), tuple(keys)


def run_study(problem, settings: StudySettings, *, scheduler=None, progress=False,
              workers: int | None = None, context_cycles: Sequence[DutyCycle] = ()) -> SelectionResult:
    """Catalogue, cycles, checks, ranking and (optionally) co-design in one call.

    Parameters
    ----------
    problem : Problem
    settings : StudySettings
    scheduler : str, optional
        Dask scheduler address.
    progress : bool or callable
        Per step (sizing, co-design): counts and elapsed time, see :func:`~shoulder_ctrl.motors.select`.
    context_cycles : sequence of DutyCycle
        Ready cycles used instead of the specifications of the same name (the main job passes
        the trajectory its plan stage made as "plan:METHOD").
    """
    catalog = load_catalog(settings.catalog)
    ready = {c.name: c for c in context_cycles}
    named = dict(settings.cycle_keys)
    cycles = [ready.get(spec) or (read_cycle_csv(spec, dt=settings.dt, dwell=settings.dwell, where=named[spec])
                                  if spec in named else spec) for spec in settings.cycles]
    result = select(problem, catalog, cycles, settings.sizing, scheduler=scheduler, progress=progress,
                    dt=settings.dt, dwell=settings.dwell, workers=workers)
    if settings.codesign is not None:
        cd = codesign(problem, result.candidates, settings.sizing, settings.codesign, scheduler=scheduler,
                      progress=progress, dwell=settings.dwell, dt=settings.dt)
        result = dataclasses.replace(result, codesign=cd)
    return result


def stage_study(problem, settings: StudySettings, trajectory=None, *, method: str | None = None) -> SelectionResult:
    """The main job's study: :func:`run_study` on the plan stage's trajectory when there is one.

    Parameters
    ----------
    problem : Problem
    settings : StudySettings
        Usually ``study_settings(problem)``.
    trajectory : Trajectory, optional
        The plan stage's time-optimal trajectory; sampled as the cycle ``"plan:METHOD"`` when the
        settings ask for that cycle (instead of planning again): its name says the method that made it.
    method : str, optional
        The planner that made ``trajectory`` (default: the problem's own, as :func:`default_cycles`).

    Returns
    -------
    SelectionResult
        When the reference cycle cannot be planned here (no trajectory given) and other cycles
        are set, the study runs on those and its notes say so.

    Raises
    ------
    InfeasibleError, SolverError
        The planner fails and no other cycle is set (or the given trajectory's study fails).
    InputError
        As :func:`run_study`.
    """
    ready, extra = [], []
    if trajectory is not None:
        if method is None:
            from ..timing.options import default_method
            method = default_method(problem)
        if f"plan:{method}" in settings.cycles:
            ready.append(cycle_from_motion(trajectory, f"plan:{method}", dt=settings.dt, dwell=settings.dwell))
    try:
        result = run_study(problem, settings, context_cycles=ready)
    except (InfeasibleError, SolverError) as exc:
        rest = tuple(c for c in settings.cycles if not c.startswith("plan"))
        if not rest or ready:
            raise
        extra.append(f"the reference cycle could not be planned ({exc}); sized on {', '.join(rest)} only")
        result = run_study(problem, dataclasses.replace(settings, cycles=rest))
    if extra:
        result = dataclasses.replace(result, notes=tuple(extra) + result.notes)
    return result
