"""The main job, ``shoulder-ctrl run``: every stage on one problem, one report folder.

Each stage is a function ``stage(problem, out_dir, context) -> StageReport`` registered in
:data:`STAGES`: it calls the computation (a package of its own), leaves its result in
``context`` for later stages, and hands the result to its renderer in :mod:`shoulder_ctrl.report`,
which writes the stage's files into ``out_dir`` and returns the :class:`StageReport`. A stage that
does not apply to the problem returns a ``skipped`` report with the reason. Data flows one way:
problem -> model -> timing -> motors, and timing -> tuning -> simulation; all -> report.

:func:`run` checks ``out_dir`` before any work, builds the report in a hidden folder beside it and
replaces ``out_dir`` whole at the end (a failed or interrupted run leaves no mixture of old and new
files), and opens ``index.md`` with the :class:`~shoulder_ctrl.decision.Decision`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Callable

import time

from . import interrupts
from .report import StageReport, write_report
from .report.index import skipped_stage

if TYPE_CHECKING:       # run() imports it after starting the figure worker (its imports overlap ours)
    from .problem import Problem


def _analysis(problem: Problem, out_dir: Path, context: dict) -> StageReport:
    """The paper's analysis of the problem's ``[motion]`` (skipped without one)."""
    from .analysis import analyze, paper_grid_analysis
    from .report.analysis import analysis_section
    if problem.motion is None:
        return skipped_stage("analysis", "Dynamic analysis of the motion (paper Figs 4-6)",
                             "the problem has no [motion] table to analyse")
    return analysis_section(analyze(problem), out_dir, paper_grid_analysis(problem))


def _plan(problem: Problem, out_dir: Path, context: dict) -> StageReport:
    """Time the problem's ``[path]``; put the trajectory in ``context["trajectory"]`` (and the
    :class:`~shoulder_ctrl.timing.TimingResult` in ``context["timing"]``) when it succeeds."""
    from .errors import InfeasibleError
    from .report.timing import TITLE, infeasible_report, plan_report
    from .timing import model_for, plan
    if "path" not in problem.raw:
        return skipped_stage("plan", TITLE, "the problem has no [path] table to time")
    problem = context.get("selected_problem", problem)     # the drive the selection recommends
    try:
        done = context.get("selected_artifacts") or {}     # the closed loop's own plan of that drive
        result = done["timing"] if done.get("problem") is problem and done.get("timing") is not None else plan(problem)
    except InfeasibleError as exc:
        return infeasible_report(exc)
    if result.success:
        context["trajectory"] = result.trajectory
        context["timing"] = result
        if result.method == "smooth":        # the torque-only optimum, for the before/after comparison
            try:
                before = plan(problem, "topp")
            except InfeasibleError:
                before = None
            if before is not None and before.success:
                context["timing_before"] = before
    from .decision import plan_verdicts
    return plan_report(result, model_for(problem), out_dir, actuators=problem.actuators,
                       verdicts=plan_verdicts(problem, result))


def _simulate(problem: Problem, out_dir: Path, context: dict, *, extra_time: float = 0.5) -> StageReport:
    """Track ``context["trajectory"]`` (held ``extra_time`` s more) or else the problem's motion
    with each stage controller and the gains in ``context["gains"]``; ``sim_<kind>.*`` files."""
    from .report.simulation import stage_report
    from .simulation import simulate_controllers
    from .simulation.stage import realistic_sensors
    problem = context.get("selected_problem", problem)     # the drive the selection recommends
    sensors = (realistic_sensors(context.get("tuning"), problem.sensing) if context.get("realistic_sensing", True)
               else None)
    runs = simulate_controllers(problem, context.get("trajectory"), context.get("gains"), extra_time=extra_time,
                                sensors=sensors)
    if runs.skipped:
        return skipped_stage("simulate", "Closed-loop simulation", runs.skipped)
    context["simulation"] = runs
    if context.get("timing_before") is not None:   # before: the torque-only plan, PD + feedforward only
        context["simulation_before"] = simulate_controllers(
            problem, context["timing_before"].trajectory, context.get("gains"), extra_time=extra_time,
            sensors=sensors, kinds=("pd_feedforward",))
    from .decision import tracking_verdicts
    return stage_report(runs, out_dir, verdicts=tracking_verdicts(problem, runs), actuators=problem.actuators)


def _tune(problem: Problem, out_dir: Path, context: dict) -> StageReport:
    """Design and verify the gains (verified on ``context["trajectory"]`` when present); puts the gains in
    ``context["gains"]`` (``{"pd_feedforward": {"kp", "kd"}, "computed_torque": {...}, "rate_hz"}``) and the
    :class:`~shoulder_ctrl.tuning.TuningResult` in ``context["tuning"]``. Runs before ``_simulate``."""
    from .report.tuning import figures, tuning_report
    from .tuning import DesignTarget, tune_and_verify
    problem = context.get("selected_problem", problem)     # the drive the selection recommends
    sensing = problem.sensing            # the gains are designed for the loop the problem's drive runs
    target = DesignTarget(delay_ticks=sensing.delay_ticks, velocity_filter_hz=sensing.velocity_cutoff)
    drawn: list | None = []              # the design's figures go to the figure worker before the verification
    done = context.get("selected_artifacts") or {}     # the closed loop's own tuning of that drive
    if done.get("problem") is problem and done.get("tuning") is not None and done.get("timing") is context.get("timing"):
        result = done["tuning"]
        drawn = None                                       # every figure drawn by the report, the largest first
    else:
        result = tune_and_verify(problem, target, trajectory=context.get("trajectory"),
                                 on_designed=lambda designed: drawn.extend(figures(designed, out_dir)))
    context["gains"] = result.gains()
    context["tuning"] = result
    return tuning_report(result, out_dir, design_figures=drawn)


def _select_motors(problem: Problem, out_dir: Path, context: dict) -> StageReport:
    """Size motors and gearheads on the ``[selection]`` cycles, on ``context["trajectory"]`` as
    "plan:METHOD" (the plan stage's method) when present; put the SelectionResult in ``context["motors"]``; ``motors/`` files."""
    from .errors import InfeasibleError, InputError, ProblemFileError, SolverError
    from .motors import stage_study, study_settings
    from .report.motors import selection_failure, selection_report
    try:
        settings = study_settings(problem)
    except (InputError, ProblemFileError) as exc:
        return selection_failure(exc)
    if not problem.drives_given and context.get("scheduler") is None:
        from . import preload                            # the closed loop's imports beside the sizing
        preload.start()
    try:
        timing = context.get("timing")
        result = stage_study(problem, settings, context.get("trajectory"),
                             method=timing.method if timing is not None else None)
    except (InfeasibleError, SolverError, InputError) as exc:
        return selection_failure(exc)
    context["motors"] = result
    if not problem.drives_given and result.success:       # the top configurations through the closed loop
        from .selection_loop import closed_loop_selection, loop_settings, problem_with_drives, with_closed_loop
        loop_set = loop_settings(problem, settings.sizing.objective)
        if loop_set.candidates:
            loop = closed_loop_selection(problem, result, loop_set, scheduler=context.get("scheduler"),
                                         dt=settings.dt, dwell=settings.dwell)
            result = context["motors"] = with_closed_loop(result, loop)
            if loop.pick is not None:
                done = loop.pick.artifacts or {}
                context["selected_problem"] = done.get("problem") or problem_with_drives(problem, loop.pick.drives)
                context["selected_artifacts"] = done
    return selection_report(result, out_dir)


def _deploy(problem: Problem, out_dir: Path, context: dict) -> StageReport:
    """The deploy bundle ``deploy/`` (:func:`shoulder_ctrl.export.deploy.deploy_bundle`): the planned
    trajectory, the designed controllers in C with the closed-loop check (built and run unless
    ``context["deploy_build"]`` is False), a scenario per controller. Skipped without a plan tracked."""
    from .export.deploy import deploy_bundle
    from .report.deploy import TITLE, deploy_report
    if context.get("trajectory") is None or context.get("simulation") is None:
        return skipped_stage("deploy", TITLE, "no planned trajectory tracked in closed loop")
    problem = context.get("selected_problem", problem)     # the drive the simulate stage ran
    result = deploy_bundle(problem, context, out_dir / "deploy", build=context.get("deploy_build", True))
    return deploy_report(result, problem.model, out_dir)


#: (name, stage function) in the order they run
STAGES: list[tuple[str, Callable[[Problem, Path, dict], StageReport]]] = [
    ("analysis", _analysis),
    # the drive first (sized on the problem's own plan, then the top configurations in closed loop): plan,
    # tune and simulate then describe the drive it recommends (context["selected_problem"])
    ("select-motors", _select_motors),
    ("plan", _plan),
    ("tune", _tune),
    ("simulate", _simulate),
    ("deploy", _deploy),
]


@dataclass(frozen=True)
class RunResult:
    """What the main job produced.

    Attributes
    ----------
    index : Path
        The summary page (``index.md``).
    stages : tuple of StageReport
    decision : Decision
        The decision block (its ``status`` is the run's verdict).
    """

    index: Path
    stages: tuple
    decision: object

    @property
    def success(self) -> bool:
        """No stage and no decision criterion failed (warnings allowed)."""
        return self.decision.status != "fail" and all(s.status != "fail" for s in self.stages)


def run(problem_path: str | Path, out_dir: str | Path, *, progress: Callable[..., None] | None = None,
        compile: bool = True, realistic_sensing: bool = True, figures: bool = True,
        deploy_build: bool = True, scheduler=None) -> RunResult:
    """Run every stage on a problem file and write the report folder.

    Parameters
    ----------
    problem_path : str or Path
        The problem file.
    out_dir : str or Path
        The report folder: checked before any work, replaced whole at the end.
    progress : callable, optional
        Called as ``progress(index, total, name, elapsed_s, status)``: once before each stage
        (``elapsed_s`` and ``status`` None) and once after it.
    compile : bool
        Compile the model's functions first.
    realistic_sensing : bool
        Simulate with encoders, the designed delay and differenced velocity (default); False: exact state.
    figures : bool
        Write the PNG figures (False for studies: the page then links no figure).
    scheduler : str or distributed.Client, optional
        Dask scheduler for the selection's closed loop (default: local).
    deploy_build : bool
        Build the deploy bundle's C folders and run their closed-loop checks (False: write them only).

    Returns
    -------
    RunResult
    """
    from .report.figures import background_figures, figures_enabled
    with figures_enabled(figures):
        # the figure worker starts here (a fresh interpreter importing matplotlib and the renderers, 1-1.5 s
        # of CPU) and imports on the other core while this process imports and loads; an error stops it
        with background_figures():
            from .problem import load_problem
            from .report.writers import check_output_folder
            problem = load_problem(problem_path)
            final = check_output_folder(Path(out_dir), "--out", must_be_report=True)
            if isinstance(scheduler, str):  # a bad address refused before the stages' minutes (its handshake, one line)
                from .motors.runner import _Runner
                _Runner(scheduler).close()
            if compile:
                problem.model.compile()
        return _run_stages(problem, final, scheduler=scheduler, realistic_sensing=realistic_sensing,
                           deploy_build=deploy_build, progress=progress)


def _run_stages(problem: Problem, final: Path, *, scheduler, realistic_sensing: bool, deploy_build: bool,
                progress) -> RunResult:
    """:func:`run`'s stages into a staged copy of ``final``, the decision and the page (figures as set)."""
    from .decision import decide
    from .report.figures import background_figures
    from .report.writers import StagedFolder
    context: dict = {"scheduler": scheduler, "realistic_sensing": realistic_sensing, "deploy_build": deploy_build}
    reports = []
    with StagedFolder(final) as tmp:
        # each stage's figures are drawn by a worker process while the next stage computes; the
        # block waits for all of them (the page lists the files on disk)
        with background_figures():
            for k, (name, stage) in enumerate(STAGES):
                if progress:
                    progress(k + 1, len(STAGES), name, None, None)
                t0 = time.perf_counter()
                interrupts.check()          # a signal a native step or a library took in without raising
                interrupts.point(f"stage:{name}")
                rep = stage(problem, tmp, context)
                reports.append(rep)
                if progress:
                    progress(k + 1, len(STAGES), name, time.perf_counter() - t0, rep.status)
            decision = decide(problem, context, reports)
        preamble = (f"Problem: `{problem.path}` ({problem.description or problem.name}). "
                    "All units SI, angles in rad. Machine-readable figures: [summary.json](summary.json) "
                    "(layout: docs/outputs.md).")
        write_report(tmp, f"shoulder_ctrl report: {problem.name}", reports, preamble, decision.to_dict(),
                     {"problem": {"name": problem.name, "path": str(problem.path)}})
    return RunResult(final / "index.md", tuple(reports), decision)
