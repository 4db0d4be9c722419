"""The analysis stage's page: CSV time series, the paper's Figs 4-6 redrawn, and the comparison table."""

from __future__ import annotations

from pathlib import Path

from ..analysis import _PAIRS, PAPER, PAPER_GRID, AnalysisResult, columns, paper_comparison
from .figures import (decimate, decimate_columns, figures_on, legend_outside, new_figure, render_figure,
                      wait_figures)
from .index import StageReport
from .markdown import markdown_table
from .writers import write_csv


def write_csv_series(result: AnalysisResult, path: Path) -> Path:
    """Write the time series of ``result`` as CSV (see :func:`shoulder_ctrl.analysis.columns`)."""
    return write_csv(path, columns(result))


def draw_lines(d: dict):
    """Figure: one line per joint of ``d["series"]`` (list of (t, y)) against time (s), the legend
    beside the axes (never over the data)."""
    fig, ax = new_figure(1, 1, right=1.2)
    for j, (t, y) in enumerate(d["series"]):
        ax[0, 0].plot(t, y, label=f"joint {j + 1}")
    ax[0, 0].set(xlabel="time t (s)", ylabel=d["ylabel"])
    ax[0, 0].set_title(d["title"], fontsize=10)
    legend_outside(ax[0, 0], fontsize=8)
    ax[0, 0].grid(alpha=0.3)
    return fig


def draw_inertia(d: dict):
    """Figure: diagonal and off-diagonal entries (kg*m^2) of D and M_theta against time (s); one
    legend per row beside it (the entry (i, j), the same colour in both matrices)."""
    fig, ax = new_figure(2, 2, figsize=(12, 6.8), top=0.75, left=0.95, right=1.15, wspace=1.15)
    for col, (name, rows) in enumerate(d["matrices"]):
        for r, part in enumerate(("diagonal", "off-diagonal")):
            for label, (t, y) in rows[r]:
                ax[r, col].plot(t, y, label=f"({label[-2]}, {label[-1]})")
            paper = {("D", 0): " (cf. paper Fig. 6a)", ("D", 1): " (cf. paper Fig. 6b)"}.get((name, r), "")
            ax[r, col].set_title(f"{name} {part} entries{paper}", fontsize=10)
            ax[r, col].set(ylabel="inertia (kg*m^2)")
            ax[r, col].grid(alpha=0.3)
        ax[1, col].set(xlabel="time t (s)")
    for r in range(2):
        legend_outside(ax[r, -1], fontsize=8, title="entry (i, j)", title_fontsize=8)
    fig.suptitle("Inertia matrices along the motion: D (Euler angles), M_theta (actuated joints)", fontsize=10)
    return fig


def figures(result: AnalysisResult, out_dir: Path) -> list[Path]:
    """PNG figures like the paper's Figs 4-6 (joint rates, joint torques, inertia terms); returns the
    paths (on disk once :func:`~shoulder_ctrl.report.figures.wait_figures` returns)."""
    out_dir = Path(out_dir)
    names = ("fig4_joint_rates.png", "fig5_torques.png", "fig6_inertia.png")
    if not figures_on():
        return [out_dir / n for n in names]
    t = result.t
    rates = {"series": decimate_columns(t, result.dtheta), "ylabel": "joint rate dtheta (rad/s)",
             "title": "Actuated joint rates along the motion (cf. paper Fig. 4)"}
    torques = {"series": decimate_columns(t, result.tau), "ylabel": "joint torque tau (N*m)",
               "title": "Actuated joint torques along the motion (cf. paper Fig. 5)"}
    inertia = {"matrices": [(name, [[(f"{name}{i + 1}{j + 1}", decimate(t, A[:, i, j])) for i, j in pairs]
                                    for pairs in (_PAIRS[:3], _PAIRS[3:])])
                            for A, name in ((result.D, "D"), (result.M_theta, "M_theta"))]}
    return [render_figure(draw_lines, rates, out_dir / names[0]),
            render_figure(draw_lines, torques, out_dir / names[1]),
            render_figure(draw_inertia, inertia, out_dir / names[2])]


def analysis_section(result: AnalysisResult, out_dir: Path, grid: AnalysisResult | None = None) -> StageReport:
    """Write the analysis CSV and figures into ``out_dir`` and return the stage's report section.

    Parameters
    ----------
    result : AnalysisResult
        The analysis on the fine grid.
    out_dir : Path
        Report folder.
    grid : AnalysisResult, optional
        The same analysis on the paper's grid (paper problems only), for the comparison table.
    """
    out_dir = Path(out_dir)
    drawn = figures(result, out_dir)        # first: a figure worker draws them while the CSV is written
    files = [write_csv_series(result, out_dir / "analysis.csv"), *drawn]
    s = result.summary()
    md = [f"Motion sampled every {result.dt:g} s over {s['duration']:g} s ({s['n_samples']} samples). "
          "Time series: [analysis.csv](analysis.csv).", ""]
    md.append(markdown_table(["joint", "max abs rate (rad/s)", "max abs torque (N*m)", "rms torque (N*m)"],
                             [[j + 1, s["max_abs_joint_rate"][j], s["max_abs_torque"][j], s["rms_torque"][j]]
                              for j in range(3)]))
    summary = dict(s)
    if grid is not None:
        rows = paper_comparison(result, grid)
        md += ["", "Against the paper (its Fig. 4 maxima are reproduced by sampling t = 0:0.05:5 s; "
               "its dynamic figures are not reproducible, see docs/model.md):", "",
               markdown_table(["quantity", "ours", "ours, paper's grid", "paper", "ours / paper"], rows)]
        summary["paper_grid"] = {"dt": PAPER_GRID["dt"], "duration": PAPER_GRID["duration"],
                                 "max_abs_joint_rate": grid.summary()["max_abs_joint_rate"]}
        summary["paper"] = PAPER
    md += ["", "![joint rates](fig4_joint_rates.png)", "", "![torques](fig5_torques.png)", "",
           "![inertia](fig6_inertia.png)"]
    wait_figures()
    return StageReport("analysis", "Dynamic analysis of the motion (paper Figs 4-6)", summary,
                       "\n".join(md), True, tuple(files))
