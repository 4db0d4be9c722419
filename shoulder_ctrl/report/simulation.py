"""Rendering of the simulation stage: a run's CSV, JSON summary and figures; the stage's page.

* :func:`write_outputs` writes one :class:`~shoulder_ctrl.simulation.SimulationResult`
  (``{stem}.csv`` from :func:`~shoulder_ctrl.simulation.time_series`, ``{stem}.json`` from its
  ``summary()``, the PNG figures of :func:`figures`);
* :func:`stage_report` writes every run of a :class:`~shoulder_ctrl.simulation.StageSimulations`
  and returns the main job's :class:`~shoulder_ctrl.report.StageReport` (Markdown table, figures).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..config import safe_stem
from ..simulation.angles import AXES
from ..simulation.metrics import time_series
from ..simulation.result import SimulationResult
from ..simulation.stage import StageSimulations
from .figures import (decimate, decimate_columns, figures_on, legend_outside, new_figure, render_figure,
                      wait_figures, wrap_text)
from .index import StageReport
from .markdown import markdown_table
from .writers import write_csv, write_json


def figure_data(result: SimulationResult, criterion: tuple[float, str] | None = None) -> dict:
    """The pure data of :func:`figures` (series decimated to what a figure shows, see
    :func:`~shoulder_ctrl.report.figures.decimate`): times (s), angles (rad), errors (deg), torques (N*m).

    ``criterion``: ``(threshold deg, name)`` of the tracking criterion the run is judged by
    (drawn on the orientation-error axis), or None.
    """
    r = result
    t = np.asarray(r.t, float)
    kind = r.controller["kind"]
    d = {"name": r.name, "kind": kind, "tau_max": np.asarray(r.tau_max, float),
         "who": kind if r.name == f"sim_{kind}" else f"{r.name} ({kind})",
         "track": [decimate(t, r.psi_ref[:, j], r.psi[:, j]) for j in range(3)],
         "error": decimate(t, np.maximum(r.error_deg, 1e-12)),
         "joint_error": decimate_columns(t, np.degrees(r.joint_error)),
         "torque": [decimate(t, r.tau_cmd[:, j], r.tau[:, j]) for j in range(3)],
         "clip": np.abs(np.asarray(r.tau_cmd) - np.asarray(r.tau)).max(axis=0) if len(t) else np.zeros(3),
         "criterion": criterion}
    return d


#: figure width and the right margin that holds the legends (inches), shared by the three figures of a run
_WIDTH, _RIGHT = 9.2, 2.0


def _sim_figure(d: dict, nrows: int, what: str):
    """The run's figure of ``nrows`` rows sharing t, its title ``"<who>: <what>"`` wrapped to the axes."""
    title = wrap_text(f"{d['who']}: {what}", _WIDTH - 0.8 - _RIGHT, 10)
    lines = title.count("\n") + 1
    fig, ax = new_figure(nrows, 1, sharex=True, figsize=(_WIDTH, 2.6 * nrows + 0.6 + 0.18 * (lines - 1)),
                         right=_RIGHT, top=0.4 + 0.18 * (lines - 1))
    ax[0, 0].set_title(title, fontsize=10)
    return fig, ax


def draw_tracking(d: dict):
    """Figure: reference and simulated Euler angles (rad) against time (s), one row per angle."""
    fig, ax = _sim_figure(d, 3, "platform Euler angles, reference and simulated")
    for j, a in enumerate(AXES):
        t, ref, act = d["track"][j]
        ax[j, 0].plot(t, ref, "k--", lw=1, label="reference")
        ax[j, 0].plot(t, act, lw=1, label="simulated")
        ax[j, 0].set(ylabel=f"angle {a} (rad)")
        ax[j, 0].grid(alpha=0.3)
    legend_outside(ax[0, 0], fontsize=8)
    ax[2, 0].set(xlabel="time t (s)")
    return fig


def error_range(e, threshold: float | None = None) -> tuple[float, float]:
    """The log axis of an orientation error ``e`` (deg, shape (N,)): from below the bulk of the error
    (its 2 % quantile, at most three decades under the top) to twice the larger of its maximum and
    the criterion's ``threshold`` (deg), so the criterion and the 0.01-1 deg band are both readable."""
    e = np.asarray(e, float)
    e = e[np.isfinite(e) & (e > 0)]
    top = max(float(e.max()) if e.size else 1.0, threshold or 0.0) * 2.0
    low = max(float(np.quantile(e, 0.02)) if e.size else top * 1e-3, top * 1e-3)
    if threshold:
        low = min(low, threshold / 10)
    return 10.0 ** math.floor(math.log10(low)), top


def draw_error(d: dict):
    """Figure: geodesic orientation error (deg, log scale) with the tracking criterion, and
    joint-angle errors (deg) against time (s)."""
    from matplotlib.ticker import LogLocator
    fig, ax = _sim_figure(d, 2, "tracking error, orientation (geodesic) and per joint")
    t, e = d["error"]
    crit = d.get("criterion")
    ax[0, 0].semilogy(t, e, lw=1, label="orientation error")
    if crit is not None:
        thr, name = crit
        ax[0, 0].axhline(thr, color="r", ls="--", lw=1, label=f"criterion\n{name}\n<= {thr:g} deg")
    ax[0, 0].set_ylim(*error_range(e, crit[0] if crit is not None else None))
    ax[0, 0].yaxis.set_minor_locator(LogLocator(subs=(2.0, 5.0)))     # half the ticks of 2..9 to draw
    ax[0, 0].set(ylabel="orientation error (deg)")
    legend_outside(ax[0, 0], fontsize=7)
    for j, (tj, ej) in enumerate(d["joint_error"]):
        ax[1, 0].plot(tj, ej, lw=1, label=f"joint {j + 1}")
    ax[1, 0].set(xlabel="time t (s)", ylabel="theta_ref - theta (deg)")
    legend_outside(ax[1, 0], fontsize=8)
    for a in ax[:, 0]:
        a.grid(alpha=0.3)
    return fig


def draw_torque(d: dict):
    """Figure: commanded (dashed) and delivered (solid, after saturation) joint torques (N*m) against
    time (s), the limits dotted; one row per joint, the legend and the largest clipping beside it."""
    from matplotlib.transforms import offset_copy
    fig, ax = _sim_figure(d, 3, "commanded and delivered joint torques against the limits")
    for j in range(3):
        t, cmd, tau = d["torque"][j]
        a = ax[j, 0]
        a.plot(t, tau, color="tab:blue", lw=2.2, alpha=0.45, label="delivered tau")
        a.plot(t, cmd, color="k", ls="--", lw=0.8, label="commanded tau_cmd")
        for s in (-1, 1):
            a.axhline(s * d["tau_max"][j], color="r", ls=":", lw=1,
                      label=f"limit +-{d['tau_max'][j]:.3g} N*m" if s > 0 else None)
        a.set(ylabel=f"joint {j + 1} torque (N*m)")
        a.text(1.0, 0.0, f"max |tau_cmd - tau|\n= {d['clip'][j]:.3g} N*m", fontsize=7, ha="left", va="bottom",
               transform=offset_copy(a.transAxes, fig, x=0.08, y=0.0, units="inches"))
        a.grid(alpha=0.3)
        legend_outside(a, fontsize=7)
    ax[2, 0].set(xlabel="time t (s)")
    return fig


#: (file suffix, drawing function) of :func:`figures`
FIGURES = (("tracking", draw_tracking), ("error", draw_error), ("torque", draw_torque))


def figures(result: SimulationResult, out_dir: Path, stem: str = "simulation", *,
            criterion: tuple[float, str] | None = None) -> list[Path]:
    """PNG figures ``{stem}_tracking``, ``{stem}_error``, ``{stem}_torque``: reference against simulated
    angles, tracking errors (with ``criterion``, see :func:`figure_data`), commanded and delivered
    torques against the limits. Returns the paths (on disk once
    :func:`~shoulder_ctrl.report.figures.wait_figures` returns)."""
    out_dir = Path(out_dir)
    if not figures_on():
        return [out_dir / f"{stem}_{suffix}.png" for suffix, _ in FIGURES]
    d = figure_data(result, criterion)
    return [render_figure(draw, d, out_dir / f"{stem}_{suffix}.png") for suffix, draw in FIGURES]


def write_outputs(result: SimulationResult, out_dir: str | Path, stem: str | None = None, *,
                  json_path: str | Path | None = None, with_figures: bool = True,
                  wait: bool = True, criterion: tuple[float, str] | None = None) -> list[Path]:
    """Write ``{stem}.csv``, ``{stem}.json`` (the summary) and the figures into ``out_dir``.

    Returns the written paths. ``json_path`` writes the summary there as well. ``wait=False``
    returns before the figures are drawn (join with :func:`~shoulder_ctrl.report.figures.wait_figures`).
    ``criterion``: the tracking criterion drawn on the error figure (see :func:`figure_data`).
    """
    out_dir = Path(out_dir)
    stem = safe_stem(stem or result.name)     # a name from a file never becomes a path
    # the figures first: a figure worker draws them while this process writes the tables
    drawn = figures(result, out_dir, stem, criterion=criterion) if with_figures and len(result.t) else []
    files = [write_csv(out_dir / f"{stem}.csv", time_series(result))]
    summary = result.summary()
    files.append(write_json(out_dir / f"{stem}.json", summary))
    if json_path is not None:
        files.append(write_json(Path(json_path), summary))
    files += drawn
    if drawn and wait:
        wait_figures()
    return files


def stage_report(runs: StageSimulations, out_dir: str | Path, verdicts=(), *, actuators=None) -> StageReport:
    """Write ``sim_<kind>.csv``, ``.json`` and figures of every run into ``out_dir``; the stage's page.

    ``verdicts`` are the stage's criteria (:func:`shoulder_ctrl.decision.tracking_verdicts`); the
    error figures draw the threshold of ``max_tracking_error_deg``. ``actuators`` (the problem's)
    give the encoder's resolution at the joint for the note on the PD torque's chatter at rest.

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
    criterion = next(((float(v.threshold), v.name) for v in verdicts
                      if v.name == "max_tracking_error_deg" and 0 < v.threshold < math.inf), None)
    for kind, result in zip(runs.kinds, runs.results):
        files += write_outputs(result, out_dir, f"sim_{kind}", wait=False, criterion=criterion)
        s = summary["runs"][kind]
        rows.append([kind, s["gains"], s["rms_error_deg"], s["max_error_deg"],
                     ", ".join(f"{v:.3g}" for v in s["peak_torque"]),
                     ", ".join(f"{v:.3g}" for v in s["saturated_fraction"]),
                     "completed" if result.success else f"FAILED: {result.message}"])
    extra_time, rate = runs.extra_time, runs.rate_hz
    md = [f"Tracking {runs.source} ({runs.reference_duration:.4g} s"
          + (f", then {extra_time:g} s at rest" if extra_time else "") + f") at {rate:g} Hz with {runs.sensing}, "
          "the model as plant, torques saturated at the motor limits, RK4 plant integration.", "",
          markdown_table(["controller", "gains", "rms error (deg)", "max error (deg)", "peak torque (N*m)",
                          "saturated fraction", "run"], rows), ""]
    judged = next((v for v in verdicts if v.name == "max_tracking_error_deg" and v.status in ("pass", "fail", "warn")),
                  None)
    if judged is not None:      # "run" says the simulation completed; the criterion judges one controller
        kinds = list(runs.kinds)
        one = "pd_feedforward" if "pd_feedforward" in kinds else kinds[0]     # as decision.tracking_verdicts
        others = [k for k in kinds if k != one]
        md += [f"The tracking criterion `max_tracking_error_deg` ({judged.rule}) judges the {one} run"
               + (" (the controller the deploy bundle exports)" if one == "pd_feedforward" else "")
               + f": **{judged.status}**"
               + (f"; {', '.join(others)} {'is' if len(others) == 1 else 'are'} simulated for comparison and not "
                  "judged by it." if others else "."), ""]
    chatter = encoder_chatter_note(runs, actuators)
    if chatter:
        md += [chatter, ""]
    for kind in runs.kinds:
        md += [f"![{kind} tracking](sim_{kind}_tracking.png)", "", f"![{kind} error](sim_{kind}_error.png)", "",
               f"![{kind} torque](sim_{kind}_torque.png)", ""]
    wait_figures()
    return StageReport("simulate", "Closed-loop simulation", summary, "\n".join(md), runs.success, tuple(files),
                       verdicts=tuple(verdicts))


def encoder_chatter_note(runs: StageSimulations, actuators) -> str:
    """The PD + feedforward run's torque chatter at rest explained: one encoder count at the joint
    (``actuators.encoder_resolution``, rad) differenced at the control rate is a rate step, times
    kd a torque step (N*m). "" without encoders, a PD run or ``actuators``."""
    if actuators is None or "pd_feedforward" not in runs.kinds:
        return ""
    r = runs.results[list(runs.kinds).index("pd_feedforward")]
    sensors = r.settings.get("sensors") or {}
    if sensors.get("kind") != "encoders":
        return ""
    res = np.asarray(actuators.encoder_resolution(sensors.get("counts_per_rev", 0)), float)
    if not np.all(res > 0):
        return ""
    rate = float(r.settings.get("control_rate", runs.rate_hz))
    kd = np.broadcast_to(np.asarray(r.controller["kd"], float), (3,))
    step = kd * res * rate

    def fmt(x, f=".3g"):
        x = np.asarray(x, float)
        return f"{x[0]:{f}}" if np.allclose(x, x[0], rtol=1e-9) else "/".join(f"{v:{f}}" for v in x)
    cutoff = sensors.get("velocity_cutoff")
    filt = f" (before the {cutoff:g} Hz rate filter)" if cutoff else ""
    t, tau = np.asarray(r.t, float), np.asarray(r.tau_cmd, float)
    rest = t > t[-1] - REST_WINDOW_S         # the reference held at rest at the end of the run
    swing = (tau[rest].max(axis=0) - tau[rest].min(axis=0)) / 2 if rest.any() else np.zeros(3)
    rare = (" Counts flip rarely at rest here (the measured swing is well below one count's step)"
            if np.all(swing < 0.5 * step) else "")
    return (f"At rest (the last {REST_WINDOW_S:g} s) the PD + feedforward torque swings by +-{fmt(swing)} N*m "
            f"about its mean (measured): one encoder count at the joint ({fmt(res, '.4g')} rad) differenced at "
            f"{rate:g} Hz is a rate step of {fmt(res * rate)} rad/s{filt}, times kd = {fmt(kd, '.4g')} N*m*s/rad gives "
            f"{fmt(step)} N*m. It is the encoder's quantisation seen through the differenced velocity, not an "
            f"instability of the loop.{rare}")


#: the final stretch of a run (s) over which :func:`encoder_chatter_note` measures the torque's swing at rest
REST_WINDOW_S = 0.3
