"""Settings of the design study: the problem's ``[design]`` table, validated by one rule per key
(one-line errors naming the file and key path, unknown keys with a did-you-mean), and the command
line's budget options.

The table (every angle in rad, lengths in m)::

    [design]
    objectives = ["cycle_time", "moving_mass", "min_dexterity"]   # from OBJECTIVES (cycle_time: time-optimal;
                                 # drive_mass, drive_cost: the catalogue's lightest covering drives, quick sizing)
    task = "path"                # "path" (the [path] at the quintic time scaling) or "motion"
    duration = 2.0               # s: the task's time scaling for the torques and drive feasibility
    max_tilt = 0.4               # the required orientation workspace: tilt cone ...
    torsion = [-0.4, 0.4]        # ... and torsion range (default: the problem's [workspace])
    resolution = 4               # tilt cells of the study's cone grid (the re-check doubles it)
    task_samples = 61            # samples along the task (the re-check takes 5 x as many)
    grid_points = 100            # intervals of the time-optimal timing (the re-check doubles them)
    working_mode = [1, 1, 1]     # default: the problem's
    population = 40
    evaluations = 1200           # budget: designs evaluated (and/or max_seconds)
    max_seconds = 120.0
    seed = 1
    chosen = 3                   # designs written as problem files (spread along the front)
    refine = false               # gradient refinement of the chosen designs
    family = "symmetric"         # or "free": every limb's axes and link angles its own (free_settings.py)

    [design.variables]           # a number (fixed) or [lower, upper] (optimised)
    alpha1 = [1.2, 1.9]
    ...                          # see family.VARIABLES; default: the problem's geometry, the arcs' defaults

    [design.constraints]
    min_reach_margin = 0.02      # rad: every limb's cones meet with this margin over the task and the cone
    min_singularity = 0.1        # the model's serial and parallel measures stay above this
    min_dexterity = 0.1          # 1/kappa of the omega -> dtheta map
    min_link_angle = 0.0         # rad between links of different limbs (0: no requirement)
    torque_headroom = 0.8        # the task's peak torque within this fraction of max_torque (default: [timing])
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from .family import UNITS, VARIABLES

#: [design] keys (their one definition: the unknown-key messages list them)
DESIGN_KEYS = ("objectives", "task", "duration", "max_tilt", "torsion", "resolution", "task_samples", "grid_points",
               "working_mode",
               "population", "evaluations", "max_seconds", "seed", "chosen", "refine", "variables", "constraints",
               "family")
#: the design families: "symmetric" (family.py, the default) and "free" (free_family.py)
FAMILIES = ("symmetric", "free")
CONSTRAINT_KEYS = ("min_reach_margin", "min_singularity", "min_dexterity", "min_link_angle", "torque_headroom")
#: objective -> (unit, sense): +1 minimised, -1 maximised
OBJECTIVES = {"cycle_time": ("s", 1), "scaled_time": ("s", 1), "moving_mass": ("kg", 1), "peak_torque": ("N*m", 1), "rms_torque": ("N*m", 1),
              "min_dexterity": ("1", -1), "gci": ("1", -1), "home_dexterity": ("1", -1), "drive_mass": ("kg", 1),
              "drive_cost": ("cost", 1)}
#: objectives of the catalogue's drives (:mod:`.quick_drives`): they add the constraint that a drive covers each joint
DRIVE_OBJECTIVES = ("drive_mass", "drive_cost")
TASKS = ("path", "motion")
#: defaults of the arcs' mass model when the table gives none: radii (m) and linear density (kg/m)
DEFAULT_ARCS = {"frame_radius": 0.10, "connecting_radius": 0.09, "linear_density": 0.63}
#: bounds of the geometric variables (rad) and of the mass model's
VARIABLE_BOUNDS = {"alpha1": (0.05, math.pi - 0.05), "alpha2": (0.05, math.pi - 0.05), "base_cone": (0.0, math.pi),
                   "platform_cone": (0.0, math.pi), "twist": (-2 * math.pi, 2 * math.pi),
                   "frame_radius": (1e-3, 10.0), "connecting_radius": (1e-3, 10.0), "linear_density": (1e-4, 1e3)}
DEFAULTS = {"resolution": 4, "task_samples": 61, "grid_points": 100, "population": 40, "evaluations": 1200,
            "max_seconds": None, "seed": 1, "chosen": 3, "refine": False, "min_reach_margin": 0.02, "min_singularity": 0.1,
            "min_dexterity": 0.1, "min_link_angle": 0.0}
MAX_POPULATION, MAX_EVALUATIONS, MAX_SAMPLES = 2000, 1_000_000, 2001


@dataclass(frozen=True)
class DesignSettings:
    """The design study's settings (validated).

    Attributes
    ----------
    objectives : tuple of str
        Names from :data:`OBJECTIVES`.
    task : str
        "path" or "motion".
    duration : float
        s; the task's time scaling for the torques and the drive check.
    max_tilt : float
        rad; tilt cone of the required workspace.
    torsion : (float, float)
        rad; torsion range.
    torsion_axis : ndarray (3,)
        The cone's torsion axis (the problem's ``[workspace]`` or its default).
    resolution, task_samples, grid_points : int
        Study grid: tilt cells of the cone, samples along the task, intervals of the time-optimal timing.
    working_mode : ndarray (3,)
    variables : dict
        name -> float (fixed) or (lower, upper) (free), every one of ``family.VARIABLES``.
    min_reach_margin, min_singularity, min_dexterity, min_link_angle, torque_headroom : float
        The constraints (rad, 1, 1, rad, fraction of max_torque).
    population, evaluations, seed, chosen : int
    max_seconds : float or None
    refine : bool
    family : str
        One of :data:`FAMILIES`; ``variables`` holds that family's variables.
    """

    objectives: tuple
    task: str
    duration: float
    max_tilt: float
    torsion: tuple
    torsion_axis: np.ndarray
    resolution: int
    task_samples: int
    grid_points: int
    working_mode: np.ndarray
    variables: dict
    min_reach_margin: float
    min_singularity: float
    min_dexterity: float
    min_link_angle: float
    torque_headroom: float
    population: int
    evaluations: int
    max_seconds: float | None
    seed: int
    chosen: int
    refine: bool
    family: str = "symmetric"

    @property
    def free(self) -> tuple:
        """The optimised variables, in the family's variable order (``family.VARIABLES`` or
        ``free_family.FREE_VARIABLES``)."""
        return tuple(v for v, b in self.variables.items() if isinstance(b, tuple))

    def summary(self) -> dict:
        """The settings as plain JSON values (SI units)."""
        return {"objectives": list(self.objectives), "task": self.task, "duration_s": self.duration,
                "max_tilt_rad": self.max_tilt, "torsion_rad": list(self.torsion),
                "torsion_axis": [float(v) for v in self.torsion_axis], "resolution": self.resolution,
                "task_samples": self.task_samples, "grid_points": self.grid_points,
                "working_mode": [int(m) for m in self.working_mode],
                "variables": {k: (list(v) if isinstance(v, tuple) else v) for k, v in self.variables.items()},
                "units": {v: _units(self.family)[v] for v in self.variables}, "family": self.family,
                "constraints": {k: getattr(self, k) for k in CONSTRAINT_KEYS},
                "population": self.population, "evaluations": self.evaluations, "max_seconds": self.max_seconds,
                "seed": self.seed, "chosen": self.chosen, "refine": self.refine}


def _units(family: str) -> dict:
    from .free_family import FREE_UNITS
    return FREE_UNITS if family == "free" else UNITS


def _number(node, key, *, lo=None, hi=None, lo_open=False, integer=False):
    v = node.data[key]
    kind = "an integer" if integer else "a number"
    if isinstance(v, bool) or not isinstance(v, int if integer else (int, float)) or not math.isfinite(v):
        raise node.error(key, v, f"must be {kind}" + ("" if integer else " (finite)"))
    if lo is not None and not (v > lo if lo_open else v >= lo):
        raise node.error(key, v, f"must be {'>' if lo_open else '>='} {lo:g}")
    if hi is not None and not v <= hi:
        raise node.error(key, v, f"must be <= {hi:g}")
    node.ignore(key)
    return int(v) if integer else float(v)


def _variables(node, defaults: dict) -> dict:
    """[design.variables]: a number (fixed) or [lower, upper]; the rest from ``defaults``."""
    node.allow(*VARIABLES)
    out = {}
    for name in VARIABLES:
        lo, hi = VARIABLE_BOUNDS[name]
        unit = UNITS[name]
        if not node.has(name):
            if defaults.get(name) is None:
                raise node.missing(name, "the problem's mechanism is not a symmetric design: give its value or "
                                         "bounds")
            out[name] = defaults[name]
            continue
        v = node.data[name]
        vals = v if isinstance(v, list) else [v]
        if len(vals) not in (1, 2) or (isinstance(v, list) and len(vals) != 2):
            raise node.error(name, v, f"must be a number ({unit}, fixed) or [lower, upper] ({unit}, optimised)")
        for x in vals:
            if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
                raise node.error(name, v, f"must be a number ({unit}, fixed) or [lower, upper] ({unit}, optimised)")
            if not lo <= x <= hi:
                raise node.error(name, v, f"must lie in [{lo:.6g}, {hi:.6g}] {unit}")
        if len(vals) == 2:
            if not vals[0] < vals[1]:
                raise node.error(name, v, "the lower bound must be below the upper bound")
            out[name] = (float(vals[0]), float(vals[1]))
        else:
            out[name] = float(vals[0])
        node.ignore(name)
    node.finish(VARIABLES)
    return out


def _constraints(node, headroom_default: float) -> dict:
    node.allow(*CONSTRAINT_KEYS)
    out = {k: DEFAULTS.get(k) for k in CONSTRAINT_KEYS}
    out["torque_headroom"] = headroom_default
    rules = {"min_reach_margin": dict(lo=0.0), "min_singularity": dict(lo=0.0, hi=1.0),
             "min_dexterity": dict(lo=0.0, hi=1.0), "min_link_angle": dict(lo=0.0, hi=math.pi),
             "torque_headroom": dict(lo=0.0, lo_open=True, hi=1.0)}
    for key in CONSTRAINT_KEYS:
        if node.has(key):
            out[key] = _number(node, key, **rules[key])
    node.finish(CONSTRAINT_KEYS)
    return out


def design_defaults(problem) -> dict:
    """The variables' defaults: the problem's geometry if it is a symmetric design of its family, the
    arcs' defaults (:data:`DEFAULT_ARCS`; ``rod_density`` of a rods mass model as the linear density)."""
    from .family import family_frame, family_members
    mech = problem.mechanism
    members = family_members(mech, *family_frame(mech)) or {}
    out = dict(DEFAULT_ARCS) | members
    mm = problem.raw.get("mass_model", {})
    if isinstance(mm, dict) and mm.get("kind") == "rods" and isinstance(mm.get("rod_density"), (int, float)):
        out["linear_density"] = float(mm["rod_density"])
    return out


def design_settings(problem, **overrides) -> DesignSettings:
    """The problem's ``[design]`` table, validated, then ``overrides`` (``evaluations``, ``max_seconds``,
    ``population``, ``seed``, ``refine``; None keeps the table's value).

    Raises
    ------
    ProblemFileError
        A bad key or value in the table (file, key path, value and rule; did-you-mean for unknown keys).
    InputError
        No ``[design]`` table, or a bad override (named by its option).
    """
    from ..config import Node, _fmt
    from ..errors import ProblemFileError
    from ..workspace.settings import _Bad, _check, workspace_settings
    raw = problem.raw.get("design")
    if raw is None:
        raise InputError(f"{problem.path}: no [design] table (see problems/design_shoulder.toml)")
    if not isinstance(raw, dict):
        raise ProblemFileError(f"{problem.path}: design = {_fmt(raw)}: must be a table")
    node = Node(raw, str(problem.path), "design")
    node.allow(*DESIGN_KEYS)
    ws = workspace_settings(problem)
    values = {}
    if node.has("objectives"):
        objs = node.strings("objectives")
        if not objs or len(set(objs)) != len(objs):
            raise node.error("objectives", objs, "must name one or more distinct objectives")
        for i, o in enumerate(objs):
            if o not in OBJECTIVES:
                import difflib
                close = difflib.get_close_matches(o, list(OBJECTIVES), n=1)
                hint = f"; did you mean {close[0]!r}?" if close else ""
                raise node.error(f"objectives[{i}]", o, "must be one of " + ", ".join(OBJECTIVES) + hint)
        values["objectives"] = tuple(objs)
        for i, o in enumerate(objs):
            if o in DRIVE_OBJECTIVES:
                why = _drive_objective_problem(problem, o)
                if why:
                    raise node.error(f"objectives[{i}]", o, why)
    has_path, has_motion = "path" in problem.raw, problem.motion is not None
    task = node.str("task", "path" if has_path else "motion", choices=TASKS)
    if (task == "path" and not has_path) or (task == "motion" and not has_motion):
        raise node.error("task", task, f"the problem has no [{task}] table")
    duration_default = problem.motion.duration if task == "motion" else None
    if node.has("duration"):
        duration = _number(node, "duration", lo=0.0, lo_open=True, hi=86_400.0)
    elif duration_default is None:
        raise node.missing("duration", "s: the time scaling of the [path] for the torques and the drive check")
    else:
        duration = float(duration_default)
    for key in ("max_tilt", "torsion", "resolution"):
        if node.has(key):
            try:
                values[key] = _check(key, node.data[key])
            except _Bad as exc:
                raise node.error(key, node.data[key], exc.rule) from None
            node.ignore(key)
    for key, lo, hi in (("task_samples", 3, MAX_SAMPLES), ("grid_points", 10, 1000), ("population", 4, MAX_POPULATION),
                        ("evaluations", 1, MAX_EVALUATIONS), ("seed", 0, 2 ** 32 - 1), ("chosen", 1, 20)):
        if node.has(key):
            values[key] = _number(node, key, lo=lo, hi=hi, integer=True)
    if node.has("max_seconds"):
        values["max_seconds"] = _number(node, "max_seconds", lo=0.0, lo_open=True, hi=86_400.0)
    if node.has("refine"):
        values["refine"] = node.bool("refine")
    mode = problem.mechanism.working_mode
    if node.has("working_mode"):
        mode = node.vector("working_mode", 3)
        for i, m in enumerate(mode):
            if m not in (1.0, -1.0):
                raise node.error(f"working_mode[{i}]", m, "must be +1 or -1")
    family = node.str("family", "symmetric", choices=FAMILIES)
    vnode = node.table("variables") if node.has("variables") else Node({}, node.file, "design.variables")
    if family == "free":
        from .free_settings import free_variables
        variables = free_variables(vnode, problem, design_defaults(problem))
    else:
        for key in ("u_tilt", "u_turn", "v_tilt", "v_turn"):
            if vnode.has(key):
                raise vnode.error(key, vnode.data[key], "a variable of the free family (design.family = 'free'), "
                                                        "not of the symmetric one")
        variables = _variables(vnode, design_defaults(problem))
    timing = problem.raw.get("timing", {})
    headroom = float(timing.get("torque_headroom", 1.0)) if isinstance(timing, dict) else 1.0
    constraints = _constraints(node.table("constraints") if node.has("constraints")
                               else Node({}, node.file, "design.constraints"), headroom)
    node.finish(DESIGN_KEYS)
    if not any(isinstance(v, tuple) for v in variables.values()):
        raise ProblemFileError(f"{problem.path}: design.variables: no variable is free: give one as [lower, upper]")
    for key, value in overrides.items():
        if value is None:
            continue
        if key not in ("evaluations", "max_seconds", "population", "seed", "refine"):
            raise TypeError(f"design_settings: unknown setting {key!r}")
        values[key] = _override(key, value)
    d = DEFAULTS
    return DesignSettings(
        values.get("objectives", ("cycle_time", "moving_mass", "min_dexterity")), task, duration,
        values.get("max_tilt", ws.max_tilt), tuple(values.get("torsion", ws.torsion)), ws.torsion_axis,
        values.get("resolution", d["resolution"]), values.get("task_samples", d["task_samples"]),
        values.get("grid_points", d["grid_points"]),
        np.asarray(mode, float), variables, constraints["min_reach_margin"], constraints["min_singularity"],
        constraints["min_dexterity"], constraints["min_link_angle"], constraints["torque_headroom"],
        values.get("population", d["population"]), values.get("evaluations", d["evaluations"]),
        values.get("max_seconds", d["max_seconds"]), values.get("seed", d["seed"]), values.get("chosen", d["chosen"]),
        values.get("refine", d["refine"]), family)


def _drive_objective_problem(problem, objective: str) -> str:
    """Why the catalogue of the design study (``[selection] catalog``, default the shipped one) cannot give
    ``objective`` ('' when it can): no usable configuration, or (``drive_cost``) rows without a cost."""
    from ..errors import ShoulderCtrlError
    from .quick_drives import design_catalog, drive_table, unpriced
    try:
        catalog, options = design_catalog(problem)
        drive_table(catalog, direct_drive=options.direct_drive)
        why = unpriced(catalog, direct_drive=options.direct_drive) if objective == "drive_cost" else ""
    except ShoulderCtrlError as exc:
        return f"needs the catalogue's drives: {exc}"
    return f"{why}: price every row or drop the objective" if why else ""


def _override(key: str, value):
    """A command-line override, checked by the table's rule; an InputError naming it else."""
    if key == "refine":
        return bool(value)
    if key == "max_seconds":
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not (0 < value <= 86_400.0):
            raise InputError(f"max_seconds = {value!r}: must be in (0, 86400] s")
        return float(value)
    lo, hi = {"evaluations": (1, MAX_EVALUATIONS), "population": (4, MAX_POPULATION), "seed": (0, 2 ** 32 - 1)}[key]
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
        raise InputError(f"{key} = {value!r}: must be an integer in [{lo}, {hi}]")
    return int(value)
