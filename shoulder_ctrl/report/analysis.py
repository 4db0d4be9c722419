"""The analysis stage's page: CSV time series, the paper's Figs 4-6 redrawn, and the comparison table."""

from __future__ import annotations

from pathlib import Path

from ..analysis import _PAIRS, PAPER, PAPER_GRID, AnalysisResult, columns, paper_comparison
from .figures import new_figure, save_figure
from .index import StageReport
from .markdown import markdown_table
from .writers import write_csv


def write_csv_series(result: AnalysisResult, path: Path) -> Path:
    """Write the time series of ``result`` as CSV (see :func:`shoulder_ctrl.analysis.columns`)."""
    return write_csv(path, columns(result))


def figures(result: AnalysisResult, out_dir: Path) -> list[Path]:
    """PNG figures like the paper's Figs 4-6 (joint rates, joint torques, inertia terms)."""
    out = []
    t = result.t
    fig, ax = new_figure(1, 1)
    for j in range(3):
        ax[0, 0].plot(t, result.dtheta[:, j], label=f"joint {j + 1}")
    ax[0, 0].set(xlabel="time t (s)", ylabel="joint rate dtheta (rad/s)",
                 title="Actuated joint rates (cf. paper Fig. 4)")
    ax[0, 0].legend(); ax[0, 0].grid(alpha=0.3)
    out.append(save_figure(fig, out_dir / "fig4_joint_rates.png"))
    fig, ax = new_figure(1, 1)
    for j in range(3):
        ax[0, 0].plot(t, result.tau[:, j], label=f"joint {j + 1}")
    ax[0, 0].set(xlabel="time t (s)", ylabel="joint torque tau (N*m)",
                 title="Actuated joint torques (cf. paper Fig. 5)")
    ax[0, 0].legend(); ax[0, 0].grid(alpha=0.3)
    out.append(save_figure(fig, out_dir / "fig5_torques.png"))
    fig, ax = new_figure(2, 2, figsize=(11, 6))
    for col, (A, name) in enumerate(((result.D, "D"), (result.M_theta, "M_theta"))):
        for i, j in _PAIRS[:3]:
            ax[0, col].plot(t, A[:, i, j], label=f"{name}{i + 1}{j + 1}")
        for i, j in _PAIRS[3:]:
            ax[1, col].plot(t, A[:, i, j], label=f"{name}{i + 1}{j + 1}")
        ax[0, col].set(ylabel="inertia (kg*m^2)",
                       title=f"{name}: diagonal" + (" (cf. paper Fig. 6a)" if name == "D" else ""))
        ax[1, col].set(xlabel="time t (s)", ylabel="inertia (kg*m^2)",
                       title=f"{name}: off-diagonal" + (" (cf. Fig. 6b)" if name == "D" else ""))
        for r in range(2):
            ax[r, col].legend(fontsize=8); ax[r, col].grid(alpha=0.3)
    out.append(save_figure(fig, out_dir / "fig6_inertia.png"))
    return out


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
    files = [write_csv_series(result, out_dir / "analysis.csv")]
    files += figures(result, out_dir)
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
    return StageReport("analysis", "Dynamic analysis of the motion (paper Figs 4-6)", summary,
                       "\n".join(md), True, tuple(files))
