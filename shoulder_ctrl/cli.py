"""The ``shoulder-ctrl`` command line: a thin shell over the library (no numerics here).

Errors of the library (:class:`~shoulder_ctrl.errors.ShoulderCtrlError`) become one line on
stderr and exit code 2 (bad input) or 1 (infeasible, solver failure); others keep their traceback.
"""

from __future__ import annotations

import contextlib
import functools
import os
import sys
from pathlib import Path
from typing import Optional

from . import interrupts

if __name__ == "__main__" or os.path.basename(sys.argv[0] if sys.argv else "") == "shoulder-ctrl":
    interrupts.install(armed=False, watchdog=True)   # before the slower imports: a signal there is recorded

import typer

from .errors import ShoulderCtrlError

app = typer.Typer(add_completion=False, no_args_is_help=True, rich_markup_mode=None,
                  pretty_exceptions_enable=False, context_settings={"help_option_names": ["-h", "--help"]},
                  help="Trajectories, controllers and motor selection for a 3-RRR spherical shoulder.")


def _version(value: bool) -> None:
    if value:
        from . import __version__
        typer.echo(f"shoulder-ctrl {__version__}")
        raise typer.Exit(0)


@app.callback()
def _root(version: bool = typer.Option(False, "--version", callback=_version, is_eager=True,
                                       help="print the version and exit")) -> None:
    """Trajectories, controllers and motor selection for a 3-RRR spherical shoulder."""


def _check_outputs(kwargs: dict) -> None:
    """Refuse unusable --out / --json paths before any work (one line, exit 2)."""
    from .report.writers import check_output_file, check_output_folder
    if kwargs.get("out") is not None:
        check_output_folder(Path(kwargs["out"]), "--out")
    if kwargs.get("json_path") is not None:
        check_output_file(Path(kwargs["json_path"]), "--json")


def _number(option: str, value, unit: str = "", *, gt=None, ge=None, le=None, lt=None) -> None:
    """Refuse a numeric option that is not finite or lies outside its bounds (one line naming it, exit 2).

    ``None`` (the option not given) passes; ``unit`` is shown after the value.
    """
    import math
    from .errors import InputError
    if value is None:
        return
    shown = f"{option} = {value:g}" + (f" {unit}" if unit else "")
    if not math.isfinite(value):
        raise InputError(f"{shown}: must be a finite number")
    for bound, ok, rule in ((gt, value > (gt or 0), ">"), (ge, value >= (ge or 0), ">="),
                            (lt, value < (lt or 0), "<"), (le, value <= (le or 0), "<=")):
        if bound is not None and not ok:
            raise InputError(f"{shown}: must be {rule} {bound:g}" + (f" {unit}" if unit else ""))


@contextlib.contextmanager
def _options_named(options: dict):
    """Within the block, a library error naming a parameter (``fault = 'x'``) names its option instead.

    ``options`` maps parameter names (as the library's messages spell them) to option names
    (``{"fault": "--fault"}``); only :class:`~shoulder_ctrl.errors.InputError` is renamed.
    """
    import re
    from .errors import InputError
    names = re.compile(r"(?<![\w.-])(" + "|".join(sorted(map(re.escape, options), key=len, reverse=True))
                       + r")(?=( = |:| and ))")
    try:
        yield
    except InputError as exc:
        raise InputError(names.sub(lambda m: options[m.group(1)], str(exc))) from None


def guarded(fn):
    """Turn library errors into a one-line message on stderr and the error's exit code."""
    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        import warnings
        with warnings.catch_warnings(record=True) as caught:    # filters kept (-W error still raises)
            try:
                _check_outputs(kwargs)
                with _all_or_nothing():          # an interrupt or a failure leaves --out as it was
                    result = fn(*args, **kwargs)
            except ShoulderCtrlError as exc:
                _error(exc, exc.exit_code)
            except OSError as exc:       # a full disk, a folder removed under the run: one line, exit 1
                _error(_os_error_text(exc), 1)
            except Exception as exc:
                if isinstance(exc, typer.Exit) or type(exc).__name__ == "Exit":
                    _warnings(caught)
                raise
        _warnings(caught)
        return result
    return wrapper


def _all_or_nothing():
    """The command's files go into place together at its end (with its exit code 1 too), or none."""
    from .report.writers import all_or_nothing
    return all_or_nothing(keep=(typer.Exit,))


def _error(message, code: int):
    """Print ``error: message`` (made safe by :func:`~shoulder_ctrl.errors.printable`) and exit."""
    from .errors import printable
    typer.echo(f"error: {printable(message)}", err=True)
    raise typer.Exit(code)


def _os_error_text(exc: OSError) -> str:
    """An operating-system error as one line: what failed on which file, never a traceback."""
    what = exc.strerror or type(exc).__name__
    name = f" {exc.filename}" if getattr(exc, "filename", None) else ""
    return f"cannot complete the run:{name}: {what}"


def _warnings(caught) -> None:
    """After a run that ended without an error: each distinct warning as one printable line."""
    from .errors import printable
    for text in dict.fromkeys(f"{w.category.__name__}: {w.message}" for w in caught):
        typer.echo(f"warning: {printable(text, 200)}", err=True)


def _echo_table(title: str, header: list[str], rows: list[list]) -> None:
    from rich.console import Console
    from rich.table import Table
    table = Table(title=title)
    for h in header:
        table.add_column(h)
    for r in rows:
        table.add_row(*[f"{v:.4g}" if isinstance(v, float) else str(v) for v in r])
    Console().print(table)


def _conclude(result, out: Path, json_path: Optional[Path] = None, summary: Optional[dict] = None) -> None:
    """Print a result's message, write its JSON summary, and exit 1 when it did not succeed."""
    from .report import write_json
    typer.echo(result.message)
    if json_path:
        write_json(json_path, result.summary() if summary is None else summary)
    typer.echo(f"wrote {out}")
    if not result.success:
        raise typer.Exit(1)


@app.command()
@guarded
def analyze(problem: Path = typer.Argument(..., help="problem file (TOML)"),
            dt: float = typer.Option(1e-3, help="time step of the grid, s"),
            duration: Optional[float] = typer.Option(None, help="duration, s (default: the motion's)"),
            out: Path = typer.Option(Path("out/analysis"), help="folder for CSV and figures"),
            json_path: Optional[Path] = typer.Option(None, "--json", help="write the summary JSON here")):
    """The paper's analysis of the problem's motion: rates, torques, inertias (Figs 4-6)."""
    from .analysis import analyze as run_analysis, paper_comparison, paper_grid_analysis
    from .problem import load_problem
    from .report import write_json
    from .report.analysis import analysis_section
    prob = load_problem(problem)
    result = run_analysis(prob, dt, duration)
    grid = paper_grid_analysis(prob)
    stage = analysis_section(result, out, grid)
    if grid is not None:
        _echo_table("analysis against the paper", ["quantity", "ours", "ours, paper grid", "paper", "ratio"],
                    paper_comparison(result, grid))
    else:
        s = result.summary()
        _echo_table("analysis", ["joint", "max |dtheta| rad/s", "max |tau| N*m"],
                    [[j + 1, s["max_abs_joint_rate"][j], s["max_abs_torque"][j]] for j in range(3)])
    if json_path:
        write_json(json_path, stage.summary)
    typer.echo(f"wrote {out}")


def _stage_progress():
    """A progress callback for the main job: one line per stage with its elapsed time on stderr
    (a live line on a terminal, plain lines when piped)."""
    import time
    tty = sys.stderr.isatty()
    t_start = time.perf_counter()

    def progress(k, n, name, elapsed, status):
        if elapsed is None:
            if tty:
                typer.echo(f"[{k}/{n}] {name} ...", err=True, nl=False)
            return
        line = f"[{k}/{n}] {name}: {status} in {elapsed:.1f} s (total {time.perf_counter() - t_start:.1f} s)"
        typer.echo(("\r\033[K" if tty else "") + line, err=True)
    return progress


@app.command()
@guarded
def run(problem: Path = typer.Argument(..., help="problem file (TOML)"),
        out: Path = typer.Option(Path("out/report"), help="report folder (replaced whole at the end)"),
        exact_state: bool = typer.Option(False, "--exact-state",
                                         help="simulate with exact state instead of encoders, delay and "
                                              "differenced velocity"),
        figures: bool = typer.Option(True, "--figures/--no-figures", help="draw the PNG figures (off for studies)"),
        deploy_build: bool = typer.Option(True, "--deploy-build/--no-deploy-build", help="build and check deploy/'s C"),
        scheduler: Optional[str] = typer.Option(None, help="Dask scheduler address for the selection's closed "
                                                "loop (default: this process)")):
    """The main job: every stage on one problem; writes index.md (decision first) and summary.json.

    Exit code 0 when every criterion passes (warnings allowed), 1 when any fails, 2 on bad input.
    """
    from .pipeline import run as run_pipeline
    result = run_pipeline(problem, out, progress=_stage_progress(), realistic_sensing=not exact_state,
                          figures=figures, deploy_build=deploy_build, scheduler=scheduler)
    for s in result.stages:
        typer.echo(f"{s.name}: {s.status}" + (f" ({s.deciding()})" if s.status != "pass" and s.deciding() else ""))
    for v in result.decision.verdicts:
        if v.status in ("fail", "warn"):
            typer.echo(f"decision: {v.line()}")
    typer.echo(f"verdict: {result.decision.status}")
    typer.echo(f"report: {result.index}")
    if not result.success:
        raise typer.Exit(1)


@app.command()
@guarded
def plan(problem: Path = typer.Argument(..., help="problem file (TOML) with a [path] table"),
         method: Optional[str] = typer.Option(None, help="topp | smooth | collocation | ruckig | casadi "
                                              "(default: the problem's [timing], see `plan()`)"),
         rate: float = typer.Option(1000.0, help="sampling rate of the CSV and the trajectory export, Hz"),
         out: Path = typer.Option(Path("out/plan"), help="folder for CSV, JSON and figures"),
         json_path: Optional[Path] = typer.Option(None, "--json", help="write the summary JSON here")):
    """Time the problem's path under the motors' torque and speed limits."""
    from .config import MAX_CONTROL_RATE_HZ, MAX_SAMPLES, MIN_SAMPLING_RATE_HZ
    from .errors import InputError
    from .problem import load_problem
    from .report.timing import write_export, write_outputs
    from .timing import model_for, plan as run_plan
    _number("--rate", rate, "Hz", ge=MIN_SAMPLING_RATE_HZ, le=MAX_CONTROL_RATE_HZ)
    prob = load_problem(problem)
    with _options_named({"method": "--method"}):
        result = run_plan(prob, method)
    if result.trajectory is not None and not result.trajectory.duration * rate <= MAX_SAMPLES:
        raise InputError(f"--rate = {rate:g} Hz over the plan's {result.trajectory.duration:g} s: more than "
                         f"{MAX_SAMPLES:.3g} samples (lower the rate)")
    if result.interpolation and result.interpolation["rate_hz"] != rate:   # the drive's view at --rate
        from .timing.planner import with_interpolation
        result = with_interpolation(prob, result, rate)
    write_outputs(result, model_for(prob), out, rate=rate)
    if result.trajectory is not None:   # trajectory.csv + trajectory_joint_trajectory.json at --rate
        write_export(result.trajectory, model_for(prob), out, rate=rate)
    s = result.summary()
    _echo_table(f"plan ({result.method}): {result.duration_s:.4f} s",
                ["joint", "max |tau| N*m", "max_torque", "max |dtheta| rad/s", "max_speed"],
                [[j + 1, s["max_abs_torque"][j], s["limits"]["max_torque"][j], s["max_abs_joint_rate"][j],
                  s["limits"]["max_speed"][j]] for j in range(3)])
    if result.interpolation:
        from .report.timing import interpolation_text
        typer.echo(interpolation_text(result.interpolation, (result.details or {}).get("torque_headroom")))
    _conclude(result, out, json_path, s)


# --- simulate (issue 4): add the `simulate` command here --------------------------------------
@app.command()
@guarded
def simulate(scenario: Path = typer.Argument(..., help="scenario file (TOML), e.g. sims/paper_computed_torque.toml"),
             out: Path = typer.Option(Path("out/sim"), help="folder for CSV, JSON and figures"),
             json_path: Optional[Path] = typer.Option(None, "--json", help="write the summary JSON here"),
             method: Optional[str] = typer.Option(None, help="auto | compiled | python (default: the scenario's)")):
    """Closed-loop simulation of a scenario: plant, actuators, sensors and controller."""
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn
    from .errors import InputError
    from .report.simulation import write_outputs
    from .scenario import load_scenario, run_scenario
    if method is not None and method not in ("auto", "compiled", "python"):
        raise InputError(f"--method = {method!r}: must be auto, compiled or python")
    sc = load_scenario(scenario)
    with Progress(TextColumn("{task.description}"), BarColumn(), TextColumn("{task.percentage:>3.0f}%"),
                  TimeRemainingColumn(), console=Console(stderr=True), transient=True,
                  disable=not sys.stderr.isatty()) as bar:      # piped: no bar, not even its blank line
        task = bar.add_task(f"simulating {sc.name}", total=None)
        result = run_scenario(sc, method=method,
                              progress=lambda done, total: (interrupts.point("simulate:progress"),
                                                            bar.update(task, completed=done, total=total)))
    write_outputs(result, out, sc.name, json_path=json_path)
    s = result.summary()
    _echo_table(f"{sc.name}: rms error {s['rms_error_deg']:.4g} deg, max {s['max_error_deg']:.4g} deg",
                ["joint", "peak |tau| N*m", "rms tau N*m", "max_torque", "saturated fraction", "rms joint error rad"],
                [[j + 1, s["peak_torque"][j], s["rms_torque"][j], s["tau_max"][j], s["saturated_fraction"][j],
                  s["joint_rms_error"][j]] for j in range(3)])
    _conclude(result, out)


# --- tune (issue 5): add the `tune` command here ----------------------------------------------
@app.command()
@guarded
def tune(problem: Path = typer.Argument(..., help="problem file (TOML)"),
         bandwidth: Optional[float] = typer.Option(None, help="closed-loop bandwidth target, Hz (default 10)"),
         settling: Optional[float] = typer.Option(None, help="2 % settling-time target, s (instead of --bandwidth)"),
         damping: Optional[float] = typer.Option(None, help="damping ratio of the placed poles (default 0.7)"),
         phase_margin: Optional[float] = typer.Option(None, "--phase-margin",
                                                      help="phase margin target, deg (instead of --damping)"),
         rate: float = typer.Option(1000.0, help="control rate, Hz"),
         delay: Optional[int] = typer.Option(None, help="ticks of delay between measurement and torque "
                                                        "(default: the problem's [sensors] delay_ticks, else 1)"),
         lag: float = typer.Option(0.0, help="actuator (torque loop) time constant, s"),
         velocity: str = typer.Option("difference", help="difference | exact: how the drive gets joint rates"),
         velocity_filter: Optional[float] = typer.Option(None, "--velocity-filter",
                                                         help="low-pass on the differences, Hz (default: the "
                                                              "problem's [sensors] velocity_cutoff, else none)"),
         verify: bool = typer.Option(False, "--verify/--no-verify", help="also simulate the tuned gains"),
         lqr: bool = typer.Option(False, "--lqr/--no-lqr",
                                  help="also design an LQR on the linearised coupled model and compare (~1 s)"),
         out: Path = typer.Option(Path("out/tune"), help="folder for the gains TOML, report and figures"),
         json_path: Optional[Path] = typer.Option(None, "--json", help="write the summary JSON here")):
    """Design PD + feedforward and computed-torque gains, checked over the workspace."""
    import time
    from .problem import load_problem
    from .report.tuning import write_outputs
    from .tuning import DesignTarget, tune as run_tune
    options = {"bandwidth_hz": "--bandwidth", "bandwidth": "--bandwidth", "settling_time": "--settling",
               "damping": "--damping", "phase_margin_deg": "--phase-margin", "rate_hz": "--rate",
               "delay_ticks": "--delay", "actuator_lag": "--lag", "velocity_filter_hz": "--velocity-filter",
               "velocity": "--velocity"}
    start = time.monotonic()
    held: list[str] = []      # until the design has accepted the target, so a bad value stays one line

    def step(name: str) -> None:
        interrupts.point(f"tune:{name}")
        line = f"tune: {name} ({time.monotonic() - start:.1f} s)"
        if name in ("loading the problem", "workspace survey", "PD design per joint"):
            held.append(line)
            return
        for h in held:
            typer.echo(h, err=True)
        held.clear()
        typer.echo(line, err=True)

    with _options_named(options):      # name the options, not the DesignTarget fields
        target = DesignTarget(rate_hz=rate, bandwidth_hz=bandwidth, settling_time=settling, damping=damping,
                              phase_margin_deg=phase_margin, delay_ticks=1 if delay is None else delay,
                              actuator_lag=lag, velocity=velocity, velocity_filter_hz=velocity_filter)
        step("loading the problem")
        prob = load_problem(problem)
        if (delay is None or velocity_filter is None) and "sensors" in prob.raw:   # the loop the drive runs
            from dataclasses import replace
            target = replace(target, delay_ticks=prob.sensing.delay_ticks if delay is None else delay,
                             velocity_filter_hz=(prob.sensing.velocity_cutoff if velocity_filter is None
                                                 and velocity == "difference" else velocity_filter))
        prob.model.compile()
        result = run_tune(prob, target, lqr=lqr, progress=step)
    if verify:
        from .tuning import verify as run_verify
        result = run_verify(result, prob,
                            progress=lambda name: step(name if name == "verdicts" else f"simulating {name}"))
    step("writing the report and figures")
    write_outputs(result, out)
    step("done")
    rob = result.robustness
    _echo_table(f"tuned gains: {target.describe()}",
                ["joint", "Kp N*m/rad", "Kd N*m*s/rad", "bandwidth Hz (min/nom/max J)", "GM dB (min)", "PM deg (min)"],
                [[j + 1, float(result.kp[j]), float(result.kd[j]),
                  " / ".join(f"{rob[c][j].bandwidth_hz:.3g}" for c in ("min", "nominal", "max")),
                  min(rob[c][j].gain_margin_db for c in rob), min(rob[c][j].phase_margin_deg for c in rob)]
                 for j in range(3)])
    ct = result.computed_torque
    typer.echo(f"computed torque: kp = {ct.kp:.5g} 1/s^2, kd = {ct.kd:.5g} 1/s; "
               f"stable at all {len(result.survey.psi)} sampled postures: {result.stable_all_postures}")
    if result.lqr is not None:
        cmp = result.lqr.figures
        typer.echo(f"LQR: worst pole modulus over postures {cmp['lqr_pd']['max_pole_modulus']:.4f} as PD + ff "
                   f"({cmp['lqr_state']['max_pole_modulus']:.4f} full state) against "
                   f"{cmp['pd']['max_pole_modulus']:.4f} for the diagonal PD; {result.lqr.design.message}")
    for v in result.verdicts:
        typer.echo(v.line())
    _conclude(result, out, json_path)


# --- select-motors (issue 6): add the `select-motors` command here ----------------------------
@app.command("select-motors")
@guarded
def select_motors(problem: Path = typer.Argument(..., help="problem file (TOML)"),
                  catalog: Optional[Path] = typer.Option(None, help="catalogue (TOML, same schema as the shipped one)"),
                  cycle: Optional[list[str]] = typer.Option(
                      None, help="duty cycle: motion | plan:METHOD (e.g. plan:topp) | FILE.csv (t, alpha, beta, gamma); "
                                 "repeatable; default: plan:METHOD (the [path] timed by its [timing] method) and motion"),
                  objective: Optional[str] = typer.Option(None, help="mass | margin | cost (default mass)"),
                  scheduler: Optional[str] = typer.Option(None, help="Dask scheduler address (default: local threads)"),
                  out: Path = typer.Option(Path("out/motors"), help="folder for CSV, JSON and figures"),
                  json_path: Optional[Path] = typer.Option(None, "--json", help="write the summary JSON here"),
                  dt: Optional[float] = typer.Option(None, help="sample spacing of the cycles, s (default 0.001)"),
                  dwell: Optional[float] = typer.Option(None, help="rest at the final posture per cycle, s (default 0)"),
                  ambient: Optional[float] = typer.Option(None, help="ambient temperature, degC (default 25)"),
                  codesign: Optional[bool] = typer.Option(None, "--codesign/--no-codesign",
                                                          help="re-time the path with each candidate's limits (Pareto front)"),
                  top: int = typer.Option(5, help="feasible and unverified rows shown per joint"),
                  show_rejected: bool = typer.Option(False, "--show-rejected",
                                                     help="also list every rejected candidate with its reason")):
    """Rank motors and gearheads for each joint on the coupled load of the duty cycle(s)."""
    from .errors import InputError
    from .motors import run_study, study_settings
    from .motors.options import MAX_AMBIENT_C
    from .problem import load_problem
    from .report.motors import write_selection
    if top < 0:
        raise InputError(f"--top = {top}: must be >= 0")
    _number("--ambient", ambient, "degC", gt=-273.15, le=MAX_AMBIENT_C)
    if catalog is not None and not catalog.is_file():
        raise InputError(f"--catalog {catalog}: must name a catalogue file (TOML)")
    prob = load_problem(problem)
    settings = study_settings(prob, catalog=catalog, cycles=cycle, objective=objective, dt=dt, dwell=dwell,
                              ambient=ambient, codesign=codesign)
    result = run_study(prob, settings, scheduler=scheduler, progress=True)
    write_selection(result, out)
    terminal = sys.stdout.isatty()          # piped: full names, one tab-separated line per row (no rich table)
    for j, r in enumerate(result.rankings):
        header, rows = result.table(j, top=top, include_rejected=show_rejected, compact=True)
        title = f"joint {j + 1}: {r.n_feasible} feasible, {r.n_unverified} unverified, {r.n_rejected} rejected"
        if terminal:
            _echo_table(title, header, rows)
        else:
            typer.echo(title)
            for row in [header, *rows]:
                typer.echo("\t".join(f"{v:.4g}" if isinstance(v, float) else str(v) for v in row))
    from .criteria import worst
    for j, verdicts in enumerate(result.verdicts):      # one line per joint: the recommended drive's margins
        shown = ", ".join(f"{v.name} {v.value:.3g} ({v.status})" for v in verdicts)
        typer.echo(f"joint {j + 1} margins (rating / need, >= {result.motor_margin:g}): {worst(verdicts)}: {shown}")
    if result.codesign is not None:
        cd = result.codesign
        _echo_table(f"co-design Pareto front: {cd.message}", ["motor", "gearhead", "N", "mass kg (x3)", "cycle s"],
                    [[cd.points[k].motor, cd.points[k].gearhead, cd.points[k].ratio, cd.points[k].mass_kg,
                      cd.points[k].cycle_time_s] for k in cd.pareto])
    for note in result.notes:
        typer.echo(f"note: {note}")
    _conclude(result, out, json_path)


# --- export (issue 14) -----------------------------------------------------------------------
@app.command()
@guarded
def export(scenario: Path = typer.Argument(..., help="scenario file (TOML), e.g. sims/paper_computed_torque.toml"),
           out: Path = typer.Option(Path("out/export"), help="folder for the C library's sources"),
           prefix: str = typer.Option("shc", help="prefix of every C symbol"),
           fault: str = typer.Option("zero", help="torque on a fault: zero | hold"),
           with_plant: bool = typer.Option(False, "--with-plant", help="also export the plant's tick (HIL tests)"),
           check: bool = typer.Option(False, "--check", help="also make check: the closed loop in C (implies --with-plant)")):
    """Write the scenario's controller as a dependency-free C99 library (see docs/export.md)."""
    from .export import export_controller
    with _options_named({"prefix": "--prefix", "fault": "--fault"}):
        result = export_controller(scenario, out, prefix=prefix, fault=fault, with_plant=with_plant, check=check)
    typer.echo(result.message)


# --- design (issue 23) -----------------------------------------------------------------------
@app.command()
@guarded
def design(problem: Path = typer.Argument(..., help="problem file (TOML) with a [design] table"),
           evaluations: Optional[int] = typer.Option(None, help="budget: designs evaluated (default: [design])"),
           max_seconds: Optional[float] = typer.Option(None, "--max-seconds", help="budget: seconds of optimisation"),
           population: Optional[int] = typer.Option(None, help="designs per generation (default: [design])"),
           seed: Optional[int] = typer.Option(None, help="seed of the optimiser (default: [design], else 1)"),
           refine: Optional[bool] = typer.Option(None, "--refine/--no-refine",
                                                 help="gradient refinement of the chosen designs"),
           scheduler: Optional[str] = typer.Option(None, help="Dask scheduler address (default: this process)"),
           out: Path = typer.Option(Path("out/design"), help="folder for pareto.csv, design.json, problem files, figures"),
           json_path: Optional[Path] = typer.Option(None, "--json", help="also write the summary JSON here"),
           figures: bool = typer.Option(True, "--figures/--no-figures", help="draw the PNG figures"),
           main_job: bool = typer.Option(True, "--main-job/--no-main-job", help="main job on design 1 into OUT/recommended")):
    """Optimise the shoulder's geometry and mass model for the [design] task; the Pareto front, problem files, main job."""
    from .design import design_settings, run_design
    from .problem import load_problem
    from .report.design import check_main_job_folder as check_folder, write_study
    with _options_named({"evaluations": "--evaluations", "max_seconds": "--max-seconds",
                         "population": "--population", "seed": "--seed"}):
        prob = load_problem(problem)
        settings = design_settings(prob, evaluations=evaluations, max_seconds=max_seconds, population=population,
                                   seed=seed, refine=refine)
    result = check_folder(out, main_job) or run_design(prob, settings, scheduler=scheduler, progress=True)
    s, objs = result.summary(), list(settings.objectives)
    rows = [[f"design {r + 1}"] + [result.front[k].metrics[o] for o in objs] for r, k in enumerate(result.chosen)]
    if result.baseline is not None and result.baseline.metrics:
        rows.append([f"{prob.name} (own)"] + [result.baseline.metrics.get(o) for o in objs])
    _echo_table(f"design of {prob.name}: {len(result.front)} Pareto designs, {s['evaluations']} evaluated "
                f"({s['where']})", ["design"] + objs, rows)
    typer.echo(f"evaluation: {s['designs_per_s']:.0f} designs/s; optimiser wall time {s['wall_s']:.2f} s")
    job = write_study(result, prob, out, json_path=json_path, figures=figures, main_job=main_job,
                      progress=_stage_progress(), scheduler=scheduler)
    typer.echo(job.line() if job is not None else "main job: skipped (--no-main-job)")
    _conclude(result, out)


# --- workspace (issue 22 item 3) -------------------------------------------------------------
@app.command()
@guarded
def workspace(problem: Path = typer.Argument(..., help="problem file (TOML)"),
              max_tilt: Optional[float] = typer.Option(None, "--max-tilt", help="largest tilt of the cone, rad "
                                                       "(default: the problem's [workspace], else pi/6)"),
              torsion: Optional[tuple[float, float]] = typer.Option(None, "--torsion", metavar="MIN MAX",
                                                                    help="torsion range, rad (default +-pi/6)"),
              torsions: Optional[str] = typer.Option(None, "--torsions", metavar="LIST",
                                                     help="torsions of the maps drawn, rad, comma-separated "
                                                          "(default: the range's ends and middle)"),
              resolution: Optional[int] = typer.Option(None, help="tilt-angle cells (2x as many directions and "
                                                                  "as many torsions; default 24)"),
              min_link_angle: Optional[float] = typer.Option(None, "--min-link-angle",
                                                             help="least angle between links of two limbs, rad"),
              axis: Optional[tuple[float, float, float]] = typer.Option(None, "--axis", metavar="X Y Z",
                                                                        help="torsion axis (default: unit sum of "
                                                                             "the platform axes)"),
              out: Path = typer.Option(Path("out/workspace"), help="folder for workspace.json, CSV and figures"),
              json_path: Optional[Path] = typer.Option(None, "--json", help="also write the summary JSON here")):
    """Reachability, singularity distances, dexterity and link clearance over a cone of tilt and torsion."""
    from .problem import load_problem
    from .report.workspace import write_outputs
    from .workspace import parse_angle_list, workspace as run_workspace, workspace_settings
    names = {"max_tilt": "--max-tilt", "torsion": "--torsion", "torsions": "--torsions", "resolution": "--resolution",
             "min_link_angle": "--min-link-angle", "torsion_axis": "--axis"}
    with _options_named(names):
        listed = None if torsions is None else parse_angle_list(torsions)
        prob = load_problem(problem)
        settings = workspace_settings(prob, max_tilt=max_tilt, torsion=None if torsion is None else list(torsion),
                                      torsions=listed, resolution=resolution, min_link_angle=min_link_angle,
                                      torsion_axis=None if axis is None else list(axis))
    prob.model.compile(["ik", "velocity_map", "singularity"])
    result = run_workspace(prob, settings)
    write_outputs(result, out, json_path=json_path)
    s = result.summary()
    cone = s["cone"]
    _echo_table(f"workspace of {result.mechanism}: {cone['orientations']} orientations",
                ["set", "reachable", "GCI", "min 1/kappa", "nearest singularity", "min link angle rad"],
                [[name, part["reachable_fraction"], part.get("gci"), part.get("min_dexterity"),
                  part.get("min_nearest_singularity"), part.get("min_link_angle")]
                 for name, part in [("cone", cone)] + [(c["kind"], c) for c in s["curves"]]])
    _conclude(result, out)


# --- identification (issue 24): excite and identify --------------------------------------------
@app.command()
@guarded
def excite(problem: Path = typer.Argument(..., help="problem file (TOML)"),
           period: float = typer.Option(10.0, help="base period T of the Fourier series, s"),
           harmonics: int = typer.Option(5, help="number of harmonics"),
           periods: int = typer.Option(1, help="periods in the exported trajectory"),
           amplitude: float = typer.Option(0.5, help="largest |psi_j - psi0_j|, rad"),
           joint_range: Optional[float] = typer.Option(None, "--joint-range",
                                                       help="largest |theta_j - theta_j(psi0)|, rad (default: none)"),
           speed_fraction: float = typer.Option(0.8, "--speed-fraction", help="fraction of max_speed usable"),
           torque_fraction: float = typer.Option(0.6, "--torque-fraction", help="fraction of max_torque usable"),
           singularity_margin: float = typer.Option(0.1, "--singularity-margin",
                                                    help="least singularity measure (serial, parallel, Euler)"),
           criterion: str = typer.Option("cond", help="cond (condition number) | logdet"),
           coordinates: str = typer.Option("task", help="task (Fourier series in psi) | joint (in theta)"),
           starts: int = typer.Option(4, help="random starts of the optimisation"),
           seed: int = typer.Option(0, help="seed of the random starts"),
           rate: float = typer.Option(1000.0, help="rate of the CSV export and of the limits' fine check, Hz"),
           out: Path = typer.Option(Path("out/excite"), help="folder for CSV, JSON and figures"),
           json_path: Optional[Path] = typer.Option(None, "--json", help="also write the summary JSON here")):
    """An excitation trajectory for identification, optimised for the base-parameter regressor's condition."""
    from .identification import ExcitationSettings, design_excitation
    from .problem import load_problem
    from .report.identification import write_excitation
    names = {f"excitation.{k}": f"--{k.replace('_', '-')}" for k in
             ("period", "harmonics", "periods", "amplitude", "joint_range", "speed_fraction", "torque_fraction",
              "singularity_margin", "criterion", "starts", "seed", "check_rate", "coordinates")}
    names["excitation.check_rate"] = "--rate"
    with _options_named(names):
        settings = ExcitationSettings(period=period, harmonics=harmonics, periods=periods, amplitude=amplitude,
                                      joint_range=joint_range, speed_fraction=speed_fraction,
                                      torque_fraction=torque_fraction, singularity_margin=singularity_margin,
                                      criterion=criterion, starts=starts, seed=seed, check_rate=rate,
                                      coordinates=coordinates)
    prob = load_problem(problem)
    prob.model.compile()
    result = design_excitation(prob.model, settings)
    write_excitation(result, prob.model, out, rate=rate)
    _conclude(result, out, json_path)


@app.command()
@guarded
def identify(problem: Path = typer.Argument(..., help="problem file (TOML): the nominal model"),
             data: list[Path] = typer.Argument(..., help="measured CSV files: t, theta1..3, tau1..3 [, dtheta1..3]"),
             validate: Optional[Path] = typer.Option(None, "--validate", help="a second data file: torque "
                                                     "prediction of the nominal and the identified model"),
             cutoff: Optional[float] = typer.Option(None, help="low-pass cut-off, Hz (default: from the data)"),
             min_speed: float = typer.Option(0.0, "--min-speed", help="drop a joint's equation below this "
                                             "|dtheta| (speed reversals), rad/s"),
             singularity_margin: float = typer.Option(0.05, "--singularity-margin",
                                                      help="drop postures below this singularity measure"),
             max_condition: float = typer.Option(1e4, "--max-condition", help="directions of the scaled "
                                                 "regressor weaker than s_max / this are unidentified"),
             max_torque_uncertainty: float = typer.Option(0.03, "--max-torque-uncertainty",
                                                          help="a parameter whose uncertainty could move a generic "
                                                               "motion's torque by more than this fraction of "
                                                               "max_torque is unidentified"),
             out: Path = typer.Option(Path("out/identify"), help="folder for identified.toml, JSON, CSV, figures"),
             json_path: Optional[Path] = typer.Option(None, "--json", help="also write the summary JSON here")):
    """Base parameters and friction from measured data, a physically consistent set, identified.toml.

    Exit code 0 when every base parameter is identified, the consistent set is found and (with --validate)
    the identified model predicts better by the documented criterion; 1 otherwise (files written); 2 on bad input.
    """
    from .identification import IdentifySettings, identify as run_identify, read_measurements, validate as run_val
    from .identification.problem_file import identified_problem_text
    from .problem import load_problem
    from .report.identification import write_identification
    names = {n: f"--{n.replace('_', '-')}" for n in ("cutoff", "min_speed", "singularity_margin", "max_condition",
                                                      "max_torque_uncertainty")}
    with _options_named(names):      # also the data-dependent rules (cutoff below Nyquist, equations kept)
        settings = IdentifySettings(cutoff=cutoff, min_speed=min_speed, singularity_margin=singularity_margin,
                                    max_condition=max_condition, max_torque_uncertainty=max_torque_uncertainty)
        prob = load_problem(problem)
        measured = [read_measurements(p) for p in data]
        checked = read_measurements(validate, where=f"--validate {validate}") if validate is not None else None
        prob.model.compile()
        result = run_identify(prob.model, measured, settings)
    text, identified, validation = None, None, None
    if result.pi_consistent is not None:
        from .parametric import INERTIAL
        p = prob.model.parameters.copy()
        p[INERTIAL] = result.pi_consistent
        identified = prob.model.with_parameters(p)
        text = identified_problem_text(prob, result.pi_consistent, note=f"Data: {', '.join(map(str, data))}.")
        if checked is not None:
            validation = run_val(prob.model, identified, checked, settings)
    write_identification(result, text, out, validation=validation, identified_model=identified,
                         nominal_model=prob.model)
    typer.echo(result.message)
    if validation is not None:
        _echo_table("torque prediction on the validation file (N*m)",
                    ["joint", "RMS nominal", "RMS identified", "max nominal", "max identified"],
                    [[j + 1, float(validation.rms_nominal[j]), float(validation.rms_identified[j]),
                      float(validation.max_nominal[j]), float(validation.max_identified[j])] for j in range(3)])
        typer.echo(validation.message)
    summary = result.summary()
    if validation is not None:
        summary["validation"] = validation.summary()
    if json_path:
        from .report import write_json
        write_json(json_path, summary)
    typer.echo(f"wrote {out}")
    if not result.success or (validation is not None and not validation.better):
        raise typer.Exit(1)


def _usage_error_class() -> type:
    """click's UsageError, wherever this typer keeps click (typer >= 0.2x vendors it)."""
    return next(c for c in typer.BadParameter.__mro__ if c.__name__ == "UsageError")


def main(argv: Optional[list[str]] = None) -> int:
    """Console-script entry point of ``shoulder-ctrl``.

    Usage errors (unknown option, missing argument, a value of the wrong type) are one line on
    stderr naming the option, with exit code 2, like every other input error.
    """
    usage_error, interrupted = _usage_error_class(), False
    try:
        interrupts.install(watchdog=True)   # SIGINT, SIGTERM unwind (files removed), then one line below
        code = app(args=argv, prog_name="shoulder-ctrl", standalone_mode=False)
    except usage_error as exc:
        if type(exc).__name__ == "NoArgsIsHelpError":       # bare command: its help, as --help would
            typer.echo(exc.format_message())
            return 0
        ctx = getattr(exc, "ctx", None)
        where = f"shoulder-ctrl {ctx.info_name}" if ctx is not None and ctx.parent is not None else "shoulder-ctrl"
        from .errors import printable
        message = printable(" ".join(exc.format_message().split()), 300)
        typer.echo(f"error: {message} (see '{where} --help')", err=True)
        return 2
    except (typer.Abort, KeyboardInterrupt):
        interrupted = True              # (typer itself turns an interrupt into exit code 130, silently)
    except Exception as exc:            # typer.Exit is a RuntimeError in typer 0.29, a click Exit before
        if isinstance(exc, typer.Exit) or type(exc).__name__ == "Exit":
            code = int(getattr(exc, "exit_code", 0) or 0)
        elif interrupts.requested() is None:
            raise
        else:                           # a consequence of the interrupt (e.g. a killed child's pipe)
            interrupted = True
    finally:                            # the watchdog (for a stuck native call) stops before the line below
        interrupts.uninstall()
    if interrupted or interrupts.requested() is not None:     # SIGINT 130, SIGTERM 143: one line
        typer.echo(f"error: {interrupts.Interrupted(interrupts.exit_code() - 128)}", err=True)
        return interrupts.exit_code()
    return code if isinstance(code, int) else 0


if __name__ == "__main__":
    from .console import entry
    entry(main)
