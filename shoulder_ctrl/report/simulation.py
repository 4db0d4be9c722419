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
from .figures import decimate, decimate_columns, figures_on, new_figure, render_figure, wait_figures
from .index import StageReport
from .markdown import markdown_table
from .writers import write_csv, write_json


def figure_data(result: SimulationResult) -> dict:
    """The pure data of :func:`figures` (series decimated to what a figure shows, see
    :func:`~shoulder_ctrl.report.figures.decimate`): times (s), angles (rad), errors (deg), torques (N*m)."""
    r = result
    t = np.asarray(r.t, float)
    d = {"name": r.name, "kind": r.controller["kind"], "tau_max": np.asarray(r.tau_max, float),
         "track": [decimate(t, r.psi_ref[:, j], r.psi[:, j]) for j in range(3)],
         "error": decimate(t, np.maximum(r.error_deg, 1e-12)),
         "joint_error": decimate_columns(t, np.degrees(r.joint_error)),
         "torque": [decimate(t, r.tau_cmd[:, j], r.tau[:, j]) for j in range(3)],
         "clip": np.abs(np.asarray(r.tau_cmd) - np.asarray(r.tau)).max(axis=0) if len(t) else np.zeros(3)}
    return d


def draw_tracking(d: dict):
    """Figure: reference and simulated Euler angles (rad) against time (s), one row per angle."""
    fig, ax = new_figure(3, 1, sharex=True)
    for j, a in enumerate(AXES):
        t, ref, act = d["track"][j]
        ax[j, 0].plot(t, ref, "k--", lw=1, label="reference")
        ax[j, 0].plot(t, act, lw=1, label="simulated")
        ax[j, 0].set(ylabel=f"angle {a} (rad)")
        ax[j, 0].grid(alpha=0.3)
    ax[0, 0].legend(fontsize=8, loc="upper right")
    ax[0, 0].set_title(f"{d['name']} ({d['kind']}): platform Euler angles, reference and simulated", fontsize=10)
    ax[2, 0].set(xlabel="time t (s)")
    return fig


def draw_error(d: dict):
    """Figure: geodesic orientation error (deg, log scale) and joint-angle errors (deg) against time (s)."""
    from matplotlib.ticker import LogLocator
    fig, ax = new_figure(2, 1, sharex=True)
    t, e = d["error"]
    ax[0, 0].semilogy(t, e, lw=1)
    ax[0, 0].yaxis.set_minor_locator(LogLocator(subs=(2.0, 5.0)))     # half the ticks of 2..9 to draw
    ax[0, 0].set(ylabel="orientation error (deg)")
    ax[0, 0].set_title(f"{d['name']} ({d['kind']}): tracking error, orientation (geodesic) and per joint",
                       fontsize=10)
    for j, (tj, ej) in enumerate(d["joint_error"]):
        ax[1, 0].plot(tj, ej, lw=1, label=f"joint {j + 1}")
    ax[1, 0].set(xlabel="time t (s)", ylabel="theta_ref - theta (deg)")
    ax[1, 0].legend(fontsize=8, loc="upper right")
    for a in ax[:, 0]:
        a.grid(alpha=0.3)
    return fig


def draw_torque(d: dict):
    """Figure: commanded (dashed) and delivered (solid, after saturation) joint torques (N*m) against
    time (s), the limits dotted; one row per joint."""
    fig, ax = new_figure(3, 1, sharex=True)
    for j in range(3):
        t, cmd, tau = d["torque"][j]
        a = ax[j, 0]
        a.plot(t, tau, color="tab:blue", lw=2.2, alpha=0.45, label="delivered tau")
        a.plot(t, cmd, color="k", ls="--", lw=0.8, label="commanded tau_cmd")
        for s in (-1, 1):
            a.axhline(s * d["tau_max"][j], color="r", ls=":", lw=1,
                      label=f"limit +-{d['tau_max'][j]:.3g} N*m" if s > 0 else None)
        a.set(ylabel=f"joint {j + 1} torque (N*m)")
        a.text(0.01, 0.04, f"max |tau_cmd - tau| = {d['clip'][j]:.3g} N*m", transform=a.transAxes, fontsize=7)
        a.grid(alpha=0.3)
        a.legend(fontsize=7, loc="upper right", ncol=3)
    ax[0, 0].set_title(f"{d['name']} ({d['kind']}): commanded and delivered joint torques against the limits",
                       fontsize=10)
    ax[2, 0].set(xlabel="time t (s)")
    return fig


#: (file suffix, drawing function) of :func:`figures`
FIGURES = (("tracking", draw_tracking), ("error", draw_error), ("torque", draw_torque))


def figures(result: SimulationResult, out_dir: Path, stem: str = "simulation") -> list[Path]:
    """PNG figures ``{stem}_tracking``, ``{stem}_error``, ``{stem}_torque``: reference against simulated
    angles, tracking errors, commanded and delivered torques against the limits. Returns the paths
    (on disk once :func:`~shoulder_ctrl.report.figures.wait_figures` returns)."""
    out_dir = Path(out_dir)
    if not figures_on():
        return [out_dir / f"{stem}_{suffix}.png" for suffix, _ in FIGURES]
    d = figure_data(result)
    return [render_figure(draw, d, out_dir / f"{stem}_{suffix}.png") for suffix, draw in FIGURES]


def write_outputs(result: SimulationResult, out_dir: str | Path, stem: str | None = None, *,
                  json_path: str | Path | None = None, with_figures: bool = True,
                  wait: bool = True) -> list[Path]:
    """Write ``{stem}.csv``, ``{stem}.json`` (the summary) and the figures into ``out_dir``.

    Returns the written paths. ``json_path`` writes the summary there as well. ``wait=False``
    returns before the figures are drawn (join with :func:`~shoulder_ctrl.report.figures.wait_figures`).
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
        if wait:
            wait_figures()
    return files


def stage_report(runs: StageSimulations, out_dir: str | Path, verdicts=()) -> StageReport:
    """Write ``sim_<kind>.csv``, ``.json`` and figures of every run into ``out_dir``; the stage's page.

    ``verdicts`` are the stage's criteria (:func:`shoulder_ctrl.decision.tracking_verdicts`).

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
        files += write_outputs(result, out_dir, f"sim_{kind}", wait=False)
        s = summary["runs"][kind]
        rows.append([kind, s["gains"], s["rms_error_deg"], s["max_error_deg"],
                     ", ".join(f"{v:.3g}" for v in s["peak_torque"]),
                     ", ".join(f"{v:.3g}" for v in s["saturated_fraction"]),
                     "ok" if result.success else f"FAILED: {result.message}"])
    extra_time, rate = runs.extra_time, runs.rate_hz
    md = [f"Tracking {runs.source} ({runs.reference_duration:.4g} s"
          + (f", then {extra_time:g} s at rest" if extra_time else "") + f") at {rate:g} Hz with {runs.sensing}, "
          "the model as plant, torques saturated at the motor limits, RK4 plant integration.", "",
          markdown_table(["controller", "gains", "rms error (deg)", "max error (deg)", "peak torque (N*m)",
                          "saturated fraction", "status"], rows), ""]
    for kind in runs.kinds:
        md += [f"![{kind} tracking](sim_{kind}_tracking.png)", "", f"![{kind} error](sim_{kind}_error.png)", "",
               f"![{kind} torque](sim_{kind}_torque.png)", ""]
    wait_figures()
    return StageReport("simulate", "Closed-loop simulation", summary, "\n".join(md), runs.success, tuple(files),
                       verdicts=tuple(verdicts))
