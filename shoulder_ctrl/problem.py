"""Problem files: the mechanism, its mass model, actuators and a motion, read from TOML.

``load_problem(path)`` parses and validates the file (every error is a one-line
:class:`~shoulder_ctrl.errors.ProblemFileError` naming the file, key path, value and rule) and
returns a :class:`Problem`. Nothing is computed while loading; ``problem.model`` builds the
CasADi model on first access and keeps it.

Schema (SI units, angles in rad)::

    name = "..."                      # optional
    description = "..."               # optional
    gravity = [0, 0, -9.8]            # m/s^2, fixed frame

    [mechanism]
    base_axes = [[1,0,0],[0,1,0],[0,0,1]]       # U_i, unit (any directions through O)
    platform_axes = [[0,0,1],[1,0,0],[0,1,0]]   # V_i0, unit, in the platform frame (= fixed frame at psi = 0)
    working_mode = [1, 1, 1]                     # m_i = sign of W_i . (U_i x V_i)
    link_angles = [1.5708, 1.5708]               # optional: (alpha1, alpha2) = (angle(U_i, W_i), angle(W_i, V_i)),
                                                 # rad, one pair or 3 pairs; default 90 deg (the paper's shoulder);
                                                 # psi = 0 must assemble: |a1 - a2| <= angle(U_i, V_i0) <= a1 + a2

    [mass_model]
    kind = "rods"                     # the paper's thin rods ...
    l1 = 0.080                        # m, a-b and d-e
    l2 = 0.050                        # m, b-c (also the platform cube's side)
    l3 = 0.150                        # m, c-d
    rod_density = 0.63                # kg/m
    platform_density = 2800           # kg/m^3
    # (rods: 90 deg link angles only) ... or kind = "rigid" with tables frame_link, connecting_link, platform, each
    #   {mass, com = [3], inertia = [[3x3]] about the mass centre, in the body frame (docs/model.md)};
    #   frame_link / connecting_link may instead be arrays of 3 tables, one per limb.

    [payload]                         # optional, in the platform frame
    mass = 1.0
    com = [0, 0, -0.1]
    inertia = [[...]]

    [actuators]                       # each: one number for all joints or a list of 3
    max_torque = 0.5                  # N*m at the joint
    max_speed = 10                    # rad/s at the joint
    rotor_inertia = 0                 # kg*m^2, motor side (seen as J N^2 at the joint)
    gear_ratio = 1
    viscous_friction = 0              # N*m*s/rad at the joint
    coulomb_friction = 0              # N*m at the joint
    coulomb_smoothing = 0.01          # rad/s
    max_acceleration = 100            # optional, rad/s^2 at the joint
    no_load_speed = 8                 # optional, rad/s at the joint, > max_speed: adds the motor's
                                      # speed-torque envelope |tau| <= max_torque (1 - |dtheta| / no_load_speed)

    [drives]                          # optional: the drive of every joint (or [[drives]], 3 tables, one per
                                      # joint); replaces [actuators] (which may then hold only max_acceleration
                                      # and coulomb_smoothing). See shoulder_ctrl/drives.py. Either by catalogue id:
    motor = "maxon-EC45flat-50W-18V-651606"   # a [[motor]] id of the catalogue
    gearhead = "maxon-GP32C-166936"   # a [[gearhead]] id, or "direct" (the default: no gearhead)
    catalog = "my_catalog.toml"       # optional, relative to this file (default: the shipped catalogue)
    # ... or by numbers (SI; motor side unless "gear_*"/joint): motor_peak_torque (required), motor_max_speed
    #   (required), ratio = 1, efficiency = 1, rotor_inertia = 0, gear_inertia = 0, motor_continuous_torque,
    #   gear_peak_torque, gear_continuous_torque, gear_max_input_speed, torque_constant, resistance,
    #   nominal_voltage, backlash = 0 (rad at the output).
    # Either way: viscous_friction, coulomb_friction (gear friction at the joint, default 0),
    encoder = "motor"                 # or "joint": where the encoder sits
    counts_per_rev = 4096             # counts per revolution of the encoder's shaft (else [sensors]' counts)
    voltage_envelope = false          # true: the speed-torque line at the motor's nominal voltage ...
    # supply_voltage = 24             # ... or at this supply voltage, V
    # The joint limits follow: max_torque = min(N eta motor_peak_torque, gear_peak_torque), max_speed =
    # min(motor_max_speed, gear_max_input_speed) / N, rotor inertia N^2 (J_rotor + J_gear) in the dynamics.

    [motion]
    kind = "expression"               # or "table"
    alpha = "pi/6*sin(6*t)"
    beta = "pi/6*cos(6*t)"
    gamma = "pi/6*sin(6*t)"
    duration = 5.0                    # s
    # table: t = [...], alpha = [...], beta = [...], gamma = [...]  or  csv = "file.csv"

    [sensors]                         # optional: the drive's sensing, as the main job simulates and tunes it
    counts_per_rev = 4096             # encoder counts per motor revolution (joint: x gear_ratio); one or 3; 0 = ideal
                                      # (with [drives]: per revolution of the encoder's shaft; not with
                                      # [drives] counts_per_rev)
    delay_ticks = 1                   # control ticks between measurement and torque
    velocity_cutoff = 150.0           # Hz, low-pass on the differenced velocity (omit: raw differences)

    [workspace]                       # optional: the orientation set of ``shoulder-ctrl workspace`` (shoulder_ctrl.workspace)
    max_tilt = 0.5236                 # rad, largest tilt of the cone (default pi/6)
    torsion = [-0.5236, 0.5236]       # rad, torsion range (default +-pi/6)
    torsions = [0.0]                  # rad, torsions of the maps drawn (default: the range's ends and middle)
    resolution = 24                   # tilt-angle cells (2x as many directions, as many torsions)
    min_link_angle = 0.0              # rad, least angle between links of two limbs
    torsion_axis = [1, 1, 1]          # the platform's axis at home (default: unit sum of platform_axes)
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np

from .config import Node, read_csv_table, read_toml, resolve_inside
from .errors import ProblemFileError
from .mechanism import Actuators, Mechanism, RigidBody, cube_body, paper_rod_links
from .motion import ExpressionError, Motion, parse_motion

_AXIS_TOL = 1e-9
#: points of the time grid on which an expression motion must be finite at load
MOTION_CHECK_POINTS = 2001
#: longest motion, s (a day)
MAX_DURATION = 86_400.0
#: physical bounds of the mechanism's values (SI): lengths and offsets m, masses kg, inertias kg*m^2
MAX_LENGTH, MAX_MASS, MAX_INERTIA = 10.0, 1e4, 1e4
#: shortest link, m (0.1 mm: a shorter rod has no mass a float can hold)
MIN_LENGTH = 1e-4
#: slowest joint speed bound, rad/s (a path of a few rad at this speed takes hours to grid)
MIN_SPEED = 1e-3


#: the main job's default sensing (:class:`Sensing`): encoder counts per motor revolution, ticks of delay
DEFAULT_COUNTS_PER_REV = 4096.0
DEFAULT_DELAY_TICKS = 1
#: bounds of ``velocity_cutoff``, Hz: tuning.target.MIN_VELOCITY_FILTER_HZ and the Nyquist frequency of the
#: main job's 1 kHz control rate (tuning.target.DEFAULT_RATE_HZ; tests/test_problem.py checks they agree)
MIN_VELOCITY_CUTOFF_HZ, SENSING_NYQUIST_HZ = 0.1, 500.0


@dataclass(frozen=True)
class Sensing:
    """How the drive measures the joints, from the problem's ``[sensors]`` table.

    The main job designs the gains for this loop and simulates it ("realistic sensing"): encoders
    quantise the joint angle, the controller sees it ``delay_ticks`` late and differences it for the rate.

    Attributes
    ----------
    counts_per_rev : tuple of float, length 3
        Encoder counts per motor revolution, per joint (the joint resolution is
        2 pi / (counts_per_rev * gear_ratio) rad); 0 = unquantised.
    delay_ticks : int
        Control ticks between the measurement and the torque (>= 0).
    velocity_cutoff : float or None
        Cutoff of a first-order low-pass on the differenced velocity, Hz; None = raw differences.
    """

    counts_per_rev: tuple = (DEFAULT_COUNTS_PER_REV,) * 3
    delay_ticks: int = DEFAULT_DELAY_TICKS
    velocity_cutoff: float | None = None


@dataclass(frozen=True)
class Problem:
    """A validated problem file.

    Attributes
    ----------
    name : str
    path : Path
    mechanism : Mechanism
    motion : Motion or None
    raw : dict
        The parsed TOML (for later stages that read their own tables, e.g. ``[path]``).
    """

    name: str
    path: Path
    mechanism: Mechanism
    motion: Motion | None
    raw: dict = field(repr=False, default_factory=dict)
    description: str = ""
    #: thresholds of the ``[criteria]`` table (only the overridden ones; see :mod:`shoulder_ctrl.criteria`)
    criteria: dict = field(default_factory=dict)
    #: the ``[sensors]`` table (defaults when absent)
    sensing: Sensing = field(default_factory=Sensing)
    #: the drive of each joint (:class:`shoulder_ctrl.drives.Drive`): from ``[drives]``, else the direct
    #: drives ``[actuators]`` describes; ``drives_given`` tells which
    drives: tuple = ()
    drives_given: bool = False

    @cached_property
    def model(self):
        """The CasADi model of :attr:`mechanism`, built on first access and kept."""
        from .model import build_model
        return build_model(self.mechanism)

    def __getstate__(self) -> dict:
        """Pickled without the built :attr:`model` (compiled CasADi code, not picklable): it is built
        again on first use after unpickling (the compiled libraries come from the disk cache)."""
        state = dict(self.__dict__)
        state.pop("model", None)
        return state

    @property
    def actuators(self) -> Actuators:
        return self.mechanism.actuators


#: top-level tables that later stages read themselves (validated by those stages)
EXTENSION_TABLES = ("path", "timing", "selection", "workspace", "design")
#: largest |angle| a motion or path may reach, rad (a few hundred turns; beyond, sin and cos of a float
#: lose their digits and a 300-digit constant would pass as an angle)
MAX_ANGLE = 1000.0

# the keys of each table (their one definition: every "unknown key" message lists them)
ROOT_KEYS = ("name", "description", "gravity", "mechanism", "mass_model", "payload", "actuators",
             "motion", "criteria", "sensors", "drives", *EXTENSION_TABLES)
MECHANISM_KEYS = ("base_axes", "platform_axes", "working_mode", "link_angles")
BODY_KEYS = ("mass", "com", "inertia")
MASS_MODEL_KEYS = {"rods": ("kind", "l1", "l2", "l3", "rod_density", "platform_density"),
                   "rigid": ("kind", "frame_link", "connecting_link", "platform")}
ACTUATOR_KEYS = ("max_torque", "max_speed", "rotor_inertia", "gear_ratio", "viscous_friction", "coulomb_friction",
                 "coulomb_smoothing", "max_acceleration", "no_load_speed")
MOTION_KEYS = {"expression": ("kind", "alpha", "beta", "gamma", "duration"),
               "table": ("kind", "csv", "t", "alpha", "beta", "gamma", "duration")}
SENSOR_KEYS = ("counts_per_rev", "delay_ticks", "velocity_cutoff")
#: table path -> its keys (a kind-dependent table lists the union); ``[criteria]``, ``[path]``,
#: ``[timing]``, ``[selection]``, ``[workspace]`` and ``[drives]`` are defined by criteria.DEFAULT_CRITERIA,
#: paths.path_from_table, timing.options.TIMING_KEYS, motors.study.SELECTION_KEYS,
#: workspace.WORKSPACE_KEYS and drives
SCHEMA = {"": ROOT_KEYS, "mechanism": MECHANISM_KEYS, "payload": BODY_KEYS, "actuators": ACTUATOR_KEYS,
          "sensors": SENSOR_KEYS, "mass_model": tuple(dict.fromkeys(MASS_MODEL_KEYS["rods"] + MASS_MODEL_KEYS["rigid"])),
          "mass_model.platform": BODY_KEYS, "mass_model.frame_link": BODY_KEYS, "mass_model.connecting_link": BODY_KEYS,
          "motion": tuple(dict.fromkeys(MOTION_KEYS["expression"] + MOTION_KEYS["table"]))}


def load_problem(path: str | Path) -> Problem:
    """Read and validate a problem file.

    Parameters
    ----------
    path : str or Path
        A TOML file (see the module docstring for the schema).

    Raises
    ------
    ProblemFileError
        On any unknown key, wrong type, missing required key or non-physical value.
    """
    root = read_toml(path)
    if root.has("problem") and root.has("controller") and not root.has("mechanism"):
        raise ProblemFileError(f"{path}: this is a scenario file, not a problem: a problem has [mechanism], "
                               "[mass_model] and [actuators] (see problems/*.toml)")
    root.allow(*ROOT_KEYS)
    name = root.name("name", Path(path).stem)
    description = root.str("description", "", allow_empty=True)
    gravity = root.vector("gravity", 3, np.array([0.0, 0.0, -9.81]), ge=-100, le=100)   # m/s^2
    mech_node = root.table("mechanism")
    U = _axes(mech_node, "base_axes")
    V0 = _axes(mech_node, "platform_axes")
    mode = mech_node.vector("working_mode", 3, np.ones(3))
    for i, m in enumerate(mode):
        if m not in (1.0, -1.0):
            raise mech_node.error(f"working_mode[{i}]", m, "must be +1 or -1")
    for i in range(3):
        if np.linalg.norm(np.cross(U[i], V0[i])) < 1e-6:
            raise mech_node.error(f"platform_axes[{i}]", V0[i].tolist(),
                                  f"must not be parallel to base_axes[{i}] (limb {i + 1} would start singular)")
    link_angles = _link_angles(mech_node, U, V0)
    mech_node.finish(MECHANISM_KEYS)

    mass_node = root.table("mass_model")
    frames, conns, platform = _mass_model(mass_node)
    if link_angles is not None and mass_node.data["kind"] == "rods":
        raise mass_node.error("kind", "rods", "the paper's L-shaped rods need link angles of 90 deg "
                              "(mechanism.link_angles is set): use kind = 'rigid'")
    mass_node.finish(MASS_MODEL_KEYS[mass_node.data["kind"]])
    payload = None
    if root.has("payload"):
        pay = root.table("payload")
        payload = _rigid_body(pay, "payload")
        pay.finish(BODY_KEYS)
    from .drives import drives_from_actuators, parse_drives, problem_actuators
    if root.has("drives"):
        drives = parse_drives(root, Path(path))
        actuators = problem_actuators(drives, root.table("actuators") if root.has("actuators") else None)
    else:
        actuators = _actuators(root.table("actuators"))
        drives = drives_from_actuators(actuators)
    motion = _motion(root.table("motion"), Path(path)) if root.has("motion") else None
    criteria = {}
    if root.has("criteria"):
        from .criteria import validate_criteria
        from .criteria import DEFAULT_CRITERIA
        crit = root.table("criteria")
        crit.allow(*DEFAULT_CRITERIA)
        for key in crit.keys():          # type and finiteness here (messages made safe), the rules there
            crit.float(key)
        criteria = validate_criteria(crit.data, where=f"{crit.file}: {crit.path}")
        crit.finish(DEFAULT_CRITERIA)
    sensing = _sensing(root.table("sensors")) if root.has("sensors") else Sensing()
    if any(d.counts_per_rev is not None for d in drives):
        if root.has("sensors") and "counts_per_rev" in root.data["sensors"]:
            raise ProblemFileError(f"{path}: sensors.counts_per_rev = {root.data['sensors']['counts_per_rev']!r}: "
                                   "[drives] gives counts_per_rev too: give the encoder's counts in one place")
        counts = tuple(float(sensing.counts_per_rev[j] if d.counts_per_rev is None else d.counts_per_rev)
                       for j, d in enumerate(drives))
        sensing = Sensing(counts, sensing.delay_ticks, sensing.velocity_cutoff)
    root.ignore(*EXTENSION_TABLES)
    root.finish()
    mech = Mechanism(U, V0, mode, frames, conns, platform, payload, gravity, actuators, name, link_angles)
    problem = Problem(name, Path(path), mech, motion, root.data, description, criteria, sensing, drives,
                      root.has("drives"))
    _validate_extensions(problem)
    return problem


def _validate_extensions(problem: Problem) -> None:
    """Validate the tables later stages read (``[path]``, ``[timing]``, ``[selection]``, ``[workspace]``) now.

    Each is checked by the same function its stage uses, so a broken table is refused when the
    file is loaded, whatever the command.
    """
    raw = problem.raw
    if "path" in raw:
        from .paths import problem_path
        path = problem_path(problem)
        grid = np.linspace(0.0, 1.0, 1001)
        node = Node(raw["path"], str(problem.path), "path")
        _check_angles(node, ["alpha", "beta", "gamma"] if path.kind == "expression" else ["waypoints"] * 3,
                      np.asarray(path.evaluate(grid)[0]), grid, "s")
    if "timing" in raw:
        from .timing.options import timing_options
        timing_options(problem)
    if "selection" in raw:
        from .motors.study import study_settings
        study_settings(problem)
    if "workspace" in raw:
        from .workspace import workspace_settings
        workspace_settings(problem)
    if "design" in raw:
        from .design.settings import design_settings
        design_settings(problem)


def _check_angles(node: Node, keys: list, psi: np.ndarray, grid: np.ndarray, var: str) -> None:
    """Refuse an angle expression whose value leaves [-MAX_ANGLE, MAX_ANGLE] rad on the check grid."""
    for j, key in enumerate(keys):
        bad = ~(np.abs(psi[:, j]) <= MAX_ANGLE)
        if bad.any():
            k = int(np.argmax(bad))
            raise node.error(key, node.data.get(key), f"reaches {psi[k, j]:.3g} rad at {var} = {grid[k]:g}: an angle "
                             f"must lie in [-{MAX_ANGLE:g}, {MAX_ANGLE:g}] rad")


def _axes(node: Node, key: str) -> np.ndarray:
    A = node.matrix(key, (3, 3))
    for i in range(3):
        nrm = np.linalg.norm(A[i])
        if abs(nrm - 1.0) > _AXIS_TOL * 1e3:
            raise node.error(f"{key}[{i}]", A[i].tolist(), f"must be a unit vector (norm is {nrm:.6g})")
    return A / np.linalg.norm(A, axis=1, keepdims=True)


def _link_angles(node: Node, U: np.ndarray, V0: np.ndarray) -> np.ndarray | None:
    """``link_angles``: one pair (alpha1, alpha2) or 3 pairs, each in (0, pi) rad; None when absent (90 deg)."""
    if "link_angles" not in node.data:
        return None
    value = node.data["link_angles"]
    if isinstance(value, list) and value and all(isinstance(r, list) for r in value):
        la = node.matrix("link_angles", (3, 2))
    else:
        la = np.tile(node.vector("link_angles", 2), (3, 1))
    for i in range(3):
        for j in range(2):
            if not 0 < la[i, j] < np.pi:
                raise node.error("link_angles", value, f"alpha{j + 1} of limb {i + 1} = {la[i, j]:.6g} rad: must lie in (0, pi)")
    from .mechanism import assembly_error
    why = assembly_error(U, V0, la)
    if why is not None:
        raise node.error("link_angles", value, why)
    return None if np.all(la == np.pi / 2) else la      # 90 deg given explicitly: the orthogonal shoulder


def _rigid_body(node: Node, name: str) -> RigidBody:
    mass = node.float("mass", gt=0, le=MAX_MASS)
    com = node.vector("com", 3, np.zeros(3), ge=-MAX_LENGTH, le=MAX_LENGTH)
    inertia = node.matrix("inertia", (3, 3))
    if np.abs(inertia).max() > MAX_INERTIA:
        raise node.error("inertia", inertia.tolist(), f"entries must lie in [-{MAX_INERTIA:g}, {MAX_INERTIA:g}] kg*m^2")
    if not np.allclose(inertia, inertia.T, rtol=1e-9, atol=1e-15):
        raise node.error("inertia", inertia.tolist(), "must be symmetric")
    eig = np.linalg.eigvalsh(inertia)
    if eig.min() <= 0:
        raise node.error("inertia", inertia.tolist(),
                         f"must be positive definite (smallest eigenvalue {eig.min():.3g} kg*m^2)")
    # the triangle inequality of principal moments holds for every real body
    s = eig.sum()
    if np.any(2 * eig > s * (1 + 1e-9)):
        raise node.error("inertia", inertia.tolist(),
                         "principal moments must satisfy the triangle inequality (not a physical body)")
    return RigidBody(name, mass, com, inertia)


def _per_limb(node: Node, key: str) -> tuple:
    value = node.data.get(key)
    if isinstance(value, list):
        tables = node.tables(key)
        if len(tables) != 3:
            raise node.error(key, f"{len(tables)} tables", "must be one table or an array of 3 tables")
        bodies = []
        for i, t in enumerate(tables):
            bodies.append(_rigid_body(t, f"{key}{i + 1}"))
            t.finish(BODY_KEYS)
        return tuple(bodies)
    t = node.table(key)
    body = _rigid_body(t, key)
    t.finish(BODY_KEYS)
    return (body,) * 3


def _length(node: Node, key: str) -> float:
    """A link length in [MIN_LENGTH, MAX_LENGTH] m."""
    value = node.float(key, gt=0, le=MAX_LENGTH)
    if value < MIN_LENGTH:
        raise node.error(key, value, f"must be >= {MIN_LENGTH:g} m (a shorter link has no mass a float can hold)")
    return value


def _mass_model(node: Node):
    kind = node.str("kind", choices=("rods", "rigid"))
    if kind == "rods":
        l1, l2, l3 = (_length(node, key) for key in ("l1", "l2", "l3"))
        rho = node.float("rod_density", gt=0, le=1e5)            # kg/m
        rho0 = node.float("platform_density", gt=0, le=1e5)      # kg/m^3
        frame, conn = paper_rod_links(l1, l2, l3, rho)
        return (frame,) * 3, (conn,) * 3, cube_body("platform", l2, rho0)
    frames = _per_limb(node, "frame_link")
    conns = _per_limb(node, "connecting_link")
    pl = node.table("platform")
    platform = _rigid_body(pl, "platform")
    pl.finish(BODY_KEYS)
    return frames, conns, platform


def _sensing(node: Node) -> Sensing:
    """The ``[sensors]`` table; the cutoff is checked against the default control rate's Nyquist limit."""
    counts = node.vector("counts_per_rev", 3, np.full(3, DEFAULT_COUNTS_PER_REV), broadcast=True, ge=0, le=2.0 ** 32)
    delay = node.int("delay_ticks", DEFAULT_DELAY_TICKS, ge=0, le=100)
    cutoff = node.float("velocity_cutoff", None, ge=MIN_VELOCITY_CUTOFF_HZ, lt=SENSING_NYQUIST_HZ)   # Hz
    node.finish(SENSOR_KEYS)
    return Sensing(tuple(float(c) for c in counts), delay, cutoff)


def _actuators(node: Node) -> Actuators:
    def per_joint(key, default=None, **bounds):
        if default is None:
            return node.vector(key, 3, broadcast=True, **bounds)
        return node.vector(key, 3, np.full(3, float(default)), broadcast=True, **bounds)

    act = Actuators(
        max_torque=per_joint("max_torque", gt=0, le=1e5),                 # N*m
        # a slowest speed bounds the duration a planner must grid (limits of work)
        max_speed=per_joint("max_speed", ge=MIN_SPEED, le=1e4),          # rad/s
        rotor_inertia=per_joint("rotor_inertia", 0.0, ge=0, le=1.0),      # kg*m^2
        gear_ratio=per_joint("gear_ratio", 1.0, gt=0, le=1e5),
        viscous_friction=per_joint("viscous_friction", 0.0, ge=0, le=1e5),
        coulomb_friction=per_joint("coulomb_friction", 0.0, ge=0, le=1e5),
        coulomb_smoothing=node.float("coulomb_smoothing", 0.01, gt=0, le=100),
        max_acceleration=node.vector("max_acceleration", 3, None, broadcast=True, ge=1e-3, le=1e7),
        no_load_speed=node.vector("no_load_speed", 3, None, broadcast=True, gt=0, le=1e5),
    )
    if act.no_load_speed is not None:
        for i in range(3):
            if not act.no_load_speed[i] > act.max_speed[i]:
                raise node.error(f"no_load_speed[{i}]", float(act.no_load_speed[i]),
                                 f"must be > max_speed[{i}] = {act.max_speed[i]:g} rad/s (the envelope gives zero "
                                 "torque at the no-load speed, so the speed bound must lie below it)")
    node.finish(ACTUATOR_KEYS)
    return act


def _motion(node: Node, base: Path) -> Motion:
    kind = node.str("kind", choices=("expression", "table"))
    if kind == "expression":
        texts = {key: node.str(key) for key in ("alpha", "beta", "gamma")}
        duration = node.float("duration", gt=0, le=MAX_DURATION)
        grid = np.linspace(0.0, duration, MOTION_CHECK_POINTS)
        try:
            fun = parse_motion(texts, "t", grid)
        except ExpressionError as exc:
            raise node.error(exc.key, texts[exc.key], str(exc)) from None
        _check_angles(node, list(texts), np.asarray(fun.map(len(grid))(grid)[0]).T, grid, "t")
        node.finish(MOTION_KEYS["expression"])
        return Motion("expression", duration, tuple(texts.values()))
    if node.has("csv"):
        target = resolve_inside(node, "csv", base.parent)
        _, table = read_csv_table(target, ["t", "alpha", "beta", "gamma"],
                                  where=node.where("csv"))
    else:
        cols = [node.vector(k) for k in ("t", "alpha", "beta", "gamma")]
        n = len(cols[0])
        for k, c in zip(("alpha", "beta", "gamma"), cols[1:]):
            if len(c) != n:
                raise node.error(k, f"{len(c)} samples", f"must have as many samples as t ({n})")
        table = np.stack(cols, axis=1)
    # a CSV's content is never quoted: its rule names the key that names the file
    fail = ((lambda rule: ProblemFileError(f"{node.where('csv')}: {rule}")) if node.has("csv") else
            (lambda rule: node.error("t", table[:, 0].tolist(), rule)))
    if len(table) < 4:
        raise fail(f"a table motion needs at least 4 samples, found {len(table)}")
    if np.any(np.diff(table[:, 0]) <= 0):
        raise fail("times must be strictly increasing")
    if not table[-1, 0] - table[0, 0] <= MAX_DURATION:
        raise fail(f"the samples span {table[-1, 0] - table[0, 0]:g} s: at most {MAX_DURATION:g} s")
    if not np.abs(table[:, 1:]).max() <= MAX_ANGLE:
        raise fail(f"every angle must lie in [-{MAX_ANGLE:g}, {MAX_ANGLE:g}] rad")
    duration = node.float("duration", float(table[-1, 0] - table[0, 0]), gt=0, le=MAX_DURATION)
    node.finish(MOTION_KEYS["table"])
    table = table.copy()
    table[:, 0] -= table[0, 0]
    return Motion("table", duration, (), table)
