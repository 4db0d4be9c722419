"""The workspace analysis's files: ``workspace.json`` (the summary), CSV of the maps and curves, and figures:
polar maps over tilt direction and tilt angle at each torsion slice (dexterity and the distance to the
nearest singularity, unreachable cells and link clashes marked) and the measures along the problem's
path and motion."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .figures import decimate, figures_on, legend_outside, new_figure, render_figure, wait_figures, wrap_text
from .writers import write_csv, write_json

if TYPE_CHECKING:
    from ..workspace import WorkspaceResult

#: the figures :func:`write_outputs` draws (the curves figure only when the problem has a path or a motion)
FIGURES = ("workspace_maps.png", "workspace_curves.png")
#: colour of unreachable cells
UNREACHABLE = "0.55"
_PI_LABELS = ["0", "pi/4", "pi/2", "3pi/4", "pi", "5pi/4", "3pi/2", "7pi/4"]


def map_data(result: WorkspaceResult) -> dict:
    """Pure data of the maps figure: per slice the (tilt, direction) grids of dexterity, nearest-singularity
    distance, unreachable and clashing cells; the cell edges; the curves' traces (direction, tilt)."""
    from ..workspace import tilt_torsion_angles
    from ..workspace.geometry import chart
    g = result.grid
    nt, nd = len(g.tilt), len(g.direction)
    phi_edges = np.linspace(0.0, 2 * np.pi, nd + 1)
    slices = []
    lim = result.settings.min_link_angle
    for t, m in result.slices:
        clash = (m.link_angle < lim) if lim > 0 else np.zeros(len(m.link_angle), bool)
        slices.append({"torsion": t, "dexterity": m.dexterity.reshape(nt, nd), "nearest": m.nearest.reshape(nt, nd),
                       "unreachable": ~m.reachable.reshape(nt, nd), "clash": clash.reshape(nt, nd)})
    traces = []
    for c in result.curves:
        tilt, direction, _ = tilt_torsion_angles(chart(c.measures.psi)[0], result.settings.torsion_axis)
        traces.append((c.kind, np.mod(direction, 2 * np.pi), tilt))
    return {"slices": slices, "tilt_edges": g.tilt_edges, "phi_edges": phi_edges, "tilt": g.tilt,
            "direction": g.direction, "traces": traces, "min_link_angle": lim, "mechanism": result.mechanism,
            "axis": [float(v) if abs(v) > 1e-12 else 0.0 for v in result.settings.torsion_axis]}


def draw_maps(d: dict):
    """Figure: one row per torsion slice, two polar maps (angle: tilt direction, rad; radius: tilt angle,
    rad): dexterity 1/kappa and the nearest singularity's distance (1 = as far as home), both on [0, 1];
    unreachable cells grey, link clashes crossed, the path's and motion's tilt traced (at their own
    torsions); a colour bar beside each map and one legend under the figure."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch
    rows = len(d["slices"])
    unreachable = any(s["unreachable"].any() for s in d["slices"])
    clash = any(s["clash"].any() for s in d["slices"])
    legend_rows = -(-(len(d["traces"]) + unreachable + clash + 1) // 2)
    bottom = 0.65 + 0.2 * legend_rows                # the legend under the last row's tick labels
    fig, ax = new_figure(rows, 2, figsize=(9.6, 3.9 * rows + 0.65 + bottom), left=0.55, right=1.25, top=1.05,
                         bottom=bottom, hspace=1.2, wspace=2.0, subplot_kw={"projection": "polar"})
    T, P = np.meshgrid(d["tilt_edges"], d["phi_edges"], indexing="ij")
    tc, pc = np.meshgrid(d["tilt"], d["direction"], indexing="ij")
    panels = (("dexterity", "dexterity 1/kappa", "viridis"), ("nearest", "nearest singularity distance", "magma"))
    for r, s in enumerate(d["slices"]):
        for c, (key, label, cmap) in enumerate(panels):
            a = ax[r, c]
            values = np.ma.masked_invalid(np.where(s["unreachable"], np.nan, s[key]))
            mesh = a.pcolormesh(P, T, values, cmap=cmap, vmin=0.0, vmax=1.0, shading="flat")
            if s["unreachable"].any():
                a.pcolormesh(P, T, np.ma.masked_where(~s["unreachable"], np.ones_like(T[:-1, :-1])),
                             cmap=_grey(), vmin=0, vmax=1, shading="flat")
            if s["clash"].any():
                a.contourf(pc, tc, s["clash"].astype(float), levels=[0.5, 1.5], colors="none", hatches=["////"])
            for (kind, phi, tilt), style in zip(d["traces"], ("-", "--")):
                a.plot(phi, tilt, style, color="white", lw=1.0, label=kind)
            a.set_ylim(0.0, d["tilt_edges"][-1])
            a.set_xticks(np.arange(8) * np.pi / 4, _PI_LABELS, fontsize=7)
            a.tick_params(axis="y", labelsize=7)
            a.set_rlabel_position(100)
            a.set_title(f"{label}\ntorsion {s['torsion']:.3g} rad", fontsize=9, pad=22)
            box = a.get_position()
            cax = fig.add_axes([box.x1 + 0.35 / 9.6, box.y0 + 0.1 * box.height, 0.12 / 9.6, 0.8 * box.height])
            cb = fig.colorbar(mesh, cax=cax)
            cb.ax.tick_params(labelsize=7)
    handles = [Line2D([], [], color="0.2", ls=style, label=f"{kind} (tilt traced at its own torsion)")
               for (kind, _, _), style in zip(d["traces"], ("-", "--"))]
    if unreachable:
        handles.append(Patch(color=UNREACHABLE, label="unreachable (a limb's cones do not meet)"))
    if clash:
        handles.append(Patch(facecolor="none", edgecolor="0.2", hatch="////",
                             label=f"links closer than min_link_angle = {d['min_link_angle']:.3g} rad"))
    handles.append(Line2D([], [], ls="", label="radius: tilt angle (rad); angle: tilt direction (rad)"))
    fig.legend(handles=handles, loc="lower center", fontsize=8, ncol=2, bbox_to_anchor=(0.5, 0.05 / fig.get_figheight()))
    axis = ", ".join(f"{v:.3g}" for v in d["axis"])
    fig.suptitle(wrap_text(f"{d['mechanism']}: dexterity and singularity distance over the cone of tilt about "
                           f"k = ({axis})", 9.0, 10), fontsize=10)
    return fig


def _grey():
    from matplotlib.colors import ListedColormap
    return ListedColormap([UNREACHABLE])


def curve_data(result: WorkspaceResult) -> dict:
    """Pure data of the curves figure: per curve its abscissa and the dexterity, parallel and least serial
    distances (envelopes of at most :data:`~shoulder_ctrl.report.figures.MAX_POINTS` points)."""
    panels = []
    for c in result.curves:
        m = c.measures
        x, dex, par, ser = decimate(c.x, m.dexterity, m.parallel, m.serial.min(axis=1))
        panels.append({"kind": c.kind, "x": x, "dexterity": dex, "parallel": par, "serial": ser,
                       "xlabel": "path position s" if c.kind == "path" else "time t (s)",
                       "gci": c.summary().get("gci")})
    return {"panels": panels, "mechanism": result.mechanism}


def draw_curves(d: dict):
    """Figure: per curve (path against s, motion against t), the dexterity 1/kappa and the parallel and least
    serial singularity distances (1 = as far as home); legends beside the axes."""
    n = len(d["panels"])
    fig, ax = new_figure(n, 1, figsize=(8.5, 2.8 * n + 0.6), right=2.6, top=0.45)
    for k, p in enumerate(d["panels"]):
        a = ax[k, 0]
        a.plot(p["x"], p["dexterity"], label="dexterity 1/kappa")
        a.plot(p["x"], p["parallel"], label="parallel distance")
        a.plot(p["x"], p["serial"], label="serial distance (least limb)")
        top = np.nanmax(np.r_[p["dexterity"], p["parallel"], p["serial"], 1.0])
        a.set_ylim(0.0, 1.05 * top)
        a.set(xlabel=p["xlabel"], ylabel="measure (home = 1)")
        gci = "" if p["gci"] is None else f", mean dexterity {p['gci']:.3g}"
        a.set_title(f"{d['mechanism']}: along the {p['kind']}{gci}", fontsize=10)
        a.grid(alpha=0.3)
        legend_outside(a, fontsize=8)
    return fig


def _map_columns(result: WorkspaceResult) -> dict:
    g = result.grid
    T, D = np.meshgrid(g.tilt, g.direction, indexing="ij")
    cols = {k: [] for k in ("torsion", "tilt", "direction", "reachable", "dexterity", "serial_min", "parallel",
                            "euler", "nearest", "link_angle")}
    for t, m in result.slices:
        cols["torsion"].append(np.full(T.size, t))
        cols["tilt"].append(T.ravel())
        cols["direction"].append(D.ravel())
        cols["reachable"].append(m.reachable.astype(float))
        cols["dexterity"].append(m.dexterity)
        cols["serial_min"].append(m.serial.min(axis=1))
        cols["parallel"].append(m.parallel)
        cols["euler"].append(m.euler)
        cols["nearest"].append(m.nearest)
        cols["link_angle"].append(m.link_angle)
    return {k: np.concatenate(v) for k, v in cols.items()}


def _curve_columns(c) -> dict:
    m = c.measures
    x = "s" if c.kind == "path" else "t"
    return {x: c.x, "alpha": m.psi[:, 0], "beta": m.psi[:, 1], "gamma": m.psi[:, 2],
            "reachable": m.reachable.astype(float), "dexterity": m.dexterity, "serial_1": m.serial[:, 0],
            "serial_2": m.serial[:, 1], "serial_3": m.serial[:, 2], "parallel": m.parallel, "euler": m.euler,
            "link_angle": m.link_angle}


def write_outputs(result: WorkspaceResult, out_dir, *, json_path=None) -> list[Path]:
    """Write ``workspace.json`` (:meth:`WorkspaceResult.summary`), ``workspace_maps.csv`` (every slice's
    cells), ``workspace_<path|motion>.csv`` and the figures into ``out_dir`` (and the summary to
    ``json_path`` too, if given); returns the files."""
    out_dir = Path(out_dir)
    summary = result.summary()
    files = [write_json(out_dir / "workspace.json", summary), write_csv(out_dir / "workspace_maps.csv",
                                                                         _map_columns(result))]
    files += [write_csv(out_dir / f"workspace_{c.kind}.csv", _curve_columns(c)) for c in result.curves]
    if json_path is not None:
        files.append(write_json(Path(json_path), summary))
    if figures_on():
        files.append(render_figure(draw_maps, map_data(result), out_dir / FIGURES[0]))
        if result.curves:
            files.append(render_figure(draw_curves, curve_data(result), out_dir / FIGURES[1]))
        wait_figures()
    return files
