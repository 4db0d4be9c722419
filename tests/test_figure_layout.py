"""Figures an engineer trusts (issue 19, item 7): every figure of the main job, rendered from the
data the main job hands to its drawing functions, checked with matplotlib's bounding boxes.

The main job runs once in-process on the paper's problem with its drawing intercepted
(:func:`shoulder_ctrl.report.figures.render_figure` records ``(draw, data)`` instead of drawing),
so each test draws exactly the Figure the report would hold. Figures the paper's problem does
not produce (the speed-torque envelope, the co-design front, the torque-rate trade-off) are drawn
from data derived from the same run. Each Figure is checked for:

* no legend (nor a free text inside an axes) over plotted data: no data vertex, line segment,
  marker, bar or scatter point of any axes inside its box;
* no text outside the canvas: titles, axis labels, tick labels, legends, texts;
* no two texts overlapping (titles, labels, tick labels, legends, texts);
* every drawn line visible inside its axes (a limit drawn off scale is a defect: note it instead);

and, figure by figure, that titles say what the axes show, the error plots show the tracking
criterion of ``criteria_for(problem)``, and the plan's torque figure draws the problem's limit
and the planner's budget, each named so.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest

from conftest import PAPER_PROBLEM

pytest.importorskip("matplotlib")

#: every figure the main job writes for the paper's problem (relative to the report folder)
MAIN_JOB_FIGURES = (
    "fig4_joint_rates.png", "fig5_torques.png", "fig6_inertia.png",
    "plan_torque.png", "plan_speed.png",
    "motors/thermal.png", "motors/operating_points.png",
    "tune_bode.png", "tune_step.png", "tune_poles.png", "tune_inertia.png", "tune_verify.png",
    *(f"sim_{kind}_{fig}.png" for kind in ("pd_feedforward", "computed_torque", "qp_computed_torque")
      for fig in ("tracking", "error", "torque")),
)
#: figures drawn from data derived from the run (the paper's problem does not produce them)
DERIVED_FIGURES = ("plan_torque_envelope.png", "plan_torque_speed.png", "motors/pareto.png", "tradeoff.png")

#: the stage renderers that draw through render_figure
RENDERER_MODULES = ("analysis", "timing", "tuning", "simulation", "motors")


# ----------------------------------------------------------------------------- bounding-box checks
def _overlap(a, b, tol: float = -1.5) -> bool:
    """Whether two display Bboxes come closer than ``-tol`` pixels (share more than ``tol`` pixels) in
    both directions: texts that touch do not read apart."""
    return min(a.x1, b.x1) - max(a.x0, b.x0) > tol and min(a.y1, b.y1) - max(a.y0, b.y0) > tol


def _inside(inner, outer, tol: float = 1.0) -> bool:
    return (inner.x0 >= outer.x0 - tol and inner.y0 >= outer.y0 - tol and inner.x1 <= outer.x1 + tol
            and inner.y1 <= outer.y1 + tol)


def _describe(t) -> str:
    return repr(t.get_text()[:60])


def _drawn_ticks(axis):
    """The tick labels the axis draws: those of the ticks inside its view interval."""
    lo, hi = sorted(axis.get_view_interval())
    span = (hi - lo) or 1.0
    out = []
    for tick in axis.get_major_ticks() + axis.get_minor_ticks():
        loc = tick.get_loc()
        if loc is None or not (lo - 1e-9 * span <= loc <= hi + 1e-9 * span):
            continue
        for label in (tick.label1, tick.label2):
            if label.get_visible() and label.get_text():
                out.append(label)
    return out


def figure_texts(fig, renderer) -> list[tuple[str, object, object, int | None]]:
    """Every text the figure draws: ``(description, bbox in display pixels, artist, index of the axes
    it belongs to or None)``; a legend counts as one box (its own texts are inside it)."""
    items = []

    def add(kind, t):
        if t is not None and t.get_visible() and t.get_text().strip():
            owner = int(kind.split()[1]) if kind.startswith("axes ") else None
            items.append((f"{kind} {_describe(t)}", t.get_window_extent(renderer), t, owner))

    if fig._suptitle is not None:
        add("suptitle", fig._suptitle)
    for t in fig.texts:
        if t is not fig._suptitle:
            add("figure text", t)
    for k, ax in enumerate(fig.axes):
        if not ax.get_visible() or not ax.axison:
            continue
        for t in (ax.title, ax._left_title, ax._right_title):
            add(f"axes {k} title", t)
        add(f"axes {k} x label", ax.xaxis.label)
        add(f"axes {k} y label", ax.yaxis.label)
        add(f"axes {k} x offset", ax.xaxis.get_offset_text())
        add(f"axes {k} y offset", ax.yaxis.get_offset_text())
        for t in _drawn_ticks(ax.xaxis):
            add(f"axes {k} x tick", t)
        for t in _drawn_ticks(ax.yaxis):
            add(f"axes {k} y tick", t)
        for t in ax.texts:
            add(f"axes {k} text", t)
    for k, ax in enumerate(fig.axes):
        if ax.get_legend() is not None and ax.get_legend().get_visible():
            items.append((f"legend of axes {k}", ax.get_legend().get_window_extent(renderer), ax.get_legend(), k))
    for k, leg in enumerate(fig.legends):
        items.append((f"figure legend {k}", leg.get_window_extent(renderer), leg, None))
    return items


def _line_runs(line):
    """Display coordinates of a Line2D's finite points, split where the data has gaps: list of (M, 2)."""
    xy = np.asarray(line.get_xydata(), float)
    if xy.size == 0:
        return []
    with np.errstate(all="ignore"):
        disp = line.get_transform().transform(xy)
    ok = np.isfinite(disp).all(axis=1)
    runs, start = [], None
    for i, good in enumerate(np.r_[ok, False]):
        if good and start is None:
            start = i
        elif not good and start is not None:
            runs.append(disp[start:i])
            start = None
    return runs


def _line_hits(line, box) -> bool:
    """Whether the drawn line (segments and markers) passes through the display Bbox ``box``."""
    from matplotlib.path import Path as MPath
    has_segments = line.get_linestyle() not in ("None", "none", " ", "")
    has_markers = line.get_marker() not in (None, "None", "none", " ", "")
    for run in _line_runs(line):
        inside = ((run[:, 0] > box.x0) & (run[:, 0] < box.x1) & (run[:, 1] > box.y0) & (run[:, 1] < box.y1))
        if (has_markers or has_segments) and inside.any():
            return True
        if has_segments and len(run) > 1 and MPath(run).intersects_bbox(box, filled=False):
            return True
    return False


def data_hits(ax, box, renderer) -> list[str]:
    """What of the axes' plotted data lies inside the display Bbox ``box`` (clipped to the axes)."""
    from matplotlib.transforms import Bbox
    region = Bbox.intersection(box, ax.bbox)
    if region is None or region.width <= 0.5 or region.height <= 0.5:
        return []
    hits = []
    for line in ax.get_lines():
        if line.get_visible() and _line_hits(line, region):
            hits.append(f"line {line.get_label()!r}")
    for coll in ax.collections:
        if not coll.get_visible():
            continue
        offsets = np.asarray(coll.get_offsets(), float)
        if offsets.size:
            pts = coll.get_offset_transform().transform(offsets)
            inside = ((pts[:, 0] > region.x0) & (pts[:, 0] < region.x1) & (pts[:, 1] > region.y0)
                      & (pts[:, 1] < region.y1))
            if inside.any():
                hits.append(f"{int(inside.sum())} points of collection {coll.get_label()!r}")
    for patch in ax.patches:
        if patch.get_visible() and _overlap(patch.get_window_extent(renderer), region, 0.5):
            hits.append(f"patch {patch.get_label()!r}")
    return hits


def layout_problems(fig) -> list[str]:
    """Every layout defect of ``fig`` (empty when it is sound), each as one readable line."""
    from matplotlib.text import Annotation
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    canvas = fig.bbox
    problems = []
    texts = figure_texts(fig, renderer)
    panels = [(k, ax) for k, ax in enumerate(fig.axes) if ax.get_visible() and ax.axison]
    for name, box, _, owner in texts:
        if not _inside(box, canvas):
            problems.append(f"{name} leaves the canvas: {box.bounds} outside {canvas.bounds}")
        for k, ax in panels:                 # nothing of one panel (or of the figure) on another's plot area
            if k != owner and _overlap(box, ax.bbox, 0.5):
                problems.append(f"{name} lies on the plot area of axes {k}")
    for i in range(len(texts)):
        for j in range(i + 1, len(texts)):
            if _overlap(texts[i][1], texts[j][1]):
                problems.append(f"{texts[i][0]} overlaps {texts[j][0]}")
    from matplotlib.legend import Legend
    for name, box, artist, _ in texts:
        covers = isinstance(artist, Legend) or (name.startswith("axes") and " text " in name
                                                 and not isinstance(artist, Annotation))
        if not covers:
            continue
        for k, ax in enumerate(fig.axes):
            for hit in data_hits(ax, box, renderer):
                problems.append(f"{name} covers {hit} of axes {k}")
    for k, ax in enumerate(fig.axes):
        for line in ax.get_lines():
            runs = _line_runs(line)
            if line.get_visible() and runs and not _line_hits(line, ax.bbox.expanded(1.001, 1.001)):
                problems.append(f"line {line.get_label()!r} of axes {k} is drawn outside its axes "
                                f"(x {ax.get_xlim()}, y {ax.get_ylim()})")
    return problems


def test_the_checks_find_the_defects_issue_19_reported():
    """Each check fails on a figure with the defect (so a passing figure means something): a legend
    over a peak, a title cut at the canvas, a limit drawn beyond its axis, a text on a limit line,
    two labels on each other."""
    import matplotlib.pyplot as plt
    from shoulder_ctrl.report.figures import legend_outside, new_figure
    t = np.linspace(0, 5, 500)
    cases = {}
    fig, ax = new_figure()                                    # fig4: the legend over the peak near t = 4.9 s
    ax[0, 0].plot(t, 4 * np.sin(2 * np.pi * t / 1.05 - 0.2), label="joint 2")
    ax[0, 0].legend(loc="upper right")
    cases["legend"] = (fig, "legend of axes 0 covers line 'joint 2'")
    fig, ax = new_figure()                                    # the title cut at "...against the limi"
    ax[0, 0].plot(t, t)
    ax[0, 0].set_title("sim_qp_computed_torque (qp_computed_torque): commanded and delivered joint torques "
                       "against the limits", fontsize=10)
    cases["title"] = (fig, "title 'sim_qp_computed_torque")
    fig, ax = new_figure()                                    # a speed limit named beyond the axis
    ax[0, 0].plot(t, 600 * np.sin(t))
    ax[0, 0].set_ylim(-660, 660)
    ax[0, 0].axhline(1047, label="max motor speed 1047 rad/s")
    cases["off scale"] = (fig, "line 'max motor speed 1047 rad/s' of axes 0 is drawn outside")
    fig, ax = new_figure()                                    # the clipping text on the -0.3 N*m limit line
    ax[0, 0].plot(t, 0.2 * np.sin(t))
    ax[0, 0].axhline(-0.3, label="limit")
    ax[0, 0].set_ylim(-0.33, 0.33)
    ax[0, 0].text(0.01, 0.04, "max |tau_cmd - tau| = 0 N*m", transform=ax[0, 0].transAxes, fontsize=7)
    cases["text"] = (fig, "text 'max |tau_cmd - tau| = 0 N*m' covers line 'limit'")
    fig, ax = new_figure(2, 1, hspace=0.1)                    # an x label on the next panel's title
    for a in ax[:, 0]:
        a.plot(t, t)
        a.set(title="offset at home, nominal", xlabel="time t (s)")
    cases["labels"] = (fig, "axes 0 x label 'time t (s)' lies on the plot area of axes 1")
    try:
        for name, (fig, expected) in cases.items():
            found = layout_problems(fig)
            assert any(expected in p for p in found), (name, found)
    finally:
        for fig, _ in cases.values():
            plt.close(fig)


# ----------------------------------------------------------------------------- the main job's figures
def record_main_job(out: Path) -> dict:
    """Run the main job on the paper's problem into ``out`` with its drawings recorded, not drawn:
    ``{"drawings": {name relative to the report folder: (draw, data)}, "run": RunResult, "out": out,
    "problem": Problem}``."""
    import importlib

    from shoulder_ctrl import pipeline
    from shoulder_ctrl.problem import load_problem
    from shoulder_ctrl.report import figures as F
    drawings = {}

    def record(draw, data, path):
        path = Path(path)
        drawings[f"{path.parent.name}/{path.name}" if path.parent.name == "motors" else path.name] = (draw, data)
        return path

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(F, "WORKERS", 0)                      # no worker process: nothing is drawn anyway
        for name in RENDERER_MODULES:
            mp.setattr(importlib.import_module(f"shoulder_ctrl.report.{name}"), "render_figure", record)
        run = pipeline.run(PAPER_PROBLEM, out)
    return {"drawings": drawings, "run": run, "out": Path(out), "problem": load_problem(PAPER_PROBLEM)}


@pytest.fixture(scope="module")
def main_job(tmp_path_factory):
    """:func:`record_main_job` once for this file."""
    return record_main_job(tmp_path_factory.mktemp("layout") / "report")


def _draw(main_job, name):
    draw, data = main_job["drawings"][name]
    return draw(data)


def test_every_figure_of_the_main_job_is_recorded(main_job):
    """The list this file checks is the list the report links: nothing drawn escapes the checks."""
    linked = sorted(f"{f.parent.name}/{f.name}" if f.parent.name == "motors" else f.name
                    for s in main_job["run"].stages for f in map(Path, s.files) if f.suffix == ".png")
    assert linked == sorted(MAIN_JOB_FIGURES)
    assert sorted(main_job["drawings"]) == sorted(MAIN_JOB_FIGURES)


@pytest.mark.parametrize("name", MAIN_JOB_FIGURES)
def test_main_job_figure_layout(main_job, name):
    import matplotlib.pyplot as plt
    fig = _draw(main_job, name)
    try:
        assert layout_problems(fig) == []
    finally:
        plt.close(fig)


# ----------------------------------------------------------------------------- derived figures
def _derived(main_job, name):
    """Draw one of :data:`DERIVED_FIGURES` from the run's own data."""
    from shoulder_ctrl.report import motors, timing
    d = main_job["drawings"]
    torque = d["plan_torque.png"][1]
    speed = d["plan_speed.png"][1]
    if name == "plan_torque_envelope.png":      # the torque figure with a speed-torque envelope per joint
        env = dict(torque)
        series = []
        for (t, tau), (ts, w) in zip(torque["series"], speed["series"]):
            avail = torque["limit"].max() * (1.2 - 0.5 * np.abs(np.interp(t, ts, w)) / np.abs(w).max())
            series.append((t, tau, avail))
        env["series"] = series
        return timing.draw_limit_figure(env)
    if name == "plan_torque_speed.png":
        panels = []
        for j, ((t, tau), (ts, w)) in enumerate(zip(torque["series"], speed["series"])):
            wmax = speed["limit"][j]
            ws = np.linspace(-wmax, wmax, 201)
            top = np.minimum(torque["limit"][j], 1.3 * torque["limit"][j] * (1 - np.abs(ws) / (1.5 * wmax)))
            panels.append({"path": (np.interp(t, ts, w), tau), "limit": (np.r_[ws, ws[::-1], ws[:1]],
                                                                        np.r_[top, -top[::-1], top[:1]]),
                           "motor": (ws, 1.3 * torque["limit"][j] * (1 - np.abs(ws) / (1.5 * wmax)))})
        return timing.draw_envelope_figure({"panels": panels, "method": "topp"})
    if name == "motors/pareto.png":
        ops = d["motors/operating_points.png"][1]["panels"]
        names = [f"{q['motor']}\n+ {q['gear']}" for q in ops]
        rng = np.random.default_rng(3)
        mass = np.sort(rng.uniform(0.3, 1.4, 40))
        cycle = 0.45 + 0.25 / mass + rng.uniform(0, 0.2, 40)
        front = [(m, c, names[k % len(names)]) for k, (m, c) in enumerate(zip(mass[::8], np.sort(cycle)[::-8]))]
        return motors.draw_pareto({"groups": [("feasible", "o", mass[::2], cycle[::2]),
                                              ("unverified", "s", mass[1::2], cycle[1::2])], "front": front})
    if name == "tradeoff.png":
        rates = np.array([2.0, 5.0, 10.0, 20.0, 50.0, np.inf])
        return timing.draw_tradeoff({"rates": rates, "durations": 0.57 + 0.3 / rates, "baseline_s": 0.5706,
                                     "headroom": 0.8})
    raise KeyError(name)


@pytest.mark.parametrize("name", DERIVED_FIGURES)
def test_derived_figure_layout(main_job, name):
    import matplotlib.pyplot as plt
    fig = _derived(main_job, name)
    try:
        assert layout_problems(fig) == []
    finally:
        plt.close(fig)


# ----------------------------------------------------------------------------- the workspace command's figures
#: the figures of ``shoulder-ctrl workspace`` (issue 22 item 3) on the paper's problem, and its maps with
#: unreachable cells (the paper's cone has none) and a single slice
WORKSPACE_FIGURES = ("workspace_maps.png", "workspace_curves.png", "workspace_maps_unreachable.png",
                     "workspace_maps_one_slice.png")


@pytest.fixture(scope="module")
def workspace_drawings(tmp_path_factory):
    """The workspace report's drawings on the paper's problem, recorded as the main job's are."""
    from shoulder_ctrl.problem import load_problem
    from shoulder_ctrl.report import workspace as RW
    from shoulder_ctrl.workspace import workspace, workspace_settings
    prob = load_problem(PAPER_PROBLEM)
    drawings = {}

    def record(draw, data, path):
        drawings[Path(path).name] = (draw, data)
        return Path(path)

    result = workspace(prob, workspace_settings(prob, resolution=8, max_tilt=1.0, min_link_angle=0.3))
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(RW, "render_figure", record)
        RW.write_outputs(result, tmp_path_factory.mktemp("workspace"))
    maps = drawings["workspace_maps.png"][1]
    holes = dict(maps, slices=[dict(s, unreachable=s["unreachable"] | (np.arange(s["unreachable"].shape[0]) >= 5)[:, None])
                               for s in maps["slices"]])
    drawings["workspace_maps_unreachable.png"] = (RW.draw_maps, holes)
    drawings["workspace_maps_one_slice.png"] = (RW.draw_maps, dict(maps, slices=maps["slices"][1:2]))
    return drawings


@pytest.mark.parametrize("name", WORKSPACE_FIGURES)
def test_workspace_figure_layout(workspace_drawings, name):
    import matplotlib.pyplot as plt
    draw, data = workspace_drawings[name]
    fig = draw(data)
    try:
        assert layout_problems(fig) == []
        if name.startswith("workspace_maps"):
            labels = [t.get_text() for leg in fig.legends for t in leg.get_texts()]
            assert any("links closer than min_link_angle = 0.3 rad" in t for t in labels), labels
            assert any(t.startswith("unreachable") for t in labels) == (name == "workspace_maps_unreachable.png")
    finally:
        plt.close(fig)


# ----------------------------------------------------------------------------- what the figures say
def _lines_labelled(fig, pattern):
    return [(ax, line) for ax in fig.axes for line in ax.get_lines() if re.search(pattern, line.get_label())]


@pytest.mark.parametrize("kind", ("pd_feedforward", "computed_torque", "qp_computed_torque"))
def test_error_figure_shows_the_tracking_criterion(main_job, kind):
    """The orientation-error axis holds the criterion the decision judges, from criteria_for(problem),
    and a range that shows it and the error's bulk (not 1e-12 deg)."""
    import matplotlib.pyplot as plt
    from shoulder_ctrl.criteria import criteria_for
    threshold = criteria_for(main_job["problem"])["max_tracking_error_deg"]
    fig = _draw(main_job, f"sim_{kind}_error.png")
    try:
        found = _lines_labelled(fig, "max_tracking_error_deg")
        assert len(found) == 1, [l.get_label() for ax in fig.axes for l in ax.get_lines()]
        ax, line = found[0]
        assert np.allclose(line.get_ydata(), threshold)
        lo, hi = ax.get_ylim()
        assert ax.get_yscale() == "log" and lo < threshold < hi
        assert hi / lo <= 1e5, (lo, hi)                  # five decades at most: the 0.01-1 deg band is readable
        _, e = main_job["drawings"][f"sim_{kind}_error.png"][1]["error"]
        inside = (e >= lo) & (e <= hi)
        assert inside.mean() > 0.95                      # the error's bulk is on the axis
    finally:
        plt.close(fig)


def test_plan_torque_figure_names_limit_and_budget(main_job):
    """The smooth plan uses a budget (torque_headroom x the planned drive's max_torque): both lines, each named."""
    import matplotlib.pyplot as plt
    plan = next(s for s in main_job["run"].stages if s.name == "plan")
    headroom = plan.summary["details"]["torque_headroom"]
    # the plan's limits are its budget, headroom x the planned drive's max_torque (the pick's)
    limit = np.asarray(plan.summary["limits"]["max_torque"], float) / headroom
    assert headroom < 1
    fig = _draw(main_job, "plan_torque.png")
    try:
        for j, ax in enumerate(fig.axes[:3]):
            labels = {line.get_label(): line for line in ax.get_lines()}
            lim = [v for k, v in labels.items() if k.startswith("limit max_torque")]
            bud = [v for k, v in labels.items() if k.startswith("torque budget")]
            assert len(lim) == 1 and len(bud) == 1, list(labels)
            assert np.isclose(lim[0].get_ydata()[0], limit[j], rtol=1e-12)
            assert np.isclose(bud[0].get_ydata()[0], headroom * limit[j], rtol=1e-12)
            assert f"+-{limit[j]:.4g} N*m" in lim[0].get_label()
            assert f"+-{headroom * limit[j]:.4g} N*m\n({headroom:g} x max_torque)" in bud[0].get_label()
    finally:
        plt.close(fig)


def test_verification_titles_match_axes(main_job):
    """A panel titled 'task-space error' has an Euler-angle axis, the others a joint axis."""
    import matplotlib.pyplot as plt
    fig = _draw(main_job, "tune_verify.png")
    try:
        panels = [ax for ax in fig.axes if ax.axison and ax.get_title()]
        assert panels
        for ax in panels:
            task = "task-space" in ax.get_title()
            ylabel = ax.get_ylabel()
            assert ("Euler" in ylabel) == task and ("joint" in ylabel) != task, (ax.get_title(), ylabel)
    finally:
        plt.close(fig)


def test_operating_points_notes_limits_off_scale(main_job):
    """A speed limit beyond the axis is not drawn there: its legend entry says it is off scale."""
    import matplotlib.pyplot as plt
    panels = main_job["drawings"]["motors/operating_points.png"][1]["panels"]
    fig = _draw(main_job, "motors/operating_points.png")
    try:
        for q, ax in zip(panels, fig.axes):
            lo, hi = ax.get_ylim()
            texts = [t.get_text() for t in ax.get_legend().get_texts()]
            for key in ("speed_limit", "gear_limit"):
                value = q[key]
                if not math.isfinite(value):
                    continue
                entry = [t for t in texts if f"{value:.4g} rad/s" in t]
                assert len(entry) == 1, texts
                assert ("off scale" in entry[0]) == (value > max(abs(lo), abs(hi))), (entry, lo, hi)
    finally:
        plt.close(fig)


def test_motor_figures_show_the_recommended_drive(main_job):
    """The operating-point and thermal figures show the closed-loop pick (the drive the decision names),
    each joint's motor and gearhead, on the pick's own cycle (its duration, not the sizing's plan's)."""
    sel = next(s for s in main_job["run"].stages if s.name == "select-motors").summary["closed_loop"]
    pick = sel["candidates"][sel["selected"] - 1]
    ops = main_job["drawings"]["motors/operating_points.png"][1]
    thermal = main_job["drawings"]["motors/thermal.png"][1]
    assert ops["whose"] == thermal["whose"] == "The closed-loop pick's motors, on its own cycle"
    for j in range(3):
        q, t = ops["panels"][j], thermal["panels"][j]
        assert pick["labels"][j].startswith(f"{q['motor']} + {q['gear']} (N = ")
        assert t["title"].endswith(f"{q['motor']} + {q['gear']}")
        assert [name for name, *_ in q["points"]] == ["own cycle"]
        assert t["period"] == pytest.approx(pick["cycle_s"], rel=1e-9)
    # and the picture is not the sizing's best (which fails in closed loop on this problem)
    first = sel["candidates"][0]
    assert first["status"] == "fail" and first["labels"] != pick["labels"]


def test_encoder_chatter_note_is_the_measured_chatter(main_job):
    """The simulation section states the PD torque's swing at standstill (measured) and the step of one
    encoder count differenced at the control rate times kd: the stated swing is the one in the PD run's
    CSV, and never more than one count's step (kp times a count, ~4 % of it, aside)."""
    sim = next(s for s in main_job["run"].stages if s.name == "simulate")
    m = re.search(r"torque swings by \+-([0-9.eE+/-]+) N\*m about its mean \(measured\): one encoder count at the "
                  r"joint .*? times kd = \S+ N\*m\*s/rad gives ([0-9.eE+/-]+) N\*m", sim.markdown)
    assert m, sim.markdown[:3000]
    stated = max(float(x) for x in m.group(1).split("/"))
    step = max(float(x) for x in m.group(2).split("/"))
    import csv
    with open(main_job["out"] / "sim_pd_feedforward.csv") as fh:
        rows = list(csv.DictReader(fh))
    t = np.array([float(r["t"]) for r in rows])
    rest = t > sim.summary["runs"]["pd_feedforward"]["settings"]["duration"] - 0.3
    cols = [k for k in rows[0] if re.fullmatch(r"tau_cmd_?\d", k)]
    assert len(cols) == 3, list(rows[0])
    half_range = []
    for k in cols:
        tau = np.array([float(r[k]) for r in rows])[rest]
        half_range.append((tau.max() - tau.min()) / 2)
    assert max(half_range) == pytest.approx(stated, rel=2e-3)        # the note's figure is the run's (3 digits)
    assert max(half_range) <= 1.1 * step                              # at most one count's step
