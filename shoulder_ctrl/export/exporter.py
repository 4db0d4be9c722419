"""Export a scenario's controller as a dependency-free C99 library (see :func:`export_controller`)."""

from __future__ import annotations

import math
import os
import re
import tempfile
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

from .. import interrupts
from ..config import _fmt
from ..errors import InputError
from .functions import (WorkSizes, estimator_function, law_functions, posture_function, qp_pre_function,
                        work_sizes)
from .reference import ReferenceSpec, reference_spec

#: the readings' range, rad: the encoder's angles wrapped to [-pi, pi] (the model's joints have no stops),
#: widened by 1e-9 rad for rounding
THETA_RANGE = (-math.pi - 1e-9, math.pi + 1e-9)
#: a reading moves at most SPEED_MARGIN x max_speed from the last accepted one (the closed loop may
#: exceed the plan's speed limit under feedback; twice it still rejects a 0.3 rad glitch at 1 kHz
#: for any max_speed below 150 rad/s) ...
SPEED_MARGIN = 2.0
#: ... plus JUMP_COUNTS encoder counts at the joint (each reading is within one count of the true angle)
#: and JUMP_FLOOR_RAD (rounding), rad
JUMP_COUNTS, JUMP_FLOOR_RAD = 2.0, 1e-9
#: a latched fault clears after this long of consecutive good ticks, s (and on <prefix>_reset)
FAULT_CLEAR_S = 0.05


def fault_clear_ticks(dt: float) -> int:
    """Good ticks that clear a latched fault: ceil(FAULT_CLEAR_S / dt), at least 1 (50 at 1 kHz)."""
    return max(1, math.ceil(FAULT_CLEAR_S / dt - 1e-9))


_LAW_TEXT = {
    "pd_feedforward": "joint-space PD + inverse-dynamics feedforward (PDFeedforward)",
    "computed_torque": "task-space computed torque (ComputedTorque)",
    "qp_computed_torque": "torque-limit-aware computed torque, one OSQP QP per tick (QPComputedTorque)",
    "zero_torque": "zero torque (ZeroTorque)",
}


@dataclass(frozen=True)
class CSpec:
    """Everything :func:`~.c_sources.render_sources` fills in (names, constants, tables).

    Attributes
    ----------
    prefix, scenario, law : str
        C symbol prefix, scenario name, controller kind.
    law_text, ref_text, est_text : str
        One-line descriptions for the header and README.
    dt, duration, fk_tol : float
        Control period (s), reference duration (s), accepted FK residual (rad).
    tau_max : tuple of 3 float
        N*m.
    saturate, fault_hold, with_plant : bool
    ref_kind : {"expression", "path"}
    t_knots, s, sdot, sddot : ndarray
        Path timing tables (empty for an expression motion).
    sizes : WorkSizes
    serial_tol, parallel_tol, euler_tol : float
        The model's singularity thresholds.
    rho : float
        OSQP's initial rho (QP law).
    alpha : float
        The velocity filter's factor per tick (1: raw differences).
    theta_range : tuple of 2 float
        The accepted readings' range, rad (every joint).
    jump_speed, jump_slack : tuple of 3 float
        A reading is plausible when it differs from the last accepted one by at most
        jump_speed (rad/s) times the elapsed time plus jump_slack (rad).
    fault_clear_ticks : int
        Good ticks after which a latched fault clears.
    sources, include_dirs : tuple of str
        C files and include folders, relative to the export folder.
    reference : ReferenceSpec or None
        The reference in exportable form (its tables; :mod:`.reference_c` renders them).
    check : bool
        The bundle has the closed-loop check program (``make check``, :mod:`.check_loop`).
    plant_nx : int
        Length of the exported plant's state x: 9 (psi, dpsi, delivered torque), 15 with backlash
        (also the motor side's angle and rate referred to the joint).
    plant_substeps : int
        RK4 substeps of the exported plant tick (the simulator's, raised for a backlash contact).
    """

    prefix: str
    scenario: str
    law: str
    law_text: str
    ref_text: str
    est_text: str
    dt: float
    duration: float
    fk_tol: float
    tau_max: tuple
    saturate: bool
    fault_hold: bool
    with_plant: bool
    ref_kind: str
    t_knots: np.ndarray
    s: np.ndarray
    sdot: np.ndarray
    sddot: np.ndarray
    sizes: WorkSizes
    serial_tol: float
    parallel_tol: float
    euler_tol: float
    rho: float
    sources: tuple
    include_dirs: tuple
    alpha: float = 1.0
    theta_range: tuple = (-math.pi, math.pi)
    jump_speed: tuple = (math.inf, math.inf, math.inf)
    jump_slack: tuple = (0.0, 0.0, 0.0)
    fault_clear_ticks: int = 1
    reference: object = None
    check: bool = False
    plant_nx: int = 9
    plant_substeps: int = 1


@dataclass(frozen=True)
class ExportResult:
    """What :func:`export_controller` wrote.

    Attributes
    ----------
    success : bool
    message : str
    out_dir : Path
    prefix : str
        C symbol prefix (``<prefix>_step`` ...).
    kind : str
        Controller kind.
    reference_kind : {"expression", "path"}
    encoders : bool
        The scenario's controller reads encoders (use ``<prefix>_step``); False: exact state
        (``<prefix>_step_state`` reproduces the simulation).
    dt : float
        s.
    tau_max : ndarray, shape (3,)
        N*m.
    files : tuple of Path
        Every file written.
    sources : tuple of str
        C sources to compile, relative to ``out_dir``.
    include_dirs : tuple of str
        Include folders, relative to ``out_dir``.
    sizes : WorkSizes
    initial_state : dict
        {"psi", "dpsi"}: the scenario's initial platform state (rad, rad/s), for resets in tests.
    check : bool
        The folder has the closed-loop check (``make check``: ``<prefix>_check.c``).
    """

    success: bool
    message: str
    out_dir: Path
    prefix: str
    kind: str
    reference_kind: str
    encoders: bool
    dt: float
    tau_max: np.ndarray
    files: tuple
    sources: tuple
    include_dirs: tuple
    sizes: WorkSizes
    initial_state: dict
    check: bool = False


def _check_prefix(prefix: str) -> str:
    if not re.fullmatch(r"[a-z][a-z0-9_]{0,30}", prefix or ""):
        raise InputError(f"prefix = {_fmt(prefix)}: must be a C identifier of lowercase letters, digits and _ "
                         "(starting with a letter, at most 31 characters)")
    return prefix


def _reference_text(ref: ReferenceSpec, reference) -> str:
    """The reference in one line, for the header and README."""
    if ref.kind == "expression":
        return "expression motion " + ", ".join(reference.expressions) + " (t in s)"
    if ref.kind == "poly":
        return (f"planned trajectory psi(t) of {getattr(reference, 'kind', 'poly')} ({len(ref.law_breaks) - 1} polynomial "
                f"pieces of order {ref.law_coefficients.shape[0]}, {ref.duration:.6g} s)")
    path = reference.path
    where = (", ".join(path.expressions) if ref.geometry == "expression" else
             f"a {path.kind} spline through {len(path.points)} postures")
    law = (f"{len(ref.t_knots) - 1} intervals of constant sddot" if ref.kind == "path" else
           f"s(t) in {len(ref.law_breaks) - 1} polynomial pieces of order {ref.law_coefficients.shape[0]}")
    return f"planned path trajectory ({law}, {ref.duration:.6g} s) on the path {where} (s in [0, 1])"


def _remover(folder):
    """The watchdog's clean-up of a private temporary folder (:func:`shoulder_ctrl.interrupts.on_abort`)."""
    import shutil
    return lambda: shutil.rmtree(folder, ignore_errors=True)


def _generate_casadi(functions: list[ca.Function], prefix: str) -> dict[str, str]:
    name = f"{prefix}_casadi"
    cgen = ca.CodeGenerator(f"{name}.c", {"with_header": True, "prefix": f"{prefix}_cg_"})
    for f in functions:
        cgen.add(f)
    with tempfile.TemporaryDirectory() as tmp, interrupts.on_abort(_remover(tmp)):
        cgen.generate(tmp + os.sep)
        return {p.name: p.read_text() for p in Path(tmp).iterdir()}


def _generate_osqp(controller, qp_pre: ca.Function, psi0, dpsi0, r0, prefix: str) -> tuple[dict[str, str], float]:
    """OSQP's embedded sources (mode 2: vectors and matrices updatable) for the controller's QP.

    The solver is set up exactly as the controller sets it up (same settings), from the QP of
    the initial state; the C step updates every datum each tick.
    """
    Px, q, l, u, Ax, A, *_ = (np.asarray(v, float).reshape(-1) for v in qp_pre(psi0, dpsi0, r0))
    controller.reset()
    controller._setup(Px, q, A.reshape(3, 3, order="F"), l, u)   # the controller's own OSQP settings
    solver = controller._solver
    rho = float(solver.settings.rho)
    files = {}
    with tempfile.TemporaryDirectory() as tmp, interrupts.on_abort(_remover(tmp)):
        gen = Path(tmp) / "osqp"
        solver.codegen(str(gen), parameters="matrices", extension_name=None, prefix=f"{prefix}_",
                       force_rewrite=True)
        for p in sorted(gen.rglob("*")):
            rel = p.relative_to(gen).as_posix()
            if p.is_file() and rel not in ("Makefile", "emosqp.c") and p.suffix in (".c", ".h"):
                files[f"osqp/{rel}"] = p.read_text()
    controller.reset()
    return files, rho


def export_controller(scenario, out_dir, *, prefix: str = "shc", fault: str = "zero", with_plant: bool = False,
                      reference=None, check: bool = False, expected: dict | None = None) -> ExportResult:
    """Write a C99 library of ``scenario``'s controller into ``out_dir``.

    The library runs, at one tick, what the simulator's controller side runs: the encoder
    estimator (filtered differences, warm-started Newton forward kinematics), the reference at
    t, the law and the saturation (see ``docs/export.md``).

    Parameters
    ----------
    scenario : Scenario or path
        A scenario (``sims/*.toml``).
    out_dir : path
        Folder to write (created; existing files of the same names are replaced).
    prefix : str
        Prefix of every C symbol.
    fault : {"zero", "hold"}
        Torque handed out on a fault (FK failure, singular posture, non-finite value).
    with_plant : bool
        Also export the plant's tick (forward dynamics, RK4) for hardware-in-the-loop tests.
    reference : object, optional
        The scenario's reference when already built (``scenario.build_reference``).
    check : bool
        Also write the closed loop in C that proves the export (implies ``with_plant``):
        ``<prefix>_check.c`` and ``make check`` (see :mod:`.check_loop`).
    expected : dict, optional
        With ``check``: the figures ``max_error_deg``, ``rms_error_deg`` and ``saturated_fraction``
        (worst joint) the check must reproduce (its exit status says whether it did).

    Returns
    -------
    ExportResult

    Raises
    ------
    InputError
        Unsupported reference kind, bad prefix or fault mode.
    """
    from .. import model as model_mod
    from ..report import write_json, write_text
    from ..scenario import Scenario, build_controller, build_reference, load_scenario, plant_model_for
    from ..simulation import FK_TOL, plant_step_function
    from .c_sources import render_sources
    from .check_loop import check_data, check_functions, render_check

    prefix = _check_prefix(prefix)
    if fault not in ("zero", "hold"):
        raise InputError(f"fault = {_fmt(fault)}: must be 'zero' or 'hold'")
    sc = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    out_dir = Path(out_dir)
    model = sc.problem.model
    kind = sc.controller["kind"]
    controller = build_controller(kind, model, sc.controller)
    reference = build_reference(sc) if reference is None else reference
    ref: ReferenceSpec = reference_spec(reference)
    settings = sc.settings
    dt = settings.dt
    sensors = settings.sensors
    cutoff = sensors.velocity_cutoff
    alpha = 1.0 if cutoff is None else 1.0 - math.exp(-2 * math.pi * cutoff * dt)   # as the simulator's filter
    tau_max = np.asarray(model.mechanism.actuators.max_torque, float).reshape(3)

    cg = f"{prefix}_cg_"
    functions = [estimator_function(model, cg), posture_function(model, cg)]
    if ref.function is not None:
        ref_fun = ref.function
        functions.append(ca.Function(cg + ("reference" if ref.kind == "expression" else "path"), ref_fun.sx_in(),
                                     ref_fun(*ref_fun.sx_in()), ref_fun.name_in(), ref_fun.name_out()))
    with_plant = with_plant or check
    qp = kind == "qp_computed_torque"
    if qp:
        qp_pre = qp_pre_function(controller, cg)
        functions.append(qp_pre)
    else:
        functions += law_functions(model, controller, cg)
    plant_nx, plant_substeps = 9, int(settings.substeps)
    if with_plant:
        from ..simulation.plant import state_size
        from ..simulation.tick import run_substeps
        plant = plant_model_for(sc, model)
        plant_nx = state_size(plant)          # 15 with backlash: the motor side too (simulation.backlash)
        # the substeps the simulator runs: the settings', raised to resolve a backlash contact
        plant_substeps = run_substeps(plant, settings)
        step = plant_step_function(plant, dt, plant_substeps, settings.actuator_lag,
                                   plant.mechanism.actuators.max_torque, settings.saturate)
        x, u = ca.MX.sym("x", plant_nx), ca.MX.sym("u", 6)
        functions.append(ca.Function(cg + "plant_step", [x, u], step(x, u), ["x", "u"], ["x_next", "tau_sat"]))
        functions += check_functions(plant, cg, plant_nx)
    sizes = work_sizes(functions)
    texts = _generate_casadi(functions, prefix)

    # the scenario's initial state (for simulations that reset the library like the simulator)
    ref0 = [np.asarray(a, float).reshape(-1, 3)[0] for a in reference.sample(np.array([0.0]))]
    r0 = np.concatenate(ref0)
    psi0 = ref0[0] + np.asarray(settings.initial_offset, float)
    dpsi0 = ref0[1] + np.asarray(settings.initial_rate_offset, float)

    rho = 0.0
    if qp:
        osqp_files, rho = _generate_osqp(controller, qp_pre, psi0, dpsi0, r0, prefix)
        texts.update(osqp_files)
    sources = [f"{prefix}.c", f"{prefix}_casadi.c"]
    include_dirs = ["."]
    if qp:
        sources += sorted(k for k in texts if k.startswith("osqp/src/") and k.endswith(".c"))
        sources.append(f"osqp/{prefix}_workspace.c")
        include_dirs += ["osqp", "osqp/inc/public", "osqp/inc/private"]

    encoders = not sensors.is_exact
    counts = ", ".join(f"{float(c):.17g}" for c in np.atleast_1d(sensors.counts_per_rev))
    est = (f"encoders ({counts} counts/rev, read by the caller), rates by backward "
           f"difference{'' if cutoff is None else f' through a {cutoff:g} Hz first-order low-pass'}, "
           "psi by warm-started Newton FK" if encoders else
           "the scenario simulates exact state (use <prefix>_step_state); <prefix>_step estimates from "
           "encoders by raw differences and warm-started Newton FK")
    ref_text = _reference_text(ref, reference)
    spec = CSpec(prefix=prefix, scenario=sc.name, law=kind, law_text=_LAW_TEXT[kind], ref_text=ref_text,
                 est_text=est.replace("<prefix>", prefix), dt=dt, duration=ref.duration, fk_tol=float(FK_TOL),
                 tau_max=tuple(tau_max), saturate=bool(settings.saturate), fault_hold=fault == "hold",
                 with_plant=with_plant, ref_kind=ref.kind, t_knots=ref.t_knots, s=ref.s, sdot=ref.sdot,
                 sddot=ref.sddot, sizes=sizes, serial_tol=model_mod.SERIAL_TOL, parallel_tol=model_mod.PARALLEL_TOL,
                 euler_tol=model_mod.EULER_TOL, rho=rho, sources=tuple(sources), include_dirs=tuple(include_dirs),
                 alpha=alpha, theta_range=THETA_RANGE, fault_clear_ticks=fault_clear_ticks(dt),
                 jump_speed=tuple(SPEED_MARGIN * np.asarray(model.mechanism.actuators.max_speed, float) * np.ones(3)),
                 jump_slack=tuple(JUMP_COUNTS * model.mechanism.actuators.encoder_resolution(sensors.counts_per_rev)
                                  + JUMP_FLOOR_RAD), reference=ref, check=check, plant_nx=plant_nx,
                 plant_substeps=plant_substeps)
    texts.update(render_sources(spec))
    if check:
        texts.update(render_check(prefix, check_data(sc, reference, model, plant, psi0, dpsi0, expected,
                                                     controller=controller)))
    files = [write_text(out_dir / name, text) for name, text in sorted(texts.items())]
    manifest = {"scenario": sc.name, "scenario_file": _scenario_file(sc.path, out_dir), "prefix": prefix, "controller": controller.describe(),
                "reference": ref.kind, "duration_s": ref.duration, "dt_s": dt, "tau_max_Nm": tau_max,
                "saturate": bool(settings.saturate), "encoders": encoders, "velocity_alpha": alpha,
                "fault": fault, "with_plant": with_plant,
                "plant": {"states": plant_nx, "rk4_substeps": plant_substeps} if with_plant else None, "sources": sources, "include_dirs": include_dirs,
                "work": {"arg": sizes.arg, "res": sizes.res, "iw": sizes.iw, "w": sizes.w},
                "initial_state": {"psi": psi0, "dpsi": dpsi0},
                "plausibility": {"theta_range_rad": list(spec.theta_range), "jump_speed_rad_s": list(spec.jump_speed),
                                 "jump_slack_rad": list(spec.jump_slack), "fault_clear_ticks": spec.fault_clear_ticks},
                "check": ({"program": f"{prefix}_check.c", "command": "make check", "expected": expected} if check
                          else None)}
    files.append(write_json(out_dir / "export.json", manifest))
    message = f"exported {kind} of {sc.name} as {prefix}_step ({len(files)} files in {out_dir})"
    return ExportResult(True, message, out_dir, prefix, kind, ref.kind, encoders, dt, tau_max, tuple(files),
                        tuple(sources), tuple(include_dirs), sizes, {"psi": psi0, "dpsi": dpsi0}, check)


def _scenario_file(path, out_dir) -> str | None:
    """The scenario file as ``export.json`` names it: relative to the C folder when it sits beside it
    (the deploy bundle's ``../scenario_<kind>.toml``: the bundle is staged under a temporary name and
    moved into place, so an absolute path would name the staging folder), else as given (None: none)."""
    if path is None:
        return None
    path, out_dir = Path(path).absolute(), Path(out_dir).absolute()
    return os.path.relpath(path, out_dir) if path.parent == out_dir.parent else str(path)

