"""The main job, ``shoulder-ctrl run``: every stage on one problem, one report folder.

Each stage is a function ``stage(problem, out_dir, context) -> StageReport`` that reads what
earlier stages left in ``context`` (a dict: e.g. the planned trajectory) and writes its own
files into ``out_dir``. Later issues append their stages to :data:`STAGES`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable

from .problem import Problem, load_problem
from .report import StageReport, write_report


def _analysis(problem: Problem, out_dir: Path, context: dict) -> StageReport:
    from .analysis import analyze, paper_grid_analysis
    from .report.analysis import analysis_section
    return analysis_section(analyze(problem), out_dir, paper_grid_analysis(problem))


def _plan(problem: Problem, out_dir: Path, context: dict) -> StageReport:
    """Time the problem's ``[path]``; put the trajectory in ``context["trajectory"]`` (and the
    :class:`~shoulder_ctrl.timing.TimingResult` in ``context["timing"]``) when it succeeds."""
    from .errors import InfeasibleError
    from .report.timing import infeasible_report, no_path_report, plan_report
    from .timing import model_for, plan
    if "path" not in problem.raw:
        return no_path_report()
    try:
        result = plan(problem)
    except InfeasibleError as exc:
        return infeasible_report(exc)
    if result.success:
        context["trajectory"] = result.trajectory
        context["timing"] = result
    return plan_report(result, model_for(problem), out_dir)


def _simulate(problem: Problem, out_dir: Path, context: dict, *, extra_time: float = 0.5) -> StageReport:
    """Track ``context["trajectory"]`` (held ``extra_time`` s more) or else the problem's motion
    with each stage controller and the gains in ``context["gains"]``; ``sim_<kind>.*`` files."""
    from .report.simulation import stage_report
    from .simulation import simulate_controllers
    runs = simulate_controllers(problem, context.get("trajectory"), context.get("gains"), extra_time=extra_time)
    return stage_report(runs, out_dir)


def _tune(problem: Problem, out_dir: Path, context: dict) -> StageReport:
    """Design and verify the gains (verified on ``context["trajectory"]`` when present); puts the gains in
    ``context["gains"]`` (``{"pd_feedforward": {"kp", "kd"}, "computed_torque": {...}, "rate_hz"}``) and the
    :class:`~shoulder_ctrl.tuning.TuningResult` in ``context["tuning"]``. Runs before ``_simulate``."""
    from .report.tuning import tuning_report
    from .tuning import tune_and_verify
    result = tune_and_verify(problem, trajectory=context.get("trajectory"))
    context["gains"] = result.gains()
    context["tuning"] = result
    return tuning_report(result, out_dir)


def _select_motors(problem: Problem, out_dir: Path, context: dict) -> StageReport:
    """Size motors and gearheads on the ``[selection]`` cycles, on ``context["trajectory"]`` as
    "plan:topp" when present; put the SelectionResult in ``context["motors"]``; ``motors/`` files."""
    from .errors import InfeasibleError, InputError, ProblemFileError, SolverError
    from .motors import stage_study, study_settings
    from .report.motors import selection_failure, selection_report
    try:
        settings = study_settings(problem)
    except (InputError, ProblemFileError) as exc:
        return selection_failure(exc)
    try:
        result = stage_study(problem, settings, context.get("trajectory"))
    except (InfeasibleError, SolverError, InputError) as exc:
        return selection_failure(exc)
    context["motors"] = result
    return selection_report(result, out_dir)


#: (name, stage function) in the order they run
STAGES: list[tuple[str, Callable[[Problem, Path, dict], StageReport]]] = [
    ("analysis", _analysis),
    ("plan", _plan),
    ("tune", _tune),
    ("simulate", _simulate),
    ("select-motors", _select_motors),
]


def run(problem_path: str | Path, out_dir: str | Path, *, progress: Callable[[str], None] | None = None,
        compile: bool = True) -> tuple[Path, list[StageReport]]:
    """Run every stage on a problem file and write the report folder.

    Returns
    -------
    index : Path
        The summary page (``index.md``).
    stages : list of StageReport
    """
    problem = load_problem(problem_path)
    if compile:
        problem.model.compile()
    out_dir = Path(out_dir)
    context: dict = {}
    reports = []
    for name, stage in STAGES:
        if progress:
            progress(name)
        reports.append(stage(problem, out_dir, context))
    preamble = (f"Problem: `{problem.path}` ({problem.description or problem.name}). "
                "All units SI, angles in rad. Machine-readable figures: [summary.json](summary.json).")
    index = write_report(out_dir, f"shoulder_ctrl report: {problem.name}", reports, preamble)
    return index, reports
