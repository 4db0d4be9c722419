"""The design study's files: ``pareto.csv`` (every variable and metric of the front's designs, units in
the column names), ``design.json`` (the summary), one problem file per chosen design under
``designs/`` (``shoulder-ctrl run`` takes each as it is), and figures: the front (objective pairs,
the chosen designs and the problem's own design on the same axes), the chosen designs drawn on the
sphere with their limbs at home, the optimiser's history and each chosen design's workspace maps over the
required workspace; ``design.md`` (the page); then the main job on the recommended design into
``recommended/`` (:func:`write_study`)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .figures import figures_on, legend_outside, new_figure, render_figure, wait_figures
from ..toml_writer import toml_text
from .writers import check_output_folder, write_csv, write_json, write_text

if TYPE_CHECKING:
    from ..design import DesignStudyResult

FIGURES = ("design_front.png", "design_geometry.png", "design_history.png")   # and design<k>_workspace_maps.png
_SUFFIX = {"rad": "rad", "m": "m", "kg/m": "kg_per_m", "s": "s", "kg": "kg", "N*m": "Nm", "1": "1", "cost": ""}


def column(name: str, unit: str) -> str:
    """A CSV column name with its unit, e.g. ``cycle_time_s``, ``linear_density_kg_per_m``, ``gci_1``
    (a cost, in the catalogue's currency: its name alone, ``drive_cost``)."""
    return f"{name}_{_SUFFIX[unit]}" if _SUFFIX[unit] else name


def pareto_columns(result: DesignStudyResult) -> dict:
    """The columns of ``pareto.csv``: ``design`` (1-based row), ``chosen`` (rank among the chosen, 0 = not),
    every variable and every metric (SI, units in the names)."""
    from ..design.evaluate import METRICS
    front = result.front
    fam = result.family
    rank = {i: r + 1 for r, i in enumerate(result.chosen)}
    cols = {"design": np.arange(1, len(front) + 1, dtype=float),
            "chosen": np.array([rank.get(i, 0) for i in range(len(front))], float)}
    for v in fam.names:                 # the family's variables (free family: per limb, alpha1_1_rad, ...)
        cols[column(v, fam.units[v])] = np.array([p.variables[v] for p in front], float)
    for m, unit in METRICS.items():
        cols[column(m, unit)] = np.array([p.metrics[m] for p in front], float)
    # drive_mass_kg, drive_cost: the quick sizing (the objectives); the full sizing's (the motor selection's
    # lightest feasible drives on the task, every check; NaN: not sized or no feasible drive):
    cols["drive_mass_full_kg"] = np.array([_or_nan(p.drives.get("drive_mass_kg")) for p in front], float)
    cols["drive_cost_full"] = np.array([_or_nan(p.drives.get("drive_cost")) for p in front], float)
    return cols


def _or_nan(v) -> float:
    return float("nan") if v is None else float(v)


# ----------------------------------------------------------------------------- problem files
def _body_table(body) -> dict:
    return {"mass": float(body.mass), "com": [float(x) for x in body.com],
            "inertia": [[float(x) for x in row] for row in body.inertia]}


def workspace_table(settings, own=None) -> dict:
    """The ``[workspace]`` table of a written design: the study's required workspace (tilt cone, torsion
    range, torsion axis; the link-clearance bound when the study had one), over the problem's own table's
    other keys (its ``torsions`` dropped: they belong to its range). The tuning then checks its gains over
    the orientations the design was made for (:func:`shoulder_ctrl.tuning.survey.survey_region`) and
    ``shoulder-ctrl workspace`` maps that cone."""
    table = {k: v for k, v in (own or {}).items() if k != "torsions"}
    table.update({"max_tilt": float(settings.max_tilt), "torsion": [float(t) for t in settings.torsion],
                  "torsion_axis": [float(v) for v in settings.torsion_axis]})
    if settings.min_link_angle > 0:
        table["min_link_angle"] = float(settings.min_link_angle)
    return table


def design_problem(result: DesignStudyResult, problem, k: int, rank: int) -> dict:
    """The problem file (as a dict) of front design ``k`` (its refined version when the study refined the
    chosen designs): the problem's tables with this design's ``[mechanism]`` and a rigid ``[mass_model]``
    (the arcs; the platform kept), a ``[workspace]`` table equal to the study's required workspace
    (:func:`workspace_table`), without ``[design]``."""
    fam = result.family
    pt = result.refined[rank - 1] if result.refined else result.front[k]
    x = np.array([pt.variables[v] for v in fam.free])
    mech = fam.mechanism(x)
    raw = {key: value for key, value in problem.raw.items() if key != "design"}
    raw["name"] = f"{problem.name}_design{rank}"
    raw["description"] = (f"Design {rank} of the study of {problem.name} (front row {k + 1}"
                          + (", refined" if result.refined else "") + "): "
                          + ", ".join(f"{v} = {pt.variables[v]:.6g}" for v in fam.free))
    raw["mechanism"] = {"base_axes": [[float(x) for x in r] for r in mech.base_axes],
                        "platform_axes": [[float(x) for x in r] for r in mech.platform_axes],
                        "working_mode": [int(m) for m in mech.working_mode],
                        "link_angles": _link_angles(mech)}
    raw["mass_model"] = {"kind": "rigid", "frame_link": _bodies(mech.frame_links),
                         "connecting_link": _bodies(mech.connecting_links),
                         "platform": _body_table(mech.platform)}
    raw["workspace"] = workspace_table(result.settings, problem.raw.get("workspace"))
    motion = raw.get("motion")
    if isinstance(motion, dict) and isinstance(motion.get("csv"), str):     # a table motion: its CSV from here
        csv = Path(motion["csv"])
        raw["motion"] = dict(motion, csv=str(csv if csv.is_absolute() else (Path(problem.path).parent / csv).resolve()))
    return raw


def _bodies(bodies):
    """One body table when the three limbs' bodies are equal (the symmetric family), else the three."""
    tables = [_body_table(b) for b in bodies]
    return tables[0] if all(t == tables[0] for t in tables) else tables


def _link_angles(mech) -> list:
    """``[mechanism] link_angles``: one pair when every limb has the same, else the three pairs."""
    la = np.asarray(mech.link_angle_pairs, float)
    if np.all(la == la[0]):
        return [float(a) for a in la[0]]
    return [[float(a) for a in row] for row in la]


# ----------------------------------------------------------------------------- figures
def front_data(result: DesignStudyResult) -> dict:
    """Pure data of the front figure: the objectives of every front design, the chosen ones, the baseline."""
    from ..design.settings import OBJECTIVES
    objs = list(result.settings.objectives)
    F = np.array([[p.metrics[o] for o in objs] for p in result.front], float).reshape(len(result.front), len(objs))
    base = None
    if result.baseline is not None and result.baseline.metrics:
        base = [result.baseline.metrics.get(o, np.nan) for o in objs]
    ref = None
    if result.reference is not None:
        ref = [result.reference.metrics.get(o, np.nan) for o in objs]
    return {"objectives": objs, "units": [OBJECTIVES[o][0] for o in objs], "F": F, "chosen": list(result.chosen),
            "reference": ref,
            "baseline": base, "baseline_name": result.problem, "baseline_feasible": bool(result.baseline and
                                                                                     result.baseline.feasible)}


def draw_front(d: dict):
    """Figure: each pair of objectives (one panel per pair; one objective: its values by design), the front's
    designs as dots, the chosen ones numbered, the problem's own design as a star."""
    objs, F = d["objectives"], d["F"]
    pairs = [(i, j) for i in range(len(objs)) for j in range(i + 1, len(objs))] or [(None, 0)]
    n = len(pairs)
    fig, ax = new_figure(1, n, figsize=(4.2 * n + 1.8, 4.0), right=1.9, wspace=0.9, bottom=0.65)
    for a, (i, j) in zip(ax[0], pairs):
        xs = np.arange(1, len(F) + 1) if i is None else F[:, i]
        a.plot(xs, F[:, j], "o", ms=3.5, color="tab:blue", label="Pareto designs")
        for r, k in enumerate(d["chosen"]):
            a.plot(xs[k], F[k, j], "o", ms=8, mfc="none", mec="tab:red", label="chosen" if r == 0 else None)
            a.annotate(str(r + 1), (xs[k], F[k, j]), xytext=(4, 4), textcoords="offset points", fontsize=8, color="tab:red")
        if d["baseline"] is not None and i is not None:
            a.plot(d["baseline"][i], d["baseline"][j], "*", ms=12, color="black",
                   label=f"{d['baseline_name']} (own design)" + ("" if d["baseline_feasible"] else ", infeasible"))
        if d.get("reference") is not None and i is not None:
            a.plot(d["reference"][i], d["reference"][j], "D", ms=7, mfc="none", mec="black",
                   label="its geometry, arc links")
        a.set_xlabel("design" if i is None else f"{objs[i]} ({d['units'][i]})")
        a.set_ylabel(f"{objs[j]} ({d['units'][j]})")
        a.grid(alpha=0.3)
    legend_outside(ax[0, -1], fontsize=7)
    return fig


def geometry_data(result: DesignStudyResult, problem) -> dict:
    """Pure data of the geometry figure: U, W0, V0 (3, 3) at home of each chosen design and of the problem's."""
    from .. import kinematics as kin
    from ..design.family import middle_axes
    fam = result.family
    designs = []
    for r, k in enumerate(result.chosen):
        pt = result.front[k]
        x = np.array([[pt.variables[v] for v in fam.free]])
        U, V0 = fam.axes(x)
        W0 = middle_axes(U, V0, fam.working_mode[None, :], *fam.link_angles(x))     # per limb
        designs.append({"title": f"design {r + 1}", "U": U[0], "W": W0[0], "V": V0[0]})
    m = problem.mechanism
    designs.append({"title": f"{problem.name} (own)", "U": np.asarray(m.base_axes, float),
                    "W": kin.initial_middle_axes(m), "V": np.asarray(m.platform_axes, float)})
    return {"designs": designs, "axis": fam.axis}


def _arc(a, b, n=40):
    a, b = np.asarray(a, float), np.asarray(b, float)
    ang = math.atan2(np.linalg.norm(np.cross(a, b)), a @ b)
    if ang < 1e-9:
        return np.array([a, b])
    t = np.linspace(0.0, 1.0, n)[:, None]
    return (np.sin((1 - t) * ang) * a + np.sin(t * ang) * b) / math.sin(ang)


def draw_geometry(d: dict):
    """Figure: per design the unit sphere (wire), each limb's frame link U_i -> W_i (solid) and connecting
    link W_i -> V_i (dashed) at home as great-circle arcs, the axes marked, the symmetry axis k grey."""
    designs = d["designs"]
    n = len(designs)
    fig, ax = new_figure(1, n, figsize=(3.3 * n + 0.4, 3.9), left=0.2, right=0.2, wspace=0.2, bottom=0.2, top=0.45,
                         subplot_kw={"projection": "3d"})
    u, v = np.meshgrid(np.linspace(0, 2 * np.pi, 25), np.linspace(0, np.pi, 13))
    colors = ("tab:blue", "tab:orange", "tab:green")
    for a, g in zip(ax[0], designs):
        a.plot_wireframe(np.cos(u) * np.sin(v), np.sin(u) * np.sin(v), np.cos(v), color="0.85", lw=0.4)
        k = np.asarray(d["axis"])
        a.plot(*np.stack([np.zeros(3), 1.2 * k]).T, color="0.5", lw=1.0)
        for i in range(3):
            c = colors[i]
            fr, co = _arc(g["U"][i], g["W"][i]), _arc(g["W"][i], g["V"][i])
            a.plot(*fr.T, color=c, lw=2.0)
            a.plot(*co.T, color=c, lw=1.5, ls="--")
            for p, mk in ((g["U"][i], "s"), (g["W"][i], "o"), (g["V"][i], "^")):
                a.scatter(*p, color=c, marker=mk, s=18)
        a.set_title(g["title"], fontsize=9)
        a.set_box_aspect((1, 1, 1))
        a.set_xlim(-1, 1), a.set_ylim(-1, 1), a.set_zlim(-1, 1)
        a.set_xticks([]), a.set_yticks([]), a.set_zticks([])
        a.view_init(elev=20, azim=35)
    return fig


def history_data(result: DesignStudyResult) -> dict:
    """Pure data of the history figure: evaluations and the best feasible first objective."""
    h = np.array(result.history, float).reshape(-1, 2)
    return {"evaluations": h[:, 0], "best": h[:, 1], "objective": result.settings.objectives[0]}


def draw_history(d: dict):
    """Figure: the best feasible value of the first objective against the designs evaluated."""
    fig, ax = new_figure(1, 1, figsize=(6, 3.2))
    a = ax[0, 0]
    a.plot(d["evaluations"], d["best"], "-o", ms=2.5)
    a.set_xlabel("designs evaluated")
    a.set_ylabel(f"best feasible {d['objective']} (sense-signed)")
    a.grid(alpha=0.3)
    return fig


#: tilt cells of the chosen designs' workspace maps (2x as many directions and as many torsions; the
#: workspace command's default is 24: 12 keeps the maps under a few seconds per design)
MAP_RESOLUTION = 12


def design_workspace(result: DesignStudyResult, problem, k: int, rank: int):
    """The workspace analysis (:func:`shoulder_ctrl.workspace.workspace`) of front design ``k`` over the
    study's required workspace (its problem file's ``[workspace]``), at :data:`MAP_RESOLUTION`."""
    from dataclasses import replace
    from ..workspace import workspace, workspace_settings
    data = design_problem(result, problem, k, rank)
    fam = result.family
    pt = result.refined[rank - 1] if result.refined else result.front[k]
    own = replace(problem, name=data["name"], mechanism=fam.mechanism(np.array([pt.variables[v] for v in fam.free])),
                  raw=data)
    return workspace(own, workspace_settings(own, resolution=MAP_RESOLUTION))


def workspace_figure(rank: int) -> str:
    """File name of chosen design ``rank``'s workspace maps."""
    return f"design{rank}_workspace_maps.png"


def _fmt(v, digits=4) -> str:
    return "n/a" if v is None or not math.isfinite(float(v)) else f"{float(v):.{digits}g}"


def design_page(summary: dict) -> str:
    """``design.md``: the study's message, the chosen designs and the problem's own design per objective
    and main metric, the front's extremes, the main job's verdict on the recommended design, the figures."""
    from ..design.evaluate import METRICS
    objs = summary["settings"]["objectives"]
    shown = list(dict.fromkeys(objs + ["cycle_time", "moving_mass", "min_dexterity", "peak_torque"]))
    head = "| design | " + " | ".join(f"{m} ({METRICS[m]})" for m in shown) + " |"
    rows = [head, "|" + "---|" * (len(shown) + 1)]
    front = summary["front"]
    head = head[:-1] + "| drive mass, full sizing (kg) |"
    rows = [head, "|" + "---|" * (len(shown) + 2)]

    def cells(pt):
        return " | ".join(_fmt(pt["metrics"].get(m)) for m in shown) + f" | {_fmt(pt.get('drives', {}).get('drive_mass_kg'))} |"
    for r, k in enumerate(summary["chosen"]):
        rows.append(f"| design {r + 1}{' (recommended)' if r == 0 else ''} | " + cells(front[k]))
    for label, key in (("own design", "baseline"), ("its geometry, arc links", "reference_with_arcs")):
        pt = summary.get(key)
        if pt and pt.get("metrics"):
            rows.append(f"| {summary['problem']} ({label}) | " + cells(pt))
    if front:
        vals = {m: [p["metrics"].get(m) for p in front if p["metrics"].get(m) is not None] for m in shown}
        vals["drive"] = [p["drives"]["drive_mass_kg"] for p in front if p.get("drives", {}).get("drive_mass_kg")]
        rows.append("| front range | " + " | ".join(f"{_fmt(min(v))} - {_fmt(max(v))}" if v else "n/a"
                                                     for v in vals.values()) + " |")
    job = summary.get("main_job") or {}
    if job.get("status") in ("pass", "warn", "fail"):
        rel = summary["problem_files"][0]           # the page's link relative to the page
        lines = [f"Main job on the recommended design ([{rel}]({rel})): "
                 f"**{job['status']}** in {job['wall_s']:.0f} s, report [recommended/index.md](recommended/index.md)."]
        lines += [f"* {st['name']}: {st['status']}" + (f" ({st['deciding']})" if st["deciding"] else "")
                  for st in job["stages"]]
        lines += [f"* decision: `{f}`" for f in job["failing"]]
    else:
        lines = [f"Main job on the recommended design: {job.get('status', 'not run')}"
                 + (f" ({job['reason']})" if job.get("reason") else "") + "."]
    figs = [f for f in FIGURES[:2]] + [workspace_figure(r + 1) for r in range(len(summary["chosen"]))]
    return "\n".join([f"# Design study: {summary['problem']}", "", summary["message"], "",
                      f"{summary['evaluations']} designs evaluated ({summary['where']}), "
                      f"{summary['designs_per_s']:.0f} designs/s; objectives {', '.join(objs)}. "
                      "Metrics from the re-check grid; all units SI. Files: [pareto.csv](pareto.csv), "
                      "[design.json](design.json), " + ", ".join(f"[{f}]({f})" for f in summary["problem_files"]) + ".",
                      "", *rows, "", *lines, "",
                      *[f"![{f}]({f})" for f in figs if summary.get("figures")], ""])


def write_summary(out_dir, summary: dict, *, json_path=None) -> list[Path]:
    """Write ``design.json`` and ``design.md`` (:func:`design_page`) of ``summary`` (and the JSON to
    ``json_path``); called again once the main job on the recommended design has its verdict."""
    out_dir = Path(out_dir)
    files = [write_json(out_dir / "design.json", summary), write_text(out_dir / "design.md", design_page(summary))]
    if json_path is not None:
        files.append(write_json(Path(json_path), summary))
    return files


def write_design(result: DesignStudyResult, problem, out_dir, *, json_path=None, main_job: dict | None = None,
                 maps: bool = True) -> tuple[list[Path], dict]:
    """Write ``pareto.csv``, ``designs/<name>_design<k>.toml`` for the chosen designs, the figures (the
    front, the geometry, the history, each chosen design's workspace maps over the required workspace
    when ``maps``), ``design.json`` and ``design.md`` into ``out_dir`` (the summary to ``json_path`` too).

    ``main_job`` is what ``design.json`` says of the main job on the recommended design until it has
    run (default: not run). Returns the files and the summary (:func:`write_summary` rewrites it).
    """
    out_dir = Path(out_dir)
    summary = result.summary()
    summary["main_job"] = main_job or {"status": "not run"}
    files = [write_csv(out_dir / "pareto.csv", pareto_columns(result), fmt="%.17g")]
    written = []
    for r, k in enumerate(result.chosen):
        data = design_problem(result, problem, k, r + 1)
        path = out_dir / "designs" / f"{data['name']}.toml"
        header = (f"# Written by shoulder-ctrl design from {Path(problem.path).name}: chosen design {r + 1} "
                  f"(pareto.csv row {k + 1}){' - the recommended one' if r == 0 else ''}.\n")
        files.append(write_text(path, header + toml_text(data)))
        written.append(str(path.relative_to(out_dir)))
    summary["problem_files"] = written
    summary["figures"] = figures_on()
    summary["workspace_maps"] = []
    if figures_on():
        if result.front:
            files.append(render_figure(draw_front, front_data(result), out_dir / FIGURES[0]))
            files.append(render_figure(draw_geometry, geometry_data(result, problem), out_dir / FIGURES[1]))
        files.append(render_figure(draw_history, history_data(result), out_dir / FIGURES[2]))
        if maps:
            from .workspace import draw_maps, map_data
            for r, k in enumerate(result.chosen):
                ws = design_workspace(result, problem, k, r + 1)
                files.append(render_figure(draw_maps, map_data(ws), out_dir / workspace_figure(r + 1)))
                cone = ws.summary()["cone"]
                summary["workspace_maps"].append({"design": r + 1, "figure": workspace_figure(r + 1),
                                                  "resolution": MAP_RESOLUTION,
                                                  "reachable_fraction": cone["reachable_fraction"],
                                                  "min_dexterity": cone.get("min_dexterity"),
                                                  "min_nearest_singularity": cone.get("min_nearest_singularity")})
        wait_figures()
    files += write_summary(out_dir, summary, json_path=json_path)
    return files, summary


#: the main job's report folder inside the study's --out
MAIN_JOB_FOLDER = "recommended"


def check_main_job_folder(out_dir, main_job: bool = True) -> None:
    """Refuse, before the study, a ``--out`` whose ``recommended/`` the main job could not replace
    (:func:`shoulder_ctrl.report.writers.check_output_folder`); nothing when the main job is off."""
    if main_job:
        check_output_folder(Path(out_dir) / MAIN_JOB_FOLDER, "--out", must_be_report=True)


def write_study(result, problem, out_dir, *, json_path=None, figures: bool = True, main_job: bool = True,
                progress=None, scheduler=None, deploy_build: bool = True):
    """Write the study's files (:func:`shoulder_ctrl.report.design.write_design`), then run the main job on
    the recommended design (design 1) into ``out_dir/recommended``
    (:func:`shoulder_ctrl.design.recommended.run_main_job`) and rewrite ``design.json`` and
    ``design.md`` with its verdict.

    The study's files go into place together before the main job starts (it reads design 1's problem
    file): an interrupt during the main job keeps them, with ``design.json`` saying the main job did not
    finish, and leaves ``recommended/`` as it was.

    Returns
    -------
    MainJobSummary or None
        None when ``main_job`` is False or the front is empty.
    """
    from ..design.recommended import run_main_job
    from .figures import figures_enabled
    from .writers import all_or_nothing
    if not main_job:
        note = {"status": "skipped", "reason": "--no-main-job"}
    elif not result.chosen:
        note = {"status": "not run", "reason": "no design passed the re-check"}
    else:
        note = {"status": "not run", "reason": "interrupted before its end"}
    out_dir = Path(out_dir)
    with figures_enabled(figures), all_or_nothing():
        _, summary = write_design(result, problem, out_dir, json_path=json_path, main_job=note)
    if not main_job or not result.chosen:
        return None
    job = run_main_job(out_dir / summary["problem_files"][0], out_dir / MAIN_JOB_FOLDER, progress=progress,
                       figures=figures, deploy_build=deploy_build, scheduler=scheduler)
    summary["main_job"] = job.summary()
    write_summary(out_dir, summary, json_path=json_path)
    return job
