"""The deploy stage's section and the bundle's trajectory samples (``deploy/``).

:func:`deploy_report` writes the trajectory samples of a :class:`~shoulder_ctrl.export.deploy.DeployResult`
(``trajectory.csv`` and ``trajectory_joint_trajectory.json`` at the control rate,
:func:`~.timing.write_export`) into the bundle and returns the main job's :class:`StageReport`: the
files, and each controller's closed-loop check in C against the report's figures.
"""

from __future__ import annotations

from pathlib import Path

from .index import StageReport
from .markdown import markdown_table
from .timing import write_export

TITLE = "Deploy bundle: the trajectory, the controller in C, and the closed loop that proves it"


def _fig(v) -> str:
    return "-" if v is None else f"{v:.10g}"


def deploy_report(result, model, out_dir) -> StageReport:
    """Write the trajectory samples into ``result.folder`` and render the stage's section.

    Parameters
    ----------
    result : DeployResult
    model : ShoulderModel
        Evaluates the samples' joint quantities and feed-forward torque.
    out_dir : path
        The report folder (links are relative to it).
    """
    folder = Path(result.folder)
    files = list(result.files)
    if result.trajectory is not None:
        files += write_export(result.trajectory, model, folder, rate=result.rate_hz, prefix="trajectory")
    rel = folder.name
    rows = []
    for c in result.checks:
        m, e = c.measured or {}, c.expected
        rows.append([c.kind, f"[{c.folder}/]({rel}/{c.folder}/)", f"[{c.scenario}]({rel}/{c.scenario})",
                     f"{_fig(e['max_error_deg'])} / {_fig(m.get('max_error_deg'))}",
                     f"{_fig(e['rms_error_deg'])} / {_fig(m.get('rms_error_deg'))}",
                     f"{_fig(e['saturated_fraction'])} / {_fig(m.get('saturated_fraction'))}",
                     f"{c.status} (cached: the same sources built before)" if c.cached else c.status])
    body = [
        f"Everything in [{rel}/]({rel}/) (layout and units: docs/outputs.md, docs/export.md; "
        f"manifest [{rel}/deploy.json]({rel}/deploy.json)):",
        "",
        f"- the planned trajectory: [trajectory.csv]({rel}/trajectory.csv) (joint samples at "
        f"{result.rate_hz:g} Hz, units in the header), [trajectory_joint_trajectory.json]"
        f"({rel}/trajectory_joint_trajectory.json) (ROS 2 JointTrajectory layout) and the exact timing law "
        f"[timing_law.json]({rel}/timing_law.json) (piecewise-polynomial coefficients with the path: resample "
        "it anywhere);",
        "- per controller, its C library with the estimator, the plant model and a closed-loop check "
        "(`make -C <folder> check`), and a scenario file that reproduces the closed loop with "
        "`shoulder-ctrl simulate`.",
        "",
        "Closed-loop check in C against the report's figures (report / C; `match`: within 1e-6 deg):",
        "",
        markdown_table(["controller", "C library", "scenario", "max error (deg)", "rms error (deg)",
                        "saturated fraction", "check"], rows),
        "",
        result.message + ".",
    ]
    why = [f"- {c.kind}: {c.output.splitlines()[-1] if c.output else c.status}" for c in result.checks
           if c.status != "match"]
    if why:                              # a check not built or failed says why, in the report itself
        body += ["", "Checks that did not match, and why:", "", *why]
    if result.scenario_note:
        body += ["", f"Scenario files: {result.scenario_note}."]
    return StageReport("deploy", TITLE, result.summary(), "\n".join(body), result.success, tuple(files))
