"""The main job's deploy bundle (``<report>/deploy/``): what it designed, ready to deploy, with the proof.

:func:`deploy_bundle` writes, from what the plan, tune and simulate stages left in the main job's
context:

* ``timing_law.json``: the planned trajectory's exact timing law (:func:`shoulder_ctrl.timing.law.timing_law`);
* ``scenario_<kind>.toml``: per deployed controller, a scenario that reproduces the report's closed
  loop with ``shoulder-ctrl simulate`` (the problem file, the timing law as the reference, the
  controller's gains as simulated, the control rate, the sensing and the time held at the end);
* ``c_<kind>/``: the controller with its estimator as the C library (:func:`~.exporter.export_controller`
  of that scenario) with the plant model and the closed-loop check (``make check``,
  :mod:`.check_loop`), which it builds and runs unless told not to;
* ``problem_selected.toml``: when the motor selection picked a drive, the problem with that drive as
  ``[[drives]]`` tables (:mod:`.problem_file`); the scenarios name it when it loads back to the problem
  the main job ran (else ``scenario_note`` says why not);
* ``deploy.json``: the manifest (files, units, the report's figures, each check's status and output).

The trajectory samples (``trajectory.csv``, ``trajectory_joint_trajectory.json``) are written beside
them by the renderer (:mod:`shoulder_ctrl.report.deploy`). The layout is documented in
docs/outputs.md ("deploy/") and docs/export.md.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from .. import interrupts
from ..errors import InputError
from ..toml_writer import toml_value

#: the controllers the main job deploys: the law its decision judges (computed_torque may be asked for too)
DEPLOY_KINDS = ("pd_feedforward",)
#: the problem file of the drive the selection picked (when it picked one), the scenarios' problem
SELECTED_PROBLEM = "problem_selected.toml"
#: the trajectory sample files the renderer writes into the bundle
SAMPLE_FILES = ("trajectory.csv", "trajectory_joint_trajectory.json")


@dataclass(frozen=True)
class DeployCheck:
    """One controller's C folder and its closed-loop check.

    Attributes
    ----------
    kind : str
        Controller kind.
    folder : str
        The C folder, relative to the bundle (``c_<kind>``).
    scenario : str
        Its scenario file, relative to the bundle.
    expected : dict
        The report's figures for this controller: ``max_error_deg``, ``rms_error_deg``,
        ``saturated_fraction`` (worst joint).
    measured : dict or None
        The check's line as numbers (None: not built).
    status : {"match", "mismatch", "failed", "not built"}
    output : str
        The check's output, or why it did not run (at most 2000 characters).
    """

    kind: str
    folder: str
    scenario: str
    expected: dict
    measured: dict | None
    status: str
    output: str

    @property
    def cached(self) -> bool:
        """The figures are the cached result of an identical build (see :func:`_run_check`)."""
        return self.output.startswith(CACHED_NOTE)

    def summary(self) -> dict:
        """JSON-able."""
        diff = None
        if self.measured is not None:
            diff = {k: abs(self.measured[k] - self.expected[k]) for k in self.expected}
        return {"kind": self.kind, "folder": self.folder, "scenario": self.scenario, "expected": self.expected,
                "measured": self.measured, "abs_difference": diff, "status": self.status, "cached": self.cached, "output": self.output}


@dataclass(frozen=True)
class DeployResult:
    """What :func:`deploy_bundle` wrote.

    Attributes
    ----------
    success : bool
        Every check that ran matched (a check not built is no failure).
    message : str
    folder : Path
        The bundle (``<report>/deploy``).
    trajectory : Trajectory
        The timing law's trajectory (what the scenarios and the C libraries track).
    rate_hz : float
        Control rate: the trajectory samples' rate.
    checks : tuple of DeployCheck
    files : tuple of Path
    scenario_note : str
        "" when the scenario files reproduce the closed loop through the problem file, else why not.
    """

    success: bool
    message: str
    folder: Path
    trajectory: object
    rate_hz: float
    checks: tuple = field(default_factory=tuple)
    files: tuple = field(default_factory=tuple)
    scenario_note: str = ""

    def summary(self) -> dict:
        """JSON-able: ``folder``, ``rate_hz``, ``files`` (relative), ``checks``."""
        return {"folder": self.folder.name, "rate_hz": self.rate_hz, "message": self.message,
                "files": sorted(str(p.relative_to(self.folder)) for p in self.files) + list(SAMPLE_FILES),
                "checks": [c.summary() for c in self.checks], "scenario_note": self.scenario_note}


def scenario_text(problem, run, kind: str, extra_time: float, law_file: str, problem_file: str | None = None) -> str:
    """The scenario file (TOML) that reproduces ``run`` (a SimulationResult of the main job) with
    ``shoulder-ctrl simulate``: every value the run used, floats exactly (repr). ``problem_file``: the
    problem file it names (relative to the bundle), default the problem's own file (absolute)."""
    from .c_sources import comment_text
    st = run.settings
    sensors = st["sensors"]
    lines = [f"# Reproduces the report's closed loop of {kind} on the planned trajectory (shoulder-ctrl run).",
             f"# shoulder-ctrl simulate {Path(law_file).with_name(f'scenario_{kind}.toml').name}",
             f"name = {toml_value(f'deploy_{kind}')}",
             f"description = {toml_value(comment_text(f'{problem.name}: {kind} on the planned trajectory'))}",
             f"problem = {toml_value(problem_file or str(Path(problem.path).resolve()))}",
             f"extra_time = {toml_value(float(extra_time))}", "",
             "[reference]", 'kind = "trajectory"', f"file = {toml_value(law_file)}", "",
             "[controller]", f"kind = {toml_value(kind)}",
             f"kp = {toml_value([float(v) for v in run.controller['kp']])}",
             f"kd = {toml_value([float(v) for v in run.controller['kd']])}", "",
             "[control]", f"rate = {toml_value(float(st['control_rate']))}", f"substeps = {int(st['substeps'])}",
             f"sampling = {toml_value(st['sampling'])}", "", "[sensors]", f"kind = {toml_value(sensors['kind'])}"]
    if sensors["kind"] != "exact":
        lines += [f"counts_per_rev = {toml_value(np.broadcast_to(np.asarray(sensors['counts_per_rev'], float), (3,)).tolist())}",
                  f"noise_std = {toml_value(np.broadcast_to(np.asarray(sensors['noise_std'], float), (3,)).tolist())}",
                  f"delay_ticks = {int(sensors['delay_ticks'])}", f"seed = {int(sensors['seed'])}"]
        if sensors["velocity_cutoff"] is not None:
            lines.append(f"velocity_cutoff = {toml_value(float(sensors['velocity_cutoff']))}")
    lines += ["", "[actuators]", f"lag = {toml_value(float(st['actuator_lag']))}",
              f"saturate = {toml_value(bool(st['saturate']))}", ""]
    return "\n".join(lines)


def _figures(run) -> dict:
    m = run.metrics()
    return {"max_error_deg": float(m["max_error_deg"]), "rms_error_deg": float(m["rms_error_deg"]),
            "saturated_fraction": float(max(m["saturated_fraction"]))}


def file_reproduces(problem, path=None) -> str:
    """"" when loading ``problem``'s file (or ``path``) gives its mechanism, limits and sensing (a scenario
    naming the file then simulates this problem), else why not (e.g. the problem carries a drive the
    selection recommends)."""
    from ..problem import load_problem
    try:
        own = load_problem(problem.path if path is None else path)
    except Exception as exc:             # noqa: BLE001 - any reason the file does not give it back
        return f"the problem file does not load ({type(exc).__name__})"
    a, b = own.mechanism, problem.mechanism
    same = (a.fingerprint() == b.fingerprint()
            and all(np.array_equal(np.asarray(getattr(a.actuators, k), float), np.asarray(getattr(b.actuators, k), float))
                    for k in ("max_torque", "max_speed"))
            and own.sensing == problem.sensing)
    return "" if same else ("the problem's drive differs from its file's (the drive the selection recommends): "
                            "the scenario simulates the file's")


#: what a successful check's cache key covers besides the folder's files (the environment make reads)
_CHECK_ENV = ("CFLAGS", "WARNINGS", "LDFLAGS", "MAKEFLAGS")
#: prefix of a check's output when it is the cached result of an identical build
CACHED_NOTE = "cached: the result of make check on byte-identical sources with the same compiler and flags"


def _check_key(folder: Path, cc: str | None) -> str | None:
    """The cache key of ``make check`` in ``folder``: SHA-256 over the build's inputs (the ``.c`` and ``.h``
    files and the Makefile: names and bytes), the compiler (its resolved path, size and modification time) and the environment make reads
    (:data:`_CHECK_ENV`); None when a file or the compiler cannot be read (then the check is run)."""
    import hashlib
    import shutil
    h = hashlib.sha256(b"shoulder_ctrl make check 1\0")
    try:
        exe = Path(shutil.which(cc or "cc") or "").resolve(strict=True)
        st = exe.stat()
        h.update(f"{exe}\0{st.st_size}\0{st.st_mtime_ns}\0".encode())
        for name in _CHECK_ENV:
            h.update(f"{name}={os.environ.get(name, '')}\0".encode())
        for f in sorted(folder.iterdir()):      # the build's inputs (export.json, README.md are not)
            if f.is_file() and (f.suffix in (".c", ".h") or f.name == "Makefile"):
                h.update(f.name.encode() + b"\0" + f.read_bytes() + b"\0")
    except (OSError, ValueError):
        return None
    return h.hexdigest()


def _run_check(folder: Path, cc: str | None) -> tuple[dict | None, str, int]:
    """``make -s check`` then ``make -s clean`` in ``folder`` (through :func:`interrupts.run`): (figures or
    None, output, exit code of the check).

    A successful check's output is kept in the compile cache (``<cache>/checks/<key>.json``, key
    :func:`_check_key`): the same sources built by the same compiler with the same flags give the same
    program and the same line, so a repeated run (the warm main job) reads it back instead of compiling
    again (the output then starts with :data:`CACHED_NOTE`). ``SHOULDER_CTRL_JIT=0`` or an unusable
    cache folder always builds. A failing check is never cached."""
    import json

    from ..codegen import _jit_disabled, cache_dir
    from .check_loop import parse_check_line
    key = None if _jit_disabled() else _check_key(folder, cc)
    record = None
    if key is not None:
        try:
            record = cache_dir() / "checks" / f"{key}.json"
            data = json.loads(record.read_text(encoding="utf-8"))
            return parse_check_line(data["stdout"]), f"{CACHED_NOTE}\n{data['output']}"[-2000:], 0
        except (OSError, ValueError, KeyError, TypeError, InputError):
            pass                          # no entry (or an unreadable one): build
    env = dict(os.environ)
    if cc:
        env["CC"] = cc
    try:
        proc = interrupts.run(["make", "-s", "check"], cwd=folder, text=True, env=env)
        interrupts.run(["make", "-s", "clean"], cwd=folder, text=True, env=env)   # the bundle keeps sources only
    except OSError as exc:
        return None, f"cannot run make: {exc.strerror or exc}", -1
    out = (proc.stdout + proc.stderr).strip()
    try:
        measured = parse_check_line(proc.stdout)
    except ValueError:
        return None, out[-2000:], proc.returncode
    if record is not None and proc.returncode == 0:
        from ..codegen import _publish
        try:
            record.parent.mkdir(parents=True, exist_ok=True)
            _publish(record, json.dumps({"stdout": proc.stdout, "output": out[-1800:]}).encode())
        except OSError:                   # a read-only or full cache: the result stands, uncached
            pass
    return measured, out[-2000:], proc.returncode


def deploy_bundle(problem, context: dict, folder, *, build: bool = True, kinds=DEPLOY_KINDS) -> DeployResult:
    """Write the deploy bundle of the main job's design into ``folder`` (see the module docstring).

    Parameters
    ----------
    problem : Problem
    context : dict
        The main job's context: ``trajectory`` (the plan), ``simulation`` (StageSimulations).
    folder : path
        The bundle folder (created).
    build : bool
        Build each C folder and run its closed-loop check (``make check``); False: write only.
    kinds : tuple of str
        The controllers to deploy (those the simulate stage ran).

    Returns
    -------
    DeployResult
    """
    from ..report.writers import write_json, write_text
    from ..scenario import build_reference, load_scenario
    from ..timing.law import timing_law
    from .build import find_compiler
    from .exporter import export_controller
    folder = Path(folder)
    runs = context["simulation"]
    law = timing_law(context["trajectory"])
    files = [write_json(folder / "timing_law.json", law)]
    scenario_note = file_reproduces(problem)
    problem_file = None
    if scenario_note and getattr(problem, "drives_given", False) and len(problem.drives) == 3:
        # the drive the selection picked: a problem file of it, used when it loads back to the same problem
        from .problem_file import selected_problem_text
        written = write_text(folder / SELECTED_PROBLEM, selected_problem_text(problem))
        files.append(written)
        why = file_reproduces(problem, written)
        if why:
            scenario_note = (f"{SELECTED_PROBLEM} (the selected drive's problem file) does not reproduce the problem "
                             f"({why}); the scenario simulates the problem's own file")
        else:
            problem_file, scenario_note = SELECTED_PROBLEM, ""
    todo = []
    for kind in kinds:
        if kind not in runs.kinds:
            continue
        run = runs.results[runs.kinds.index(kind)]
        sc_path = write_text(folder / f"scenario_{kind}.toml",
                             scenario_text(problem, run, kind, runs.extra_time, "timing_law.json", problem_file))
        files.append(sc_path)
        sc = replace(load_scenario(sc_path), problem=problem)     # the same file: the main job's model, built once
        reference = build_reference(sc)
        expected = _figures(run)
        why = "" if run.success else f"not built: the report's run failed ({run.message})"
        try:
            result = export_controller(sc, folder / f"c_{kind}", reference=reference, check=not why, expected=expected)
        except InputError as exc:          # a plant the C check cannot run (backlash): the library alone
            why = f"not built: {exc}"
            result = export_controller(sc, folder / f"c_{kind}", reference=reference)
        files += list(result.files)
        todo.append((kind, sc_path, result, expected, why))
    trajectory = reference if todo else None
    cc = find_compiler()
    outcomes: list = [(None, why or "not built (deploy build off)", None) for *_, why in todo]
    runnable = [k for k, (*_, why) in enumerate(todo) if not why]
    if build and runnable:
        if cc is None:
            for k in runnable:
                outcomes[k] = (None, "not built: no C compiler ($CC or cc on PATH)", None)
        else:
            for k, outcome in zip(runnable, _checks([todo[k][2].out_dir for k in runnable], cc)):
                outcomes[k] = outcome
    checks = []
    for (kind, sc_path, result, expected, _), (measured, output, code) in zip(todo, outcomes):
        if code is None:
            status = "not built"
        elif measured is None:
            status = "failed"
        else:
            from .check_loop import CHECK_TOL_DEG
            ok = (abs(measured["max_error_deg"] - expected["max_error_deg"]) <= CHECK_TOL_DEG
                  and abs(measured["rms_error_deg"] - expected["rms_error_deg"]) <= CHECK_TOL_DEG
                  and abs(measured["saturated_fraction"] - expected["saturated_fraction"]) <= 1e-12)
            status = "match" if ok and code == 0 else "mismatch"
        checks.append(DeployCheck(kind, result.out_dir.name, sc_path.name, expected, measured, status, output))
    bad = [c for c in checks if c.status in ("failed", "mismatch")]
    built = [c for c in checks if c.status == "match"]
    message = (f"{len(checks)} controller(s) exported; closed-loop check in C: "
               + (f"{len(built)} match the report's figures to 1e-6 deg" if built else "not run")
               + (f", {len(bad)} do not ({', '.join(c.kind + ': ' + c.status for c in bad)})" if bad else ""))
    result = DeployResult(not bad, message, folder, trajectory, float(runs.rate_hz), tuple(checks), tuple(files),
                          scenario_note)
    manifest = dict(result.summary(), problem=str(problem.path), reference=runs.source, sensing=runs.sensing,
                    timing_law="timing_law.json: the exact timing law (docs/export.md)", scenario_note=scenario_note)
    files.append(write_json(folder / "deploy.json", manifest))
    return DeployResult(result.success, message, folder, trajectory, result.rate_hz, result.checks, tuple(files),
                        scenario_note)


def _checks(folders, cc) -> list:
    """:func:`_run_check` of each folder, two at a time (threads; the compilers through interrupts.run)."""
    if len(folders) == 1:
        return [_run_check(folders[0], cc)]
    from concurrent.futures import ThreadPoolExecutor
    pool = ThreadPoolExecutor(max_workers=min(len(folders), 2))
    try:
        with interrupts.deferred():      # a thread being started is not yet the pool's to join
            futures = [pool.submit(_run_check, f, cc) for f in folders]
        return [f.result() for f in futures]
    finally:                             # an interrupt: queued jobs dropped, running compilers killed
        with interrupts.deferred():
            pool.shutdown(wait=True, cancel_futures=True)
