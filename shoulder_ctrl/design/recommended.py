"""The main job on the design study's recommended design (issue 23 item 4): :func:`shoulder_ctrl.pipeline.run`
on the problem file the study wrote for design 1, into a report folder of its own, and the verdict of that
run in plain values for ``design.json`` and the study's page. The pipeline handles interrupts (Ctrl-C stops
it at its next check point and leaves its report folder as it was).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class MainJobSummary:
    """The verdict of the main job on a design's problem file.

    Attributes
    ----------
    problem_file : str
        The problem file run (as the study wrote it).
    report : str
        The report folder's ``index.md``.
    status : str
        The decision's status (``pass``, ``warn`` or ``fail``).
    success : bool
        No stage and no decision criterion failed (warnings allowed).
    stages : tuple of (str, str, str)
        Each stage's name, status and the criteria (or reason) that decided a status other than pass.
    failing : tuple of str
        The decision's failing and warning criteria, one line each (``fail  tune: phase_margin_deg = ...``).
    wall_s : float
        Wall time of the run, s.
    """

    problem_file: str
    report: str
    status: str
    success: bool
    stages: tuple
    failing: tuple
    wall_s: float

    def summary(self) -> dict:
        """Plain JSON values."""
        return {"problem_file": self.problem_file, "report": self.report, "status": self.status,
                "success": self.success, "wall_s": self.wall_s,
                "stages": [{"name": n, "status": s, "deciding": d} for n, s, d in self.stages],
                "failing": list(self.failing)}

    def line(self) -> str:
        """One line for a terminal or a page: the verdict and what decided it."""
        bad = [f"{n}: {s}" + (f" ({d})" if d else "") for n, s, d in self.stages if s != "pass"]
        return f"main job on {Path(self.problem_file).name}: {self.status}" + (f" - {'; '.join(bad)}" if bad else "")


def run_main_job(problem_file, out_dir, *, progress=None, figures: bool = True, deploy_build: bool = True,
                 scheduler=None) -> MainJobSummary:
    """Run the main job (every stage, :func:`shoulder_ctrl.pipeline.run`) on ``problem_file`` into ``out_dir``.

    Parameters
    ----------
    problem_file : str or Path
        A problem file the study wrote (``designs/<name>_design1.toml``).
    out_dir : str or Path
        The main job's report folder (replaced whole at its end; an interrupt leaves it as it was).
    progress : callable, optional
        The pipeline's ``progress(index, total, name, elapsed_s, status)``.
    figures, deploy_build, scheduler
        As :func:`shoulder_ctrl.pipeline.run`.

    Returns
    -------
    MainJobSummary
    """
    import time
    from ..pipeline import run
    t0 = time.perf_counter()
    result = run(problem_file, out_dir, progress=progress, figures=figures, deploy_build=deploy_build,
                 scheduler=scheduler)
    stages = tuple((s.name, s.status, s.deciding() if s.status != "pass" else "") for s in result.stages)
    failing = tuple(v.line() for v in result.decision.verdicts if v.status in ("fail", "warn"))
    return MainJobSummary(str(problem_file), str(result.index), result.decision.status, result.success, stages,
                          failing, time.perf_counter() - t0)

