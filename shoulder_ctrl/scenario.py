"""Simulation scenarios (``sims/*.toml``): loading, validation and running.

``load_scenario(path)`` reads and validates a scenario file with :class:`~shoulder_ctrl.config.Node`
(unknown keys are rejected; every error is one line naming the file, key path, value and rule)
and returns a :class:`Scenario`; ``run_scenario(path_or_scenario)`` builds the models, the
controller and the reference and returns the :class:`~shoulder_ctrl.simulation.SimulationResult`.

Schema (SI units, angles in rad; every table but ``[controller]`` is optional)::

    name = "paper_computed_torque"        # default: the file's stem
    description = "..."
    problem = "../problems/zhang2015_shoulder.toml"   # relative to this file
    duration = 5.0                        # s (default: the reference's duration ...)
    extra_time = 0.5                      # s (... plus this, the final posture held at rest)

    [reference]
    kind = "motion"                       # the problem's [motion] ...
    # kind = "plan", method = "topp"      # ... shoulder_ctrl.timing.plan(problem, method=...) ...
    # kind = "csv", file = "ref.csv"      # ... columns t, alpha, beta, gamma
    #                                     #     [, dalpha, dbeta, dgamma[, ddalpha, ddbeta, ddgamma]]
    # kind = "trajectory", file = "timing_law.json"   # ... a planned trajectory's exact timing law
    #                                     #     (shoulder_ctrl.timing.law; the main job's deploy/)

    [controller]
    kind = "computed_torque"              # pd_feedforward | computed_torque | qp_computed_torque | zero_torque
    kp = 900                              # one number or 3; N*m/rad (joint space) or 1/s^2 (task space)
    kd = 60                               # N*m*s/rad or 1/s
    # or: bandwidth = 30 (rad/s), damping = 1  -> controllers.default_gains
    weight = "identity"                   # qp only: "identity" or "mass"
    eps = 1e-7                            # qp only: OSQP tolerance

    [control]
    rate = 1000.0                         # Hz
    substeps = 1                          # RK4 steps per tick
    sampling = "zoh"                      # or "continuous" (exact state only)
    method = "auto"                       # "compiled" | "python"

    [sensors]
    kind = "exact"                        # or "encoders"
    counts_per_rev = 131072               # per motor revolution, one number or 3 (0: ideal)
    noise_std = 0.0                       # rad at the joint, one number or 3
    delay_ticks = 0
    velocity_cutoff = 200.0               # Hz (omit: raw differences)
    seed = 1

    [actuators]
    lag = 0.0                             # s, first-order torque loop
    saturate = true

    [mismatch]                            # the plant differs from the controller's model
    payload_scale = 1.2                   # plant payload: the problem's, mass and inertia x 1.2
    # or [mismatch.payload] mass = ..., com = [3], inertia = [[3x3]] (platform frame)

    [initial]
    offset = [0.0872665, 0.0, 0.0]        # psi(0) - psi_ref(0), rad
    rate_offset = [0.0, 0.0, 0.0]         # rad/s

    [disturbance]                         # a joint torque pulse
    torque = [0.05, 0.0, 0.0]             # N*m
    start = 1.0                           # s
    duration = 0.05                       # s

    [criteria]                            # success also needs these (optional)
    max_error_deg = 6.0
    rms_error_deg = 1.0
    final_error_deg = 0.1
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from .config import Node, _fmt, read_csv_table, read_toml, resolve_inside
from .errors import InputError, ProblemFileError, SolverError
from .mechanism import RigidBody
from .problem import MAX_DURATION, Problem, _rigid_body, load_problem
from .simulation import Disturbance, SensorSettings, SimulationResult, SimulationSettings, simulate
from .controllers import CONTROLLER_KINDS

#: the keys of each table of a scenario file (their one definition: "unknown key" messages list them)
SCHEMA = {
    "": ("name", "description", "problem", "duration", "extra_time", "reference", "controller", "control",
         "sensors", "actuators", "mismatch", "initial", "disturbance", "criteria"),
    "reference": ("kind", "method", "file"),
    "controller": ("kind", "kp", "kd", "bandwidth", "damping", "weight", "eps"),
    "control": ("rate", "substeps", "sampling", "method"),
    "sensors": ("kind", "counts_per_rev", "noise_std", "delay_ticks", "velocity_cutoff", "seed"),
    "actuators": ("lag", "saturate"),
    "mismatch": ("payload_scale", "payload"),
    "mismatch.payload": ("mass", "com", "inertia"),
    "initial": ("offset", "rate_offset"),
    "disturbance": ("torque", "start", "duration"),
    "criteria": ("max_error_deg", "rms_error_deg", "final_error_deg"),
}

_CSV_COLS = ["t", "alpha", "beta", "gamma"]
_CSV_D = ["dalpha", "dbeta", "dgamma"]
_CSV_DD = ["ddalpha", "ddbeta", "ddgamma"]


@dataclass(frozen=True)
class TableReference:
    """A reference from samples: C2 cubic spline, or cubic Hermite when rates are given.

    Parameters
    ----------
    t : ndarray (N,)
        Strictly increasing times, s (shifted to start at 0).
    psi : ndarray (N, 3)
        rad.
    dpsi, ddpsi : ndarray (N, 3) or None
        rad/s, rad/s^2. With dpsi the position is a cubic Hermite spline through (psi, dpsi);
        with ddpsi the acceleration is interpolated linearly from it.
    """

    t: np.ndarray
    psi: np.ndarray
    dpsi: np.ndarray | None = None
    ddpsi: np.ndarray | None = None
    kind: str = "table"

    def __post_init__(self):
        from scipy.interpolate import CubicHermiteSpline, CubicSpline
        t = np.asarray(self.t, float) - float(self.t[0])
        object.__setattr__(self, "t", t)
        if self.dpsi is not None:
            sp = CubicHermiteSpline(t, self.psi, self.dpsi, axis=0)
        else:
            sp = CubicSpline(t, self.psi, axis=0, bc_type="natural")
        object.__setattr__(self, "_spline", sp)

    @property
    def duration(self) -> float:
        return float(self.t[-1])

    def sample(self, t):
        """psi, dpsi, ddpsi at times t (N,), each (N, 3)."""
        t = np.atleast_1d(np.asarray(t, float))
        sp = self._spline
        if self.ddpsi is not None:
            dd = np.stack([np.interp(t, self.t, self.ddpsi[:, j]) for j in range(3)], axis=1)
        else:
            dd = sp(t, 2)
        return sp(t), sp(t, 1), dd


def read_csv_reference(path: Path, node: Node | None = None, key: str = "file") -> TableReference:
    """Read a CSV reference (header t, alpha, beta, gamma [, dalpha.., ddalpha..]).

    Parameters
    ----------
    path : Path
        The CSV file.
    node, key : Node and str, optional
        The scenario table and key that name the file (for messages).

    Raises
    ------
    ProblemFileError
        One line; the file's content is never quoted.
    """
    where = node.where(key) if node is not None else str(path)
    if not Path(path).is_file():
        raise ProblemFileError(f"{where}: file not found")
    cols, data = read_csv_table(Path(path), _CSV_COLS, (_CSV_D, _CSV_DD), where=where)
    has_d, has_dd = len(cols) >= 7, len(cols) >= 10
    if len(data) < 4:
        raise ProblemFileError(f"{where}: a CSV reference needs at least 4 rows, found {len(data)}")
    if np.any(np.diff(data[:, 0]) <= 0):
        k = int(np.argmax(np.diff(data[:, 0]) <= 0))
        raise ProblemFileError(f"{where}: line {k + 3}: t = {data[k + 1, 0]:g} s: times must be strictly increasing")
    return TableReference(data[:, 0], data[:, 1:4], data[:, 4:7] if has_d else None,
                          data[:, 7:10] if has_dd else None)


def read_timing_law(path: Path, node: Node | None = None, key: str = "file"):
    """The trajectory of a timing-law JSON file (:func:`shoulder_ctrl.timing.law.trajectory_from_law`).

    Raises
    ------
    ProblemFileError
        One line naming the key: missing, not JSON, or not a timing law (the file's content is never quoted).
    """
    import json
    where = node.where(key) if node is not None else str(path)
    if not Path(path).is_file():
        raise ProblemFileError(f"{where}: file not found")
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise ProblemFileError(f"{where}: not a readable JSON file ({type(exc).__name__})") from None
    from .timing.law import trajectory_from_law
    try:
        return trajectory_from_law(data)
    except InputError as exc:
        raise ProblemFileError(f"{where}: {exc}") from None


@dataclass(frozen=True)
class Scenario:
    """A validated scenario file (see the module docstring for the schema).

    Attributes
    ----------
    name, description : str
    path : Path
    problem : Problem
    reference : dict
        {"kind": "motion"} | {"kind": "plan", "method": str} | {"kind": "csv" or "trajectory", "file": Path}
    controller : dict
        {"kind", "kp", "kd", "bandwidth", "damping", "weight", "eps"} (absent keys omitted)
    settings : SimulationSettings
    plant_payload : RigidBody or None
        The plant's payload when it differs from the problem's (``[mismatch]``), else None.
    mismatch : dict
    criteria : dict
    """

    name: str
    path: Path
    problem: Problem
    reference: dict
    controller: dict
    settings: SimulationSettings
    plant_payload: RigidBody | None = None
    mismatch: dict = field(default_factory=dict)
    criteria: dict = field(default_factory=dict)
    description: str = ""
    extra_time: float = 0.0


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario file.

    Raises
    ------
    ProblemFileError
        On any unknown key, wrong type, missing required key or invalid value.
    """
    path = Path(path)
    root = read_toml(path)
    if not root.has("problem") and root.has("mechanism"):
        raise ProblemFileError(f"{path}: this is a problem file, not a scenario: a scenario names its "
                               "problem with problem = \"...\" (see sims/*.toml)")
    root.allow(*SCHEMA[""])
    for key in SCHEMA:                   # each table's keys before any work (loading the problem)
        if key and "." not in key and isinstance(root.data.get(key), dict):
            root.table(key).allow(*SCHEMA[key])
    name = root.name("name", path.stem)
    description = root.str("description", "", allow_empty=True)
    if not root.has("problem") and root.has("mechanism"):
        raise ProblemFileError(f"{path}: this is a problem file, not a scenario: a scenario names its "
                               "problem with problem = \"...\" (see sims/*.toml)")
    prob_rel = root.str("problem")
    if len(prob_rel) > 4096 or any(not ch.isprintable() for ch in prob_rel):
        raise root.error("problem", prob_rel, "must name a file: at most 4096 printable characters")
    prob_path = (path.parent / prob_rel)
    try:
        found = prob_path.is_file()
    except OSError as exc:               # a name too long for the file system
        raise root.error("problem", prob_rel, f"cannot name a file ({exc.strerror})") from None
    if not found:
        raise root.error("problem", prob_rel, f"file not found ({_fmt(str(prob_path))})")
    try:
        problem = load_problem(prob_path)
    except ProblemFileError as exc:      # the file itself is unusable: the key that names it is to blame
        own = str(exc).removeprefix(f"{prob_path}: ")
        if own.startswith(("not valid TOML", "cannot be read", "file is ", "this is a scenario")):
            raise root.error("problem", prob_rel, f"must name a problem file (TOML): {own}") from None
        raise
    duration = root.float("duration", None, gt=0, le=MAX_DURATION)
    extra_time = root.float("extra_time", 0.0, ge=0, le=MAX_DURATION)
    if duration is not None and extra_time:
        raise root.error("extra_time", extra_time, "give either duration or extra_time, not both")

    ref, csv_duration = {"kind": "motion"}, 0.0
    if root.has("reference"):
        rn = root.table("reference")
        kind = rn.str("kind", choices=("motion", "plan", "csv", "trajectory"))
        ref = {"kind": kind}
        if kind == "plan":
            from .timing.options import METHODS
            ref["method"] = rn.str("method", "topp", choices=METHODS)
        elif kind == "csv":
            ref["file"] = resolve_inside(rn, "file", path.parent)
            csv_duration = read_csv_reference(ref["file"], rn, "file").duration     # validate now
        elif kind == "trajectory":
            ref["file"] = resolve_inside(rn, "file", path.parent)
            csv_duration = read_timing_law(ref["file"], rn, "file").duration      # validate now
        rn.finish(SCHEMA["reference"])
    if ref["kind"] == "motion" and problem.motion is None:
        raise ProblemFileError(f"{path}: reference.kind = 'motion': the problem {prob_rel} has no [motion]")

    cn = root.table("controller")
    kind = cn.str("kind", choices=CONTROLLER_KINDS)
    ctrl = {"kind": kind}
    if kind != "zero_torque":
        has_gains = cn.has("kp") or cn.has("kd")
        has_bw = cn.has("bandwidth") or cn.has("damping")
        if has_gains and has_bw:
            raise cn.error("bandwidth", cn.data.get("bandwidth", cn.data.get("damping")),
                           "give either kp and kd or bandwidth and damping, not both")
        if has_gains:
            ctrl["kp"] = cn.vector("kp", 3, broadcast=True, ge=0, le=1e9)
            ctrl["kd"] = cn.vector("kd", 3, broadcast=True, ge=0, le=1e9)
        else:
            ctrl["bandwidth"] = cn.float("bandwidth", 30.0, gt=0, le=1e4)     # rad/s
            ctrl["damping"] = cn.float("damping", 1.0, gt=0, le=100)
    if kind == "qp_computed_torque":
        ctrl["weight"] = cn.str("weight", "identity", choices=("identity", "mass"))
        ctrl["eps"] = cn.float("eps", 1e-7, gt=0, lt=1e-2)
    cn.finish(SCHEMA["controller"])

    rate, substeps, sampling, method = 1000.0, 1, "zoh", "auto"
    if root.has("control"):
        c = root.table("control")
        rate = c.float("rate", rate, gt=0, le=1e5)      # Hz
        substeps = c.int("substeps", substeps, ge=1, le=1000)
        sampling = c.str("sampling", sampling, choices=("zoh", "continuous"))
        method = c.str("method", method, choices=("auto", "compiled", "python"))
        c.finish(SCHEMA["control"])

    sensors = SensorSettings()
    if root.has("sensors"):
        s = root.table("sensors")
        skind = s.str("kind", choices=("exact", "encoders"))
        if skind == "exact":
            sensors = SensorSettings("exact")
        else:
            sensors = SensorSettings(
                "encoders",
                counts_per_rev=tuple(s.vector("counts_per_rev", 3, np.zeros(3), broadcast=True, ge=0, le=2.0 ** 32)),
                noise_std=tuple(s.vector("noise_std", 3, np.zeros(3), broadcast=True, ge=0, le=1.0)),   # rad
                delay_ticks=s.int("delay_ticks", 0, ge=0, le=1000),
                velocity_cutoff=s.float("velocity_cutoff", None, gt=0, le=1e5),   # Hz
                seed=s.int("seed", 0, ge=0))
        s.finish(SCHEMA["sensors"])

    lag, saturate = 0.0, True
    if root.has("actuators"):
        a = root.table("actuators")
        lag = a.float("lag", 0.0, ge=0, le=10.0)
        saturate = a.bool("saturate", True)
        a.finish(SCHEMA["actuators"])

    plant_payload, mismatch = None, {}
    if root.has("mismatch"):
        mn = root.table("mismatch")
        if mn.has("payload_scale") and mn.has("payload"):
            raise mn.error("payload", "{...}", "give either payload_scale or [mismatch.payload], not both")
        if mn.has("payload_scale"):
            scale = mn.float("payload_scale", gt=0, le=100)
            base = problem.mechanism.payload
            if base is None:
                raise mn.error("payload_scale", scale, f"the problem {prob_rel} has no [payload] to scale")
            plant_payload = RigidBody(base.name, base.mass * scale, base.com, base.inertia * scale)
            mismatch = {"payload_scale": scale}
        elif mn.has("payload"):
            pn = mn.table("payload")
            plant_payload = _rigid_body(pn, "payload")
            pn.finish(SCHEMA["mismatch.payload"])
            mismatch = {"payload": {"mass": plant_payload.mass, "com": plant_payload.com.tolist(),
                                    "inertia": plant_payload.inertia.tolist()}}
        mn.finish(SCHEMA["mismatch"])

    offset, rate_offset = np.zeros(3), np.zeros(3)
    if root.has("initial"):
        i = root.table("initial")
        offset = i.vector("offset", 3, offset, ge=-np.pi, le=np.pi)                  # rad
        rate_offset = i.vector("rate_offset", 3, rate_offset, ge=-100, le=100)      # rad/s
        i.finish(SCHEMA["initial"])

    disturbance = None
    if root.has("disturbance"):
        d = root.table("disturbance")
        disturbance = Disturbance(tuple(d.vector("torque", 3, ge=-1e5, le=1e5)), d.float("start", ge=0, le=MAX_DURATION),
                                  d.float("duration", ge=0, le=MAX_DURATION))
        d.finish(SCHEMA["disturbance"])

    criteria = {}
    if root.has("criteria"):
        cr = root.table("criteria")
        for key in ("max_error_deg", "rms_error_deg", "final_error_deg"):
            if cr.has(key):
                criteria[key] = cr.float(key, gt=0, le=180)
        cr.finish(SCHEMA["criteria"])
    root.finish(SCHEMA[""])

    span = duration if duration is not None else (
        problem.motion.duration + extra_time if ref["kind"] == "motion" else
        csv_duration + extra_time if ref["kind"] in ("csv", "trajectory") else None)
    if sampling == "continuous" and (sensors.kind != "exact" or lag > 0):
        raise ProblemFileError(f"{path}: control.sampling = 'continuous': needs sensors.kind = 'exact' and "
                               "actuators.lag = 0")
    if method == "compiled" and kind == "qp_computed_torque":
        raise ProblemFileError(f"{path}: control.method = 'compiled': needs a controller with a symbolic law "
                               f"(not {kind!r}, whose QP has no CasADi expression; use 'auto')")
    settings = SimulationSettings(duration=duration, control_rate=rate, substeps=substeps, sensors=sensors,
                                  actuator_lag=lag, saturate=saturate, initial_offset=tuple(offset),
                                  initial_rate_offset=tuple(rate_offset), disturbance=disturbance,
                                  sampling=sampling, method=method)
    if span is not None:                    # a planned reference is checked after planning (simulation.loop)
        try:
            settings.integration_steps(span)
        except InputError as exc:
            raise ProblemFileError(f"{path}: {exc}") from None
    return Scenario(name, path, problem, ref, ctrl, settings, plant_payload, mismatch, criteria, description,
                    extra_time)


def build_reference(scenario: Scenario):
    """The reference object of a scenario (``.duration``, ``.sample(t)``).

    Raises
    ------
    InputError
        ``kind = "plan"`` without :mod:`shoulder_ctrl.timing`.
    SolverError
        The planner failed.
    """
    ref = scenario.reference
    if ref["kind"] == "motion":
        return scenario.problem.motion
    if ref["kind"] == "csv":
        return read_csv_reference(Path(ref["file"]))
    if ref["kind"] == "trajectory":
        return read_timing_law(Path(ref["file"]))
    try:
        from . import timing
    except ImportError as exc:
        raise InputError(f"{scenario.path}: reference.kind = 'plan' needs shoulder_ctrl.timing, which is not "
                         f"available ({exc})") from None
    result = timing.plan(scenario.problem, method=ref["method"])
    if not getattr(result, "success", False):
        raise SolverError(f"{scenario.path}: timing.plan(method={ref['method']!r}) failed: "
                          f"{getattr(result, 'message', 'no message')}")
    return result.trajectory


def build_controller(kind: str, model, spec: dict):
    """A controller of ``kind`` on ``model`` from a scenario's ``[controller]`` table (dict)."""
    from .controllers import default_gains, make_controller
    if kind == "zero_torque":
        return make_controller(kind, model)
    if "kp" in spec:
        kp, kd = spec["kp"], spec["kd"]
    else:
        kp, kd = default_gains(model, kind, spec.get("bandwidth", 30.0), spec.get("damping", 1.0))
    options = {k: spec[k] for k in ("weight", "eps") if k in spec and kind == "qp_computed_torque"}
    return make_controller(kind, model, kp, kd, **options)


def plant_model_for(scenario: Scenario, model):
    """The plant model: ``model`` itself, or one with the scenario's mismatched payload."""
    if scenario.plant_payload is None:
        return model
    from .model import build_model
    return build_model(scenario.problem.mechanism.with_payload(scenario.plant_payload))


def apply_criteria(result: SimulationResult, criteria: dict) -> SimulationResult:
    """Mark the result failed when a tracking criterion of the scenario is not met."""
    if not criteria or not result.success:
        return result
    m = result.metrics()
    broken = [f"{k} = {m[k]:.4g} > {v:g}" for k, v in criteria.items() if m[k] is None or m[k] > v]
    if broken:
        return replace(result, success=False, message=f"{result.message}; criteria not met: {', '.join(broken)}")
    return result


def run_scenario(scenario: Scenario | str | Path, *, progress=None, method: str | None = None,
                 compile: bool = True) -> SimulationResult:
    """Load (if a path), build and simulate a scenario.

    Parameters
    ----------
    scenario : Scenario or path
    progress : callable(done_ticks, total_ticks), optional
    method : {"auto", "compiled", "python"}, optional
        Overrides the scenario's ``control.method``.
    compile : bool
        Compile the models' Functions to C first (cached on disk).

    Returns
    -------
    SimulationResult
    """
    sc = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    model = sc.problem.model
    if compile:
        model.compile()
    plant = plant_model_for(sc, model)
    if compile and plant is not model:
        plant.compile()
    reference = build_reference(sc)
    controller = build_controller(sc.controller["kind"], model, sc.controller)
    settings = sc.settings if method is None else replace(sc.settings, method=method)
    if settings.duration is None and sc.extra_time > 0:
        settings = replace(settings, duration=float(reference.duration) + sc.extra_time)
    result = simulate(model, controller, reference, settings, plant_model=plant, progress=progress, name=sc.name)
    return apply_criteria(result, sc.criteria)
