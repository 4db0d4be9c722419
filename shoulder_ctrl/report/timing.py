"""The plan stage's page and files: samples (CSV), summary and knots (JSON), and figures of the
joint torques and rates against their limits (and the speed-torque envelope, when there is one).

Also the file export of a single timed trajectory (:func:`write_trajectory_csv`,
:func:`write_trajectory_json`), from the pure data of :mod:`shoulder_ctrl.trajectory`.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ..trajectory import with_units
from .figures import decimate, figures_on, legend_outside, new_figure, render_figure, wait_figures
from .index import StageReport
from .markdown import markdown_table
from .writers import write_csv, write_json

if TYPE_CHECKING:
    from ..errors import InfeasibleError
    from ..timing import TimingResult
    from ..trajectory import Trajectory

TITLE = "Time-optimal trajectory under the motors' limits"


#: printf format of the trajectory files' numbers: 17 significant digits read back as the same doubles
FULL_PRECISION = "%.17g"


def write_trajectory_csv(traj: Trajectory, path, model, *, rate: float = 1000.0) -> Path:
    """Write t, psi, dpsi, ddpsi, theta, dtheta, ddtheta, tau_ff of ``traj`` sampled at ``rate`` Hz
    (times :meth:`~shoulder_ctrl.trajectory.Trajectory.time_grid`, full precision, units in the header).

    Parameters
    ----------
    traj : Trajectory
    path : path-like
        The CSV file.
    model : ShoulderModel
        Evaluates the joint quantities and the feed-forward torque (see :meth:`Trajectory.evaluate`).
    rate : float
        Sampling rate, Hz.
    """
    return write_csv(Path(path), with_units(traj.evaluate(model, rate=rate).columns()), fmt=FULL_PRECISION)


def write_trajectory_json(traj: Trajectory, path) -> Path:
    """Write :meth:`Trajectory.to_dict` of ``traj`` (read back by :func:`shoulder_ctrl.trajectory.trajectory_from_dict`)."""
    return write_json(Path(path), traj.to_dict())


EXPORT_JOINTS = ("joint1", "joint2", "joint3")


def export_columns(smp) -> dict[str, np.ndarray]:
    """The control-rate export of :class:`~shoulder_ctrl.trajectory.TrajectorySamples`: columns t (s),
    theta1..3 (rad), dtheta1..3 (rad/s), ddtheta1..3 (rad/s^2), tau_ff1..3 (N*m), each shape (N,)
    (named without units; the CSV header adds them, :func:`~shoulder_ctrl.trajectory.with_units`)."""
    cols = {"t": smp.t}
    for name in ("theta", "dtheta", "ddtheta", "tau_ff"):
        for j in range(3):
            cols[f"{name}{j + 1}"] = getattr(smp, name)[:, j]
    return cols


def time_from_start(k: int, t: float, rate: float) -> tuple[dict, bool]:
    """``builtin_interfaces/Duration`` {sec, nanosec} of sample ``k`` at time ``t`` (s), and whether it is exact.

    On the grid (``t`` is the double k / rate) the nanoseconds are k 10^9 / rate in integer
    arithmetic (``rate`` as the exact rational its double is): exact when rate divides k 10^9
    (every k when 10^9 / rate is whole: 1, 2, 4, 5, 8, 10, ..., 1000, 2000, 10000 Hz ...), else
    rounded to the nearest nanosecond; off the grid (the end T) the nearest nanosecond of T.
    """
    from fractions import Fraction
    on_grid = t == k / float(rate)
    ns = Fraction(k * 10**9) / Fraction(float(rate)) if on_grid else Fraction(float(t)) * 10**9
    whole = round(ns)
    sec, nsec = divmod(int(whole), 10**9)
    return {"sec": sec, "nanosec": nsec}, ns == whole


def joint_trajectory(smp, joint_names=EXPORT_JOINTS, *, rate: float) -> dict:
    """The samples in the layout of ROS 2 ``trajectory_msgs/JointTrajectory`` (a dict).

    ``joint_names`` and ``points``: one per sample with positions (rad), velocities (rad/s),
    accelerations (rad/s^2), effort (N*m, the feed-forward torque), each a list of 3 (full double
    precision in JSON), and ``time_from_start`` as {sec, nanosec} (builtin_interfaces/Duration,
    :func:`time_from_start` at ``rate`` Hz). ``header`` is left empty (stamp 0, frame_id "").
    """
    points = []
    for i, t in enumerate(smp.t):
        points.append({"positions": smp.theta[i].tolist(), "velocities": smp.dtheta[i].tolist(),
                       "accelerations": smp.ddtheta[i].tolist(), "effort": smp.tau_ff[i].tolist(),
                       "time_from_start": time_from_start(i, float(t), rate)[0]})
    return {"header": {"stamp": {"sec": 0, "nanosec": 0}, "frame_id": ""}, "joint_names": list(joint_names),
            "points": points}


def write_export(traj: Trajectory, model, out_dir, *, rate: float, prefix: str = "trajectory") -> list[Path]:
    """Write ``<prefix>.csv`` (:func:`export_columns`, units in the header, 17 significant digits) and
    ``<prefix>_joint_trajectory.json`` (:func:`joint_trajectory`) of ``traj`` sampled at ``rate`` Hz
    (:meth:`~shoulder_ctrl.trajectory.Trajectory.time_grid`) into ``out_dir``; returns the files."""
    smp = traj.evaluate(model, rate=rate)
    out_dir = Path(out_dir)
    return [write_csv(out_dir / f"{prefix}.csv", with_units(export_columns(smp)), fmt=FULL_PRECISION),
            write_json(out_dir / f"{prefix}_joint_trajectory.json", joint_trajectory(smp, rate=rate))]


def tradeoff_figure(rates, durations, baseline_s, file, *, headroom: float = 1.0) -> Path:
    """Duration against torque-rate limit (np.inf drawn as a line), the torque-only (topp) optimum as
    a line, into the PNG ``file`` (:func:`draw_tradeoff`). ``rates`` (N*m/s) and ``durations`` (s):
    shape (N,)."""
    d = {"rates": np.asarray(rates, float), "durations": np.asarray(durations, float),
         "baseline_s": float(baseline_s), "headroom": float(headroom)}
    return render_figure(draw_tradeoff, d, Path(file))


def draw_tradeoff(d: dict):
    """Figure: smooth plan's duration (s) against its torque-rate limit (N*m/s), the legend beside it."""
    from matplotlib.ticker import LogLocator
    rates, durations, headroom = d["rates"], d["durations"], d["headroom"]
    finite = np.isfinite(rates)
    fig, ax = new_figure(figsize=(10, 3.2), right=2.9)
    a = ax[0, 0]
    a.semilogx(rates[finite], durations[finite], "o-",
               label=f"smooth, torque budget\n{headroom:g} x max_torque")
    if (~finite).any():
        a.axhline(durations[~finite][0], color="C1", ls=":", label="smooth, no torque-rate limit")
    a.axhline(d["baseline_s"], color="k", ls="--", lw=0.8, label="topp (torque-only) optimum")
    a.xaxis.set_minor_locator(LogLocator(subs=(2.0, 5.0)))     # labels 2 and 5 per decade: never touching
    a.set_xlabel("torque-rate limit max_torque_rate (N*m/s)")
    a.set_ylabel("trajectory duration T (s)")
    a.set_title("Duration of the smooth plan against the torque-rate limit", fontsize=10)
    a.grid(alpha=0.3, which="both")
    legend_outside(a, fontsize=8)
    return fig


def write_outputs(result: TimingResult, model, out_dir, *, rate: float = 1000.0, prefix: str = "plan",
                  actuators=None) -> list[Path]:
    """Write ``<prefix>.csv`` (samples at ``rate`` Hz), ``<prefix>.json`` (summary and the
    trajectory's knots) and figures of torque and speed against their limits into ``out_dir``.

    ``actuators`` (the problem's, optional) give the limits the figures draw; the plan's own
    torque limit, when smaller (``[timing] torque_headroom`` < 1), is drawn as its budget.
    Returns the list of files written.
    """
    out_dir = Path(out_dir)
    files = []
    traj = result.trajectory
    if traj is None:
        files.append(write_json(out_dir / f"{prefix}.json", {"summary": result.summary()}))
        return files
    smp = traj.evaluate(model, rate=rate)
    files.append(write_csv(out_dir / f"{prefix}.csv", with_units(smp.columns()), fmt=FULL_PRECISION))
    files.append(write_json(out_dir / f"{prefix}.json", {"summary": result.summary(), "trajectory": traj.to_dict()}))
    lim = result.limits
    if not figures_on():
        return files + [out_dir / f"{prefix}_{n}.png" for n in ("torque", "speed")] + (
            [out_dir / f"{prefix}_torque_speed.png"] if lim.has_envelope else [])
    avail = lim.available_torque(smp.dtheta) if np.isfinite(lim.no_load_speed).any() else None
    act = actuators if actuators is not None else lim
    for name, data, limit, budget, unit, quantity in (
            ("torque", smp.tau_ff, act.max_torque, lim.max_torque, "N*m", "torque tau"),
            ("speed", smp.dtheta, act.max_speed, lim.max_speed, "rad/s", "rate dtheta")):
        limit = np.broadcast_to(np.asarray(limit, float), (3,))
        budget = np.broadcast_to(np.asarray(budget, float), (3,))
        has_budget = not np.allclose(budget, limit, rtol=1e-12)
        d = {"name": name, "unit": unit, "quantity": quantity, "limit": limit, "key": f"max_{name}",
             "budget": budget if has_budget else None,
             "title": f"{result.method}: feed-forward joint {name} against "
                      f"{'the budget and ' if has_budget else ''}the limit (T = {result.duration_s:.4f} s)",
             "series": [decimate(smp.t, data[:, j]) if name == "speed" or avail is None
                        or not np.isfinite(lim.no_load_speed[j]) else decimate(smp.t, data[:, j], avail[:, j])
                        for j in range(3)]}
        files.append(render_figure(draw_limit_figure, d, out_dir / f"{prefix}_{name}.png"))
    if lim.has_envelope:
        files.append(_envelope_figure(result, smp, out_dir / f"{prefix}_torque_speed.png"))
    wait_figures()
    return files


def draw_limit_figure(d: dict):
    """Figure: one joint per row, a joint quantity (torque N*m or rate rad/s) against time (s) with
    the problem's limit dashed, the plan's budget dash-dotted when it has one (``d["budget"]``, a
    fraction of the limit), and the speed-torque envelope dotted, when given as a third series; the
    legends beside the rows."""
    fig, ax = new_figure(3, 1, sharex=True, figsize=(9.9, 8.4), right=2.4)
    unit, lim, budget, key = d["unit"], d["limit"], d.get("budget"), d.get("key", "")
    for j, ser in enumerate(d["series"]):
        a = ax[j, 0]
        a.plot(ser[0], ser[1], lw=1.2, label=f"joint {j + 1}")
        if np.isfinite(lim[j]):
            a.axhline(lim[j], color="k", ls="--", lw=0.8, label=f"limit {key} +-{lim[j]:.4g} {unit}")
            a.axhline(-lim[j], color="k", ls="--", lw=0.8)
        if budget is not None and np.isfinite(budget[j]):
            part = f"\n({budget[j] / lim[j]:.3g} x {key})" if np.isfinite(lim[j]) and lim[j] > 0 else ""
            a.axhline(budget[j], color="tab:orange", ls="-.", lw=0.9,
                      label=f"{d['name']} budget +-{budget[j]:.4g} {unit}{part}")
            a.axhline(-budget[j], color="tab:orange", ls="-.", lw=0.9)
        if len(ser) > 2:
            a.plot(ser[0], ser[2], color="r", ls=":", lw=1.0, label="envelope at |dtheta|")
            a.plot(ser[0], -ser[2], color="r", ls=":", lw=1.0)
        a.set_ylabel(f"joint {j + 1} {d['quantity'].split()[0]} ({unit})")
        a.grid(alpha=0.3)
        legend_outside(a, fontsize=8)
    ax[0, 0].set_title(d["title"], fontsize=10)
    ax[-1, 0].set_xlabel("time t (s)")
    return fig


def _envelope_figure(result, smp, file):
    """Torque against joint rate of each joint, inside its speed-torque envelope (rendered by
    :func:`draw_envelope_figure`)."""
    lim = result.limits
    panels = []
    for j in range(3):
        wmax = lim.max_speed[j] if np.isfinite(lim.max_speed[j]) else np.abs(smp.dtheta[:, j]).max()
        w = np.linspace(-wmax, wmax, 201)
        top = lim.available_torque(np.column_stack([w, w, w]))[:, j]
        p = {"path": decimate(np.arange(len(smp.t)), smp.dtheta[:, j], smp.tau_ff[:, j])[1:],
             "limit": (np.r_[w, w[::-1], w[:1]], np.r_[top, -top[::-1], top[:1]]), "motor": None}
        if np.isfinite(lim.no_load_speed[j]):
            w0, T = lim.no_load_speed[j], lim.envelope_torque[j]
            ws = np.linspace(-w0, w0, 201)
            p["motor"] = (ws, T * (1 - np.abs(ws) / w0))
        panels.append(p)
    return render_figure(draw_envelope_figure, {"panels": panels, "method": result.method}, file)


def draw_envelope_figure(d: dict):
    """Figure: per joint, feed-forward torque (N*m) against joint rate (rad/s) inside the limits, the
    legends under the panels."""
    fig, ax = new_figure(1, 3, figsize=(12, 4.6), bottom=1.35)
    for j, p in enumerate(d["panels"]):
        a = ax[0, j]
        a.plot(*p["path"], lw=1.0, label=f"joint {j + 1}")
        a.plot(*p["limit"], "k--", lw=0.8, label="limit")
        if p["motor"] is not None:
            ws, top = p["motor"]
            a.plot(ws, top, "r:", lw=0.8, label="motor envelope")
            a.plot(ws, -top, "r:", lw=0.8)
        a.set_xlabel(f"joint {j + 1} rate dtheta (rad/s)")
        a.set_ylabel(f"joint {j + 1} torque tau (N*m)")
        a.grid(alpha=0.3)
        legend_outside(a, "below", gap=0.5, fontsize=7)
    fig.suptitle(f"{d['method']}: feed-forward torque against joint rate in the speed-torque envelope",
                 fontsize=10)
    return fig


def plan_report(result: TimingResult, model, out_dir, *, rate: float = 1000.0, actuators=None,
                verdicts=()) -> StageReport:
    """The plan stage's section: writes :func:`write_outputs` into ``out_dir`` and returns the report.

    Parameters
    ----------
    result : TimingResult
    model : ShoulderModel
        The model the trajectory was planned with (samples the CSV and the figures).
    out_dir : path-like
    rate : float
        Sampling rate of the CSV, Hz.
    actuators : Actuators, optional
        The problem's actuators: their ``max_torque`` and ``max_speed`` are the limits shown beside
        the plan's own (its torque budget when ``[timing] torque_headroom`` < 1). Default: the plan's.
    verdicts : tuple of Verdict
        The stage's criteria (:func:`shoulder_ctrl.decision.plan_verdicts`).
    """
    from ..decision import plan_label
    files = write_outputs(result, model, Path(out_dir), rate=rate, actuators=actuators)
    s = result.summary()
    lim = result.limits
    act = actuators if actuators is not None else lim
    tau_lim = np.broadcast_to(np.asarray(act.max_torque, float), (3,))
    w_lim = np.broadcast_to(np.asarray(act.max_speed, float), (3,))
    budget = np.broadcast_to(np.asarray(lim.max_torque, float), (3,))
    has_budget = not np.allclose(budget, tau_lim, rtol=1e-12)
    header = ["joint", "peak abs torque (N*m)"] + (["torque budget (N*m)"] if has_budget else []) + [
        "torque limit max_torque (N*m)", "peak abs rate (rad/s)", "speed limit max_speed (rad/s)"]
    rows = [[j + 1, s["max_abs_torque"][j]] + ([float(budget[j])] if has_budget else [])
            + [float(tau_lim[j]), s["max_abs_joint_rate"][j], float(w_lim[j])] for j in range(3)]
    md = [result.message, "", f"Plan: {plan_label(result, act)}.", ""]
    if has_budget:
        md += [f"The torque budget is the part of the problem's limit max_torque the feed-forward may use "
               f"(`[timing] torque_headroom` = {result.details.get('torque_headroom', float('nan')):g} of it); "
               "the rest is left for the feedback.", ""]
    md += [markdown_table(header, rows),
           "", f"Samples at {rate:g} Hz: [plan.csv](plan.csv); summary: [plan.json](plan.json).", "",
           interpolation_text(result.interpolation, (result.details or {}).get("torque_headroom")), "",
           "![torque](plan_torque.png)", "", "![speed](plan_speed.png)"]
    if lim.has_envelope:
        md += ["", "![torque against speed](plan_torque_speed.png)"]
    if result.method == "smooth":
        md += ["", _smooth_section(result)]
    if result.method == "ruckig":
        d = result.details
        md += ["", f"ruckig (jerk-limited, via velocities {d['via_speed']:g} x the time-optimal profile's): "
                   f"{result.duration_s:.4f} s; TOPP along the same path and limits: {d['topp_duration_s']:.4f} s "
                   f"(x {result.duration_s / d['topp_duration_s']:.3f})."]
    return StageReport("plan", TITLE, s, "\n".join(md), bool(result.success), tuple(files), verdicts=tuple(verdicts))


def interpolation_text(interp: dict, torque_headroom: float | None = None) -> str:
    """One line: the worst use of each limit when a drive interpolates the exported samples (the
    plan's ``interpolation``, :func:`shoulder_ctrl.timing.check.interpolation_check`). The torque is
    measured against what the plan obeyed: with ``torque_headroom`` < 1 that is the torque budget
    (headroom x max_torque), and the line says so."""
    if not interp:
        return "No trajectory: no interpolation check."
    torque = (f"the torque budget ({torque_headroom:g} x max_torque)"
              if torque_headroom is not None and torque_headroom < 1 else "max_torque")
    names = {"torque": torque, "torque_rate": "max_torque_rate", "speed": "max_speed",
             "acceleration": "max_acceleration", "jerk": "max_jerk", "envelope": "the speed-torque envelope"}

    def uses(r: dict) -> str:
        return ", ".join(f"{100 * max(v):.4g} % of {names[k]}" for k, v in r.items())
    # over: beyond the re-check's tolerance (0.1 %) and beyond what the samples themselves use
    lin = interp["linear_effort"]
    over = [k for k, v in interp["quintic"].items() if max(v) > max(1.0, max(lin.get(k, [1.0]))) + 1e-3]
    return (f"Interpolated between the samples at {interp['rate_hz']:g} Hz: linear effort (the supported "
            f"interpolation) uses {uses(interp['linear_effort'])}; quintic positions, velocities and "
            f"accelerations use {uses(interp['quintic'])}"
            + (f" (over {', '.join(names[k] for k in over)}: interpolate the effort linearly)." if over else "."))


def _smooth_section(result: TimingResult) -> str:
    """Before (TOPP, torque-only, under the same torque budget) and after (smooth, with the drive limits):
    duration and peak torque rate per joint against its limit."""
    d, lim = result.details, result.limits
    rows = [[j + 1, float(d["peak_torque_rate"][j]), float(lim.max_torque_rate[j]), float(d["peak_jerk"][j]),
             float(lim.max_jerk[j])] for j in range(3)]
    budget = np.asarray(lim.max_torque, float)
    btxt = f"{budget[0]:.4g} N*m" if np.all(budget == budget[0]) else ", ".join(f"{x:.4g}" for x in budget) + " N*m"
    return "\n".join([
        "### Drive limits: before and after", "",
        f"topp (torque-only: torque steps at grid points) under the same torque budget ({btxt}, "
        f"{d['torque_headroom']:g} x max_torque): {d['torque_only_duration_s']:.4f} s; smooth, with the drive limits "
        f"as well: {result.duration_s:.4f} s (x {result.duration_s / d['torque_only_duration_s']:.4f}), continuous "
        "feed-forward torque.", "",
        markdown_table(["joint", "peak abs dtau/dt (N*m/s)", "torque-rate limit max_torque_rate (N*m/s)",
                        "peak abs jerk (rad/s^3)", "jerk limit max_jerk (rad/s^3)"], rows)])


def infeasible_report(exc: InfeasibleError) -> StageReport:
    """The plan stage's section when no feasible timing exists (a failure naming joint and s)."""
    return StageReport("plan", TITLE, {"success": False, "message": str(exc), "joint": exc.joint, "s": exc.s},
                       f"**Infeasible:** {exc}", False)
