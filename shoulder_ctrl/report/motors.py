"""The select-motors stage rendered: candidates.csv, selection.json, codesign.csv, figures, its page.

Everything here draws or writes; the numbers come from a :class:`~shoulder_ctrl.motors.SelectionResult`
(and its :class:`~shoulder_ctrl.motors.CodesignResult`).
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..config import safe_stem
from ..motors.checks import CHECKS, FAIL, FEASIBLE, STATUS_NAMES, UNVERIFIED, VERDICTS, candidate_losses, operating_points
from ..motors.decision import rating_ratios
from ..motors.pareto import CodesignResult
from ..motors.selection import SelectionResult
from ..motors.thermal import thermal_transient
from .figures import decimate, figures_on, legend_outside, new_figure, render_figure, wait_figures, wrap_text
from .index import StageReport
from .markdown import markdown_table
from .writers import write_json, write_text

#: the stage's key in summary.json and its section heading
STAGE_NAME, STAGE_TITLE = "select-motors", "Motor and gearhead selection"


def _csvnum(x) -> str:
    x = float(x)
    if np.isnan(x):
        return ""
    return "inf" if x == np.inf else ("-inf" if x == -np.inf else f"{x:.6g}")


def _csvnums(x) -> np.ndarray:
    """:func:`_csvnum` of every element of ``x`` (shape (N,)), as an object array of str (the same text:
    ``"%.6g"`` is ``format(x, ".6g")``)."""
    x = np.asarray(x, float)
    out = np.char.mod("%.6g", np.where(np.isfinite(x), x, 0.0)).astype(object)
    out[np.isnan(x)] = ""
    out[x == np.inf] = "inf"
    out[x == -np.inf] = "-inf"
    return out


def candidates_csv(result: SelectionResult) -> str:
    """Every candidate and check at every joint, worst case over the cycles, as CSV text (the numbers
    formatted a column at a time: 3 x 600 candidates x 40 cells)."""
    cs = result.candidates
    buf = io.StringIO()
    wr = csv.writer(buf)
    # margins as rating / need (>= 1 passes), one definition with the decision's
    head = ["joint", "rank", "motor", "gearhead", "ratio", "mass_kg", "cost", "verdict", "min_rating_need",
            "binding_check", "winding_max_C", "rating_temperature_C"]
    for chk in CHECKS:
        head += [f"{chk}_value", f"{chk}_limit", f"{chk}_rating_need", f"{chk}_status"]
    head += ["reason"]
    wr.writerow(head)
    status_names = np.array(STATUS_NAMES, dtype=object)
    for j, r in enumerate(result.rankings):
        order = np.asarray(r.order, int)
        cols = [_csvnums(cs.mass[order]), _csvnums(cs.cost[order]), _csvnums(rating_ratios(r.min_margin[order])),
                _csvnums(result.checks["winding_max_C"][order, j]),
                _csvnums(result.checks["rating_temperature_C"][order, j])]
        for chk in CHECKS:
            cols += [_csvnums(result.checks[f"{chk}.value"][order, j]), _csvnums(result.checks[f"{chk}.limit"][order, j]),
                     _csvnums(rating_ratios(result.checks[f"{chk}.margin"][order, j])),
                     status_names[result.checks[f"{chk}.status"][order, j].astype(int)]]
        for rank, c in enumerate(order, start=1):
            k = rank - 1
            row = [j + 1, rank, cs.motor_ids[c], cs.gear_ids[c], f"{cs.ratio[c]:g}", cols[0][k], cols[1][k],
                   VERDICTS[int(r.verdict[c])], cols[2][k], result.binding_check(c, j), cols[3][k], cols[4][k]]
            row += [col[k] for col in cols[5:]]
            row.append(result.reason(c, j))
            wr.writerow(row)
    return buf.getvalue()


def codesign_csv(cd: CodesignResult) -> str:
    """The co-design points (one row per candidate, Pareto membership marked) as CSV text."""
    buf = io.StringIO()
    wr = csv.writer(buf)
    wr.writerow(["motor", "gearhead", "ratio", "mass_kg", "cycle_time_s", "torque_scale", "verdict", "pareto",
                 "max_joint_torque_Nm", "max_joint_speed_rad_s", "plans", "elapsed_s", "message"])
    for k, p in enumerate(cd.points):
        wr.writerow([p.motor, p.gearhead, f"{p.ratio:g}", _csvnum(p.mass_kg), _csvnum(p.cycle_time_s),
                     _csvnum(p.torque_scale), VERDICTS[p.verdict] if p.verdict >= 0 else "skipped",
                     k in cd.pareto, _csvnum(p.max_torque[0]), _csvnum(p.max_speed[0]), p.plans,
                     f"{p.elapsed_s:.3f}", p.message])
    return buf.getvalue()


@dataclass(frozen=True)
class ShownDrive:
    """What the operating-point and thermal figures show: the sizing ``result`` whose loads they use,
    each joint's candidate index in it (``columns``) and whose drive it is (``whose``, the figures' title)."""

    result: SelectionResult
    columns: tuple
    whose: str


def shown_drive(result: SelectionResult) -> ShownDrive:
    """The drive the page recommends: the closed-loop pick on its own cycle (on the sizing's cycles when
    the loop ran remotely and kept no artifacts), else the sizing's best per joint."""
    loop = result.closed_loop
    pick = loop.pick if loop is not None else None
    if pick is not None:
        own = (pick.artifacts or {}).get("own_cycle")
        if own is not None:
            return ShownDrive(own.result, tuple(own.columns), "The closed-loop pick's motors, on its own cycle")
        return ShownDrive(result, tuple(int(c) for c in pick.candidates),
                          "The closed-loop pick's motors, on the sizing's cycles")
    whose = f"The sizing's best motors by {result.options.objective}"
    if loop is not None:
        whose += " (no configuration passes in closed loop)"
    return ShownDrive(result, tuple(int(r.order[0]) for r in result.rankings), whose)


def operating_points_data(result: SelectionResult, shown: ShownDrive | None = None) -> dict:
    """The pure data of :func:`draw_operating_points`: ``whose`` (:class:`ShownDrive`) and ``panels``,
    one dict per joint: motor torque (N*m) and speed (rad/s) per cycle, the shown motor's voltage
    limit, rated torque and speed limits. ``shown``: default :func:`shown_drive` of ``result``."""
    shown = shown or shown_drive(result)
    result = shown.result
    cs, opt = result.candidates, result.options
    panels = []
    for j in range(3):
        c = shown.columns[j]
        verdict = VERDICTS[int(result.rankings[j].verdict[c])]
        p = {k: float(v[c]) for k, v in cs.params.items()}
        pts, peak = [], 0.0
        for e in result.evaluations:
            omega, tau = operating_points(e.load, cs, c)
            pts.append((e.cycle.name, np.asarray(tau[:, j], float), np.asarray(omega[:, j], float)))
            peak = max(peak, float(np.abs(tau[:, j]).max()))
        T = float(result.checks["rating_temperature_C"][c, j])
        kf, rf = float(opt.torque_constant_factor(T)), float(opt.resistance_factor(T))
        U = 1.0 if opt.supply_voltage_V is None else opt.supply_voltage_V / p["U_N"]
        voltage = None
        if np.isfinite(p["omega_0"]) and np.isfinite(p["tau_stall"]):
            voltage = (U * p["omega_0"] / kf, U * p["tau_stall"] * kf / rf)
        panels.append({"joint": j + 1, "verdict": verdict, "motor": cs.motor_ids[c], "gear": cs.gear_ids[c],
                       "ratio": float(cs.ratio[c]), "points": pts, "T": T, "voltage": voltage,
                       "xmax": 1.3 * max(peak, p["tau_N"] * kf if np.isfinite(p["tau_N"]) else 0.0, 1e-6),
                       "tau_N": p["tau_N"] * kf, "speed_limit": float(result.checks["motor_speed.limit"][c, j]),
                       "gear_limit": float(result.checks["gear_input_speed.limit"][c, j])})
    return {"whose": shown.whose, "panels": panels}


def draw_operating_points(data: dict):
    """Figure: per joint, motor speed (rad/s) against motor torque (N*m) of every cycle's operating
    points, with the shown motor's (:func:`shown_drive`) voltage limit, rated torque and speed limits;
    a limit beyond the axis is not drawn, its legend entry says "off scale". The legends under the
    panels."""
    from matplotlib.lines import Line2D
    from matplotlib.ticker import MaxNLocator
    fig, axes = new_figure(1, 3, figsize=(15, 5.6), top=0.75, bottom=1.4, wspace=0.85)
    for q in data["panels"]:
        ax = axes[0, q["joint"] - 1]
        for name, tau, omega in q["points"]:
            ax.plot(tau, omega, ".", ms=2, label=f"cycle {name}", rasterized=len(tau) > 5000)
        xmax = q["xmax"]
        speed_scale = None
        if q["voltage"] is not None:
            w0, ts = q["voltage"]
            tt = np.linspace(-xmax, xmax, 50)
            ax.plot(tt, w0 * (1 - tt / ts), "k-", lw=1.2, label=f"voltage limit at {q['T']:.0f} degC")
            ax.plot(tt, -w0 * (1 + tt / ts), "k-", lw=1.2)
            speed_scale = 1.1 * w0
        if np.isfinite(q["tau_N"]):
            for sgn in (-1, 1):
                ax.axvline(sgn * q["tau_N"], color="tab:red", ls="--", lw=1,
                           label=f"nominal (RMS) torque {q['tau_N']:.3g} N*m" if sgn > 0 else None)
        for key, color, ls, text in (("speed_limit", "tab:purple", ":", "max motor speed"),
                                     ("gear_limit", "tab:green", "-.", "max gear input speed")):
            if not np.isfinite(q[key]):
                continue
            if speed_scale is not None and q[key] > speed_scale:     # beyond the voltage limit: named, not drawn
                ax.add_line(Line2D([], [], color=color, ls=ls, lw=1, label=f"{text} {q[key]:.4g} rad/s (off scale)"))
                continue
            for sgn in (-1, 1):
                ax.axhline(sgn * q[key], color=color, ls=ls, lw=1,
                           label=f"{text} {q[key]:.4g} rad/s" if sgn > 0 else None)
        if speed_scale is not None:
            ax.set_ylim(-speed_scale, speed_scale)
        ax.set_xlim(-xmax, xmax)
        ax.xaxis.set_major_locator(MaxNLocator(nbins=6, symmetric=True))    # tick labels that never touch
        ax.set_xlabel("motor torque (N*m)")
        ax.set_ylabel("motor speed (rad/s)")
        ax.set_title(f"joint {q['joint']} ({q['verdict']}): {q['motor']}\n+ {q['gear']} (N = {q['ratio']:g})",
                     fontsize=8)
        ax.grid(True, alpha=0.3)
        legend_outside(ax, "below", gap=0.55, fontsize=7, ncol=2, markerscale=4)
    fig.suptitle(f"{data['whose']}: operating points over each motor's speed-torque limits", fontsize=10)
    return fig


def plot_operating_points(result: SelectionResult):
    """Each joint's motor operating points over the shown motor's speed-torque envelope (a Figure;
    :func:`shown_drive`)."""
    return draw_operating_points(operating_points_data(result))


_THERMAL_PARAMS = ("R", "k_t", "R_th1", "R_th2", "tau_w", "tau_th_m", "J_m", "J_g", "eta")


def thermal_data(result: SelectionResult, shown: ShownDrive | None = None, *, max_steps: int = 200_000) -> dict:
    """The pure data of :func:`draw_thermal`: ``whose`` (:class:`ShownDrive`) and ``panels``, one dict
    per joint: the binned loss (W) of the cycle that heats the shown motor most, its thermal network and
    the number of cycles to simulate. ``shown``: default :func:`shown_drive` of ``result``."""
    shown = shown or shown_drive(result)
    result = shown.result
    cs, opt = result.candidates, result.options
    panels = []
    for j in range(3):
        c = shown.columns[j]
        verdict = VERDICTS[int(result.rankings[j].verdict[c])]
        p = {k: float(v[c]) for k, v in cs.params.items()}
        k = int(result.checks["winding_temperature.cycle"][c, j])
        e = result.evaluations[k]
        q = {"title": f"joint {j + 1} ({verdict}): {cs.motor_ids[c]} + {cs.gear_ids[c]}", "loss": None}
        if all(np.isfinite(p[n]) for n in _THERMAL_PARAMS):
            loss = np.asarray(candidate_losses(e.load, cs, c, opt)[j], float)
            period = e.cycle.period
            n_cycles = int(min(max(math.ceil(5 * p["tau_th_m"] / period), 3), max(max_steps // len(loss), 1)))
            q.update(loss=loss, period=period, net=(p["R_th1"], p["R_th2"], p["tau_w"], p["tau_th_m"]),
                     options=opt, n_cycles=n_cycles, cycle=e.cycle.name, T_max=p["T_max"],
                     steady=float(result.evaluations[k].checks["winding_max_C"][c, j]))
        panels.append(q)
    return {"whose": shown.whose, "panels": panels}


def draw_thermal(data: dict):
    """Figure: per joint, winding and housing temperature (degC) of the shown motor (:func:`shown_drive`)
    from a cold start against time (s) over repeated cycles
    (:func:`~shoulder_ctrl.motors.thermal.thermal_transient`)."""
    fig, axes = new_figure(1, 3, figsize=(15, 5.3), top=0.75, bottom=1.5, wspace=0.85)
    for j, q in enumerate(data["panels"]):
        ax = axes[0, j]
        ax.set_title(q["title"].replace(" + ", "\n+ ", 1), fontsize=8)
        if q["loss"] is None:
            ax.text(0.5, 0.5, "no thermal model:\ncatalogue values missing", ha="center", va="center",
                    transform=ax.transAxes)
            continue
        t, Tw, Th = thermal_transient(q["loss"], q["period"], *q["net"], q["options"], q["n_cycles"])
        t, Tw, Th = decimate(t, Tw, Th)
        ax.plot(t, Tw, lw=1, label="winding")
        ax.plot(t, Th, lw=1, label="housing")
        if np.isfinite(q["T_max"]):
            ax.axhline(q["T_max"], color="tab:red", ls="--", lw=1,
                       label=f"max winding temperature {q['T_max']:.0f} degC")
        if np.isfinite(q["steady"]):
            ax.axhline(q["steady"], color="k", ls=":", lw=1, label=f"periodic steady state max {q['steady']:.1f} degC")
        ax.set_xlabel(wrap_text(f"time t (s): {q['n_cycles']} cycles of {q['cycle']} ({q['period']:.3g} s)", 4.1, 10))
        ax.set_ylabel("temperature (degC)")
        ax.grid(True, alpha=0.3)
        legend_outside(ax, "below", gap=0.75, fontsize=7, ncol=2)
    fig.suptitle(f"{data['whose']}: winding and housing temperatures from a cold start over repeated cycles",
                 fontsize=10)
    return fig


def plot_thermal(result: SelectionResult, *, max_steps: int = 200_000):
    """Winding temperature of each joint's shown motor (:func:`shown_drive`) from a cold start over repeated
    cycles (a Figure)."""
    return draw_thermal(thermal_data(result, max_steps=max_steps))


def pareto_data(cd: CodesignResult) -> dict:
    """The pure data of :func:`draw_pareto`: (mass kg, cycle time s) per verdict and of the front."""
    groups = []
    for verdict in (FEASIBLE, UNVERIFIED):
        pts = [p for p in cd.points if p.verdict == verdict and np.isfinite(p.mass_kg) and np.isfinite(p.cycle_time_s)]
        if pts:
            groups.append((VERDICTS[verdict], "o" if verdict == FEASIBLE else "s",
                           [p.mass_kg for p in pts], [p.cycle_time_s for p in pts]))
    front = [(p.mass_kg, p.cycle_time_s, f"{p.motor}\n+ {p.gearhead}") for p in (cd.points[k] for k in cd.pareto)]
    return {"groups": groups, "front": front}


def draw_pareto(d: dict):
    """Figure: cycle time (s) against drive mass (kg) of the co-design points, the Pareto front in red."""
    fig, axes = new_figure(1, 1, figsize=(9.5, 5), right=1.7)
    ax = axes[0, 0]
    for label, marker, m, tc in d["groups"]:
        ax.plot(m, tc, marker, ls="none", alpha=0.5, label=label)
    if d["front"]:
        m, tc, names = zip(*d["front"])
        ax.plot(m, tc, "r-o", label="Pareto front")
        for x, y, name in d["front"]:
            ax.annotate(name, (x, y), xytext=(4, 4), textcoords="offset points", fontsize=6)
    ax.set_xlabel("mass of 3 motors + 3 gearheads (kg)")
    ax.set_ylabel("fastest repeated cycle passing the checks (s)")
    ax.set_title("Co-design: cycle time against drive mass", fontsize=10)
    ax.grid(True, alpha=0.3)
    legend_outside(ax, fontsize=8)
    return fig


def plot_pareto(cd: CodesignResult):
    """Cycle time vs mass of the co-design points, the Pareto front highlighted (a Figure)."""
    return draw_pareto(pareto_data(cd))


def write_selection(result: SelectionResult, out_dir: str | Path) -> list[Path]:
    """Write candidates.csv (every candidate and check), selection.json and the figures.

    With several cycles also ``candidates_<cycle>.csv`` per cycle; with a co-design
    ``codesign.csv`` and ``pareto.png``. Returns the paths written.
    """
    out = Path(out_dir)
    on = figures_on()
    # the figures first: a figure worker draws them while this process writes the tables
    figures = [render_figure(draw_thermal, thermal_data(result) if on else None, out / "thermal.png"),
               render_figure(draw_operating_points, operating_points_data(result) if on else None,
                             out / "operating_points.png")]
    files = [write_text(out / "candidates.csv", candidates_csv(result)), write_json(out / "selection.json", result.summary())]
    if len(result.evaluations) > 1:
        for k, e in enumerate(result.evaluations):
            safe = safe_stem(e.cycle.name)
            files.append(write_text(out / f"candidates_{safe}.csv", candidates_csv(result.for_cycle(k))))
    files += figures
    if result.closed_loop is not None:
        from .closed_loop import closed_loop_csv
        files.append(write_text(out / "closed_loop.csv", closed_loop_csv(result.closed_loop)))
    if result.codesign is not None:
        files.append(write_text(out / "codesign.csv", codesign_csv(result.codesign)))
        files.append(render_figure(draw_pareto, pareto_data(result.codesign) if on else None, out / "pareto.png"))
    wait_figures()
    return files


def _ratio(x) -> str:
    return "n/a" if x is None else ("inf" if x == math.inf else f"{x:.3g}")


def decision_markdown(result: SelectionResult) -> str:
    """The recommended drive per joint with its four margin verdicts, as a Markdown table.

    Margins are rating / need (dimensionless, ``>= criteria.motor_margin`` passes); mass and cost
    read "unknown" when the catalogue gives none.
    """
    rows = []
    for e, verdicts in zip(result.decision(), result.verdicts or ((),) * 3):
        statuses = {v.name: v.status for v in verdicts}
        cost = ("unknown" if e["cost"] is None else f"{e['cost']:g} {e['cost_currency'] or ''}".strip())
        rows.append([e["joint"], e["motor_id"] or "none feasible", e["gearhead_id"] or "-",
                     "-" if e["ratio"] is None else f"{e['ratio']:g}",
                     "unknown" if e["mass_kg"] is None else f"{e['mass_kg']:.4g}", cost]
                    + [f"{_ratio(e['margins'][k])} ({statuses.get(k, 'n/a')})" for k in e["margins"]]
                    + [e["status"]])
    header = ["joint", "motor", "gearhead", "N", "mass kg", "cost", "peak margin", "RMS margin",
              "thermal margin", "speed margin", "verdict"]
    failed = [v.line() for vs in result.verdicts for v in vs if v.status in ("fail", "warn")]
    text = markdown_table(header, rows)
    text += (f"\n\nMargins are rating / need (>= {result.motor_margin:g} passes, `criteria.motor_margin`): peak torque "
             "rating / peak motor torque, nominal / RMS torque, allowed / computed winding rise, "
             "maximum / peak motor speed.")
    if failed:
        text += "\n\n" + "\n".join(f"- {line}" for line in dict.fromkeys(failed))
    return text


def selection_markdown(result: SelectionResult, top: int = 5, prefix: str = "") -> str:
    """The report section: the decision with its verdicts, per-joint tables, notes, links."""
    loop = []
    if result.closed_loop is not None:
        from .closed_loop import closed_loop_markdown
        loop = [closed_loop_markdown(result.closed_loop), "", f"Side by side: [closed_loop.csv]({prefix}closed_loop.csv).", ""]
    lines = [result.message, "", decision_markdown(result), "", *loop,
             f"{len(result.candidates)} candidates ({len(result.catalog.motors)} motors x "
             f"({len(result.catalog.gearheads)} gearheads{' + direct drive' if result.options.direct_drive else ''})) "
             f"from `{result.catalog.path}`, cycles: "
             + ", ".join(f"{e.cycle.name} ({e.cycle.period:.4g} s)" for e in result.evaluations)
             + f"; objective: {result.options.objective}; {result.backend}, {result.elapsed_s:.2f} s.", ""]
    for j, r in enumerate(result.rankings):
        header, rows = result.table(j, top=top, include_rejected=False)
        lines += [f"**Joint {j + 1}**: {r.n_feasible} feasible, {r.n_unverified} unverified (a check skipped), "
                  f"{r.n_rejected} rejected.", "", markdown_table(header, rows), ""]
        counts = {k: int(np.sum(result.checks[f"{k}.status"][:, j] == FAIL)) for k in CHECKS}
        lines += ["Rejections by check: " + ", ".join(f"{k} {v}" for k, v in counts.items() if v) or "none", ""]
    lines += ["Notes:", ""] + [f"- {n}" for n in result.notes] + [""]
    lines += [f"Every candidate and check: [candidates.csv]({prefix}candidates.csv); "
              f"summary: [selection.json]({prefix}selection.json).", "",
              f"{shown_drive(result).whose} in the figures:", "",
              f"![operating points]({prefix}operating_points.png)", "", f"![thermal]({prefix}thermal.png)"]
    if result.codesign is not None:
        cd = result.codesign
        lines += ["", f"Co-design: {cd.message}.", ""]
        lines += [markdown_table(["motor", "gearhead", "N", "mass kg (x3)", "cycle s", "torque scale", "verdict"],
                                 [[cd.points[k].motor, cd.points[k].gearhead, cd.points[k].ratio, cd.points[k].mass_kg,
                                   cd.points[k].cycle_time_s, cd.points[k].torque_scale,
                                   VERDICTS[cd.points[k].verdict]] for k in cd.pareto])]
        lines += ["", f"![Pareto front]({prefix}pareto.png) ([codesign.csv]({prefix}codesign.csv))"]
    return "\n".join(lines)


def selection_report(result: SelectionResult, out_dir: str | Path) -> StageReport:
    """The main job's select-motors section: files into ``out_dir/motors``, the page, the summary."""
    files = write_selection(result, Path(out_dir) / "motors")
    verdicts = tuple(v for vs in result.verdicts for v in vs)      # per joint, the rule names the joint
    if result.closed_loop is not None:
        verdicts += (result.closed_loop.verdict(),)
    return StageReport(STAGE_NAME, STAGE_TITLE, result.summary(), selection_markdown(result, prefix="motors/"),
                       bool(result.success), tuple(files), verdicts=verdicts)


def selection_failure(exc: Exception) -> StageReport:
    """The select-motors section of a study that could not run (bad settings, planner failure)."""
    return StageReport(STAGE_NAME, STAGE_TITLE, {"success": False, "message": str(exc)}, f"**Failed:** {exc}", False)
