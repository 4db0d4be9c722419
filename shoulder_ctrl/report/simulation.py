"""Rendering of the simulation stage: a run's CSV, JSON summary and figures; the stage's page.

* :func:`write_outputs` writes one :class:`~shoulder_ctrl.simulation.SimulationResult`
  (``{stem}.csv`` from :func:`~shoulder_ctrl.simulation.time_series`, ``{stem}.json`` from its
  ``summary()``, the PNG figures of :func:`figures`);
* :func:`stage_report` writes every run of a :class:`~shoulder_ctrl.simulation.StageSimulations`
  and returns the main job's :class:`~shoulder_ctrl.report.StageReport` (Markdown table, figures).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..config import safe_stem
from ..simulation.angles import AXES
from ..simulation.metrics import time_series
from ..simulation.result import SimulationResult
from ..simulation.stage import StageSimulations
from .figures import new_figure, save_figure
from .index import StageReport
from .markdown import markdown_table
from .writers import write_csv, write_json


def figures(result: SimulationResult, out_dir: Path, stem: str = "simulation") -> list[Path]:
    """PNG figures: reference vs actual, tracking errors, torques against the limits."""
    r, out_dir = result, Path(out_dir)
    files = []
    fig, ax = new_figure(3, 1, sharex=True)
    for j, a in enumerate(AXES):
        ax[j, 0].plot(r.t, r.psi_ref[:, j], "k--", lw=1, label="reference")
        ax[j, 0].plot(r.t, r.psi[:, j], lw=1, label="actual")
        ax[j, 0].set(ylabel=f"{a} (rad)")
        ax[j, 0].grid(alpha=0.3)
    ax[0, 0].legend(fontsize=8)
    ax[0, 0].set(title=f"{r.name}: reference vs actual ({r.controller['kind']})")
    ax[2, 0].set(xlabel="t (s)")
    files.append(save_figure(fig, out_dir / f"{stem}_tracking.png"))
    fig, ax = new_figure(2, 1, sharex=True)
    ax[0, 0].semilogy(r.t, np.maximum(r.error_deg, 1e-12))
    ax[0, 0].set(ylabel="orientation error (deg)", title=f"{r.name}: geodesic tracking error")
    for j in range(3):
        ax[1, 0].plot(r.t, np.degrees(r.joint_error[:, j]), lw=1, label=f"joint {j + 1}")
    ax[1, 0].set(xlabel="t (s)", ylabel="theta_ref - theta (deg)")
    ax[1, 0].legend(fontsize=8)
    for a in ax[:, 0]:
        a.grid(alpha=0.3)
    files.append(save_figure(fig, out_dir / f"{stem}_error.png"))
    fig, ax = new_figure(3, 1, sharex=True)
    for j in range(3):
        ax[j, 0].plot(r.t, r.tau_cmd[:, j], lw=0.8, alpha=0.6, label="command")
        ax[j, 0].plot(r.t, r.tau[:, j], lw=1, label="delivered")
        for s in (-1, 1):
            ax[j, 0].axhline(s * r.tau_max[j], color="r", ls=":", lw=1)
        ax[j, 0].set(ylabel=f"tau{j + 1} (N*m)")
        ax[j, 0].grid(alpha=0.3)
    ax[0, 0].legend(fontsize=8)
    ax[0, 0].set(title=f"{r.name}: joint torques against the limits (dotted)")
    ax[2, 0].set(xlabel="t (s)")
    files.append(save_figure(fig, out_dir / f"{stem}_torque.png"))
    return files


def write_outputs(result: SimulationResult, out_dir: str | Path, stem: str | None = None, *,
                  json_path: str | Path | None = None, with_figures: bool = True) -> list[Path]:
    """Write ``{stem}.csv``, ``{stem}.json`` (the summary) and the figures into ``out_dir``.

    Returns the written paths. ``json_path`` writes the summary there as well.
    """
    out_dir = Path(out_dir)
    stem = safe_stem(stem or result.name)     # a name from a file never becomes a path
    files = [write_csv(out_dir / f"{stem}.csv", time_series(result))]
    summary = result.summary()
    files.append(write_json(out_dir / f"{stem}.json", summary))
    if json_path is not None:
        files.append(write_json(Path(json_path), summary))
    if with_figures and len(result.t):
        files += figures(result, out_dir, stem)
    return files


def stage_report(runs: StageSimulations, out_dir: str | Path) -> StageReport:
    """Write ``sim_<kind>.csv``, ``.json`` and figures of every run into ``out_dir``; the stage's page.

    Returns
    -------
    StageReport
        ``"simulate"``, summary :meth:`StageSimulations.summary`; ``success`` when every run
        succeeded (or the stage was skipped).
    """
    if runs.skipped:
        return StageReport("simulate", "Closed-loop simulation", runs.summary(),
                           "Skipped: the problem has no motion and no stage planned a trajectory.", True)
    out_dir = Path(out_dir)
    summary = runs.summary()
    files, rows = [], []
    for kind, result in zip(runs.kinds, runs.results):
        files += write_outputs(result, out_dir, f"sim_{kind}")
        s = summary["runs"][kind]
        rows.append([kind, s["gains"], s["rms_error_deg"], s["max_error_deg"],
                     ", ".join(f"{v:.3g}" for v in s["peak_torque"]),
                     ", ".join(f"{v:.3g}" for v in s["saturated_fraction"]),
                     "ok" if result.success else f"FAILED: {result.message}"])
    extra_time, rate = runs.extra_time, runs.rate_hz
    md = [f"Tracking {runs.source} ({runs.reference_duration:.4g} s"
          + (f", then {extra_time:g} s at rest" if extra_time else "") + f") at {rate:g} Hz with exact state, "
          "the model as plant, torques saturated at the motor limits, RK4 plant integration.", "",
          markdown_table(["controller", "gains", "rms error (deg)", "max error (deg)", "peak torque (N*m)",
                          "saturated fraction", "status"], rows), ""]
    for kind in runs.kinds:
        md += [f"![{kind} error](sim_{kind}_error.png)", "", f"![{kind} torque](sim_{kind}_torque.png)", ""]
    return StageReport("simulate", "Closed-loop simulation", summary, "\n".join(md), runs.success, tuple(files))
