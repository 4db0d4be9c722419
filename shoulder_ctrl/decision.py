"""The main job's decision: what an engineer takes away from one run, per joint, with units.

:func:`decide` reads the stages' results (the planned timing, the tuned gains, the realistic
closed-loop tracking, the motor selection) and returns a :class:`Decision`: pure data, every key
carrying its unit (``_s``, ``_Nm``, ``_deg``, ``_rad_s``, ``_kg``), rendered at the top of
``index.md`` by :mod:`shoulder_ctrl.report.index` and written as the ``decision`` block of
``summary.json`` (schema: ``docs/summary.schema.json``, described in ``docs/outputs.md``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .criteria import Verdict, criteria_for, judge, ordered, skipped
from .drives import decision_numbers


def _f(x) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None


@dataclass(frozen=True)
class Decision:
    """The decision block of a run.

    Attributes
    ----------
    status : str
        Worst status over the stages (``pass``, ``warn``, ``fail``).
    cycle : dict or None
        The planned motion: ``duration_s``, ``method``, ``plan`` (the method and the limits it obeyed, in
        words), per joint ``peak_torque_Nm``, ``max_torque_Nm`` (the problem's limit),
        ``torque_budget_Nm`` (the part of it the plan was allowed to use), ``torque_headroom`` (fraction
        of max_torque left for feedback), ``peak_speed_rad_s``, and ``binding``: what limits the cycle
        (joint, ``torque`` or ``speed``, ``at_t_s``, ``at_s``).
    gains : dict or None
        PD + feedforward ``kp_Nm_rad``, ``kd_Nms_rad`` per joint, computed torque ``kp_1_s2``, ``kd_1_s``,
        and the worst margins ``gain_margin_db``, ``phase_margin_deg``.
    tracking : dict or None
        Closed-loop tracking of the plan under the stated ``sensing``: ``max_error_deg``, ``rms_error_deg``,
        ``saturated_fraction`` per joint, ``peak_feedback_torque_Nm`` per joint, per controller.
    drives : list of dict or None
        Per joint: the recommended motor and gearhead (see ``SelectionResult.decision``).
    verdicts : tuple of Verdict
        Every criterion the stages judged, each with its ``stage``, worst first (every fail, then every
        warn, pass, skipped): the list the decision opens with.
    before : dict or None
        When the plan used drive limits (torque budget, torque rate, jerk): the ``cycle`` of TOPP under
        the problem's torque limit alone, and its ``tracking`` (PD + feedforward, same sensing).
    """

    status: str
    cycle: dict | None = None
    gains: dict | None = None
    tracking: dict | None = None
    drives: list | None = None
    verdicts: tuple[Verdict, ...] = field(default_factory=tuple)
    before: dict | None = None

    def to_dict(self) -> dict:
        """JSON-able form (the ``decision`` block of ``summary.json``)."""
        return {"status": self.status, "cycle": self.cycle, "gains": self.gains, "tracking": self.tracking,
                "drives": self.drives, "verdicts": [v.to_dict() for v in self.verdicts], "before": self.before}


def plan_label(timing, actuators=None) -> str:
    """The plan named by its method and the limits it obeyed, in words.

    E.g. ``"smooth: torque budget 0.24 N*m (0.8 x max_torque), max_torque_rate 15 N*m/s, zero end
    acceleration"`` or ``"topp: torque limit max_torque 0.3 N*m"``.
    """
    lim = timing.limits
    d = timing.details or {}
    budget = np.asarray(lim.max_torque, float)
    limit = np.asarray(actuators.max_torque if actuators is not None else budget, float)

    def num(v, unit):
        v = np.asarray(v, float)
        return f"{v[0]:.4g} {unit}" if np.all(v == v[0]) else "[" + ", ".join(f"{x:.4g}" for x in v) + f"] {unit}"

    fraction = d.get("torque_headroom")
    if fraction is not None and float(fraction) < 1.0:
        parts = [f"torque budget {num(budget, 'N*m')} ({float(fraction):g} x max_torque)"]
    elif np.allclose(budget, limit, rtol=1e-12):
        parts = [f"torque limit max_torque {num(limit, 'N*m')}"]
    else:
        parts = [f"torque budget {num(budget, 'N*m')} (max_torque {num(limit, 'N*m')})"]
    for name, unit in (("max_torque_rate", "N*m/s"), ("max_jerk", "rad/s^3")):
        v = np.asarray(getattr(lim, name, np.full(3, np.inf)), float)
        if np.isfinite(v).any():
            parts.append(f"{name} {num(v, unit)}")
    if d.get("zero_end_acceleration"):
        parts.append("zero end acceleration")
    return f"{timing.method}: " + ", ".join(parts)


def cycle_figures(timing, model, rate: float = 1000.0, actuators=None) -> dict:
    """Duration, peak torque and speed per joint, torque headroom and what binds the planned cycle.

    Parameters
    ----------
    timing : TimingResult
        A successful plan (with its trajectory and nominal limits).
    model : ShoulderModel
        The model the plan was timed with.
    rate : float
        Sampling rate of the evaluation, Hz.
    actuators : Actuators, optional
        The motors' ratings (``max_torque``, ``max_speed``): the headroom is measured against these,
        not against the planner's torque budget (e.g. 80 % of max_torque). Default: the plan's limits.
    """
    traj = timing.trajectory
    smp = traj.evaluate(model, rate=rate)
    lim = actuators if actuators is not None else timing.limits
    tau_max = np.asarray(lim.max_torque, float)
    w_max = np.asarray(lim.max_speed, float)
    peak_tau = np.abs(smp.tau_ff).max(axis=0)
    peak_w = np.abs(smp.dtheta).max(axis=0)
    use_tau, use_w = peak_tau / tau_max, peak_w / w_max
    j_tau, j_w = int(np.argmax(use_tau)), int(np.argmax(use_w))
    if use_tau[j_tau] >= use_w[j_w]:
        joint, kind, k = j_tau, "torque", int(np.argmax(np.abs(smp.tau_ff[:, j_tau])))
    else:
        joint, kind, k = j_w, "speed", int(np.argmax(np.abs(smp.dtheta[:, j_w])))
    at_t = float(smp.t[k])
    at_s = _f(traj.path_state(np.array([at_t]))[0][0]) if hasattr(traj, "path_state") else None
    return {
        "duration_s": float(timing.duration_s),
        "method": timing.method,
        "plan": plan_label(timing, actuators),
        "peak_torque_Nm": [float(v) for v in peak_tau],
        "max_torque_Nm": [float(v) for v in tau_max],
        "torque_budget_Nm": [float(v) for v in np.broadcast_to(np.asarray(timing.limits.max_torque, float), (3,))],
        "torque_headroom": [float(v) for v in 1.0 - use_tau],
        "peak_speed_rad_s": [float(v) for v in peak_w],
        "max_speed_rad_s": [float(v) for v in w_max],
        "binding": {"joint": joint + 1, "limit": kind, "use_of_limit": float(max(use_tau[j_tau], use_w[j_w])),
                    "at_t_s": at_t, "at_s": at_s},
    }


def plan_verdicts(problem, timing) -> tuple[Verdict, ...]:
    """The plan stage's criterion: ``feedback_torque_headroom``, the least fraction of the problem's
    max_torque the planned feedforward leaves for feedback (skipped without a successful plan)."""
    crit = criteria_for(problem)
    if timing is None or not timing.success or timing.trajectory is None:
        return (skipped("feedback_torque_headroom", "no planned cycle"),)
    cycle = cycle_figures(timing, problem.model, actuators=problem.actuators)
    head = cycle["torque_headroom"]
    j = int(np.argmin(head))
    return (judge("feedback_torque_headroom", head[j], crit["feedback_torque_headroom"],
                  rule=f">= {crit['feedback_torque_headroom']:g} of max_torque left by the feedforward",
                  detail=f"joint {j + 1}: peak feedforward {cycle['peak_torque_Nm'][j]:.4g} N*m of "
                         f"max_torque {cycle['max_torque_Nm'][j]:.4g} N*m"),)


def tracking_verdicts(problem, runs) -> tuple[Verdict, ...]:
    """The simulate stage's criteria on the PD + feedforward run: ``max_tracking_error_deg`` and
    ``saturated_fraction`` (the worst joint), under the runs' sensing."""
    crit = criteria_for(problem)
    if runs is None or runs.skipped:
        return (skipped("max_tracking_error_deg", "no closed-loop run"),)
    kinds = list(runs.kinds)
    k = kinds.index("pd_feedforward") if "pd_feedforward" in kinds else 0
    s = runs.results[k].summary()
    err = s["max_error_deg"]
    sat = np.asarray([math.nan if x is None else x for x in s["saturated_fraction"]], float)
    law = "PD + feedforward" if kinds[k] == "pd_feedforward" else kinds[k]
    return (judge("max_tracking_error_deg", math.nan if err is None else float(err), crit["max_tracking_error_deg"],
                  rule=f"<= {crit['max_tracking_error_deg']:g} deg, {law}, {runs.sensing}"),
            judge("saturated_fraction", float(sat.max()), crit["saturated_fraction"],
                  rule=f"<= {crit['saturated_fraction']:g} of the ticks, {law}",
                  detail=f"joint {int(np.nanargmax(sat)) + 1}" if np.isfinite(sat).any() else ""))


def gain_figures(tuning) -> dict:
    """The tuned gains and their worst margins over the inertia cases."""
    rob = tuning.robustness
    gm = min(min(r.gain_margin_db for r in rob[c]) for c in rob)
    pm = min(min(r.phase_margin_deg for r in rob[c]) for c in rob)
    ct = tuning.computed_torque
    return {"pd_feedforward": {"kp_Nm_rad": [float(v) for v in tuning.kp], "kd_Nms_rad": [float(v) for v in tuning.kd]},
            "computed_torque": {"kp_1_s2": float(ct.kp), "kd_1_s": float(ct.kd)},
            "rate_hz": float(tuning.target.rate_hz), "delay_ticks": int(tuning.target.delay_ticks),
            "gain_margin_db": _f(gm), "phase_margin_deg": _f(pm)}


def tracking_figures(runs, model) -> dict:
    """Tracking error, saturation and peak feedback torque of each closed-loop run of the simulate stage.

    The feedback torque is the commanded torque less the reference's inverse-dynamics feedforward
    (``model.np.inverse_dynamics`` on psi_ref, dpsi_ref, ddpsi_ref), N*m.
    """
    out = {"sensing": runs.sensing, "reference": runs.source, "controllers": {}}
    for kind, r in zip(runs.kinds, runs.results):
        s = r.summary()
        tau_ff = model.np.inverse_dynamics(r.psi_ref, r.dpsi_ref, r.ddpsi_ref)
        fb = np.abs(np.asarray(r.tau_cmd) - tau_ff).max(axis=0)
        out["controllers"][kind] = {
            "max_error_deg": _f(s["max_error_deg"]), "rms_error_deg": _f(s["rms_error_deg"]),
            "saturated_fraction": [float(v) for v in s["saturated_fraction"]],
            "peak_torque_Nm": [float(v) for v in s["peak_torque"]],
            "peak_feedback_torque_Nm": [float(v) for v in fb],
        }
    return out


def decide(problem, context: dict, stages) -> Decision:
    """Build the :class:`Decision` from what the stages left in ``context`` and the stages' reports.

    Parameters
    ----------
    problem : Problem
    context : dict
        The main job's context: ``timing`` (TimingResult), ``tuning`` (TuningResult), ``simulation``
        (StageSimulations), ``motors`` (SelectionResult), each present only when its stage ran.
    stages : list of StageReport
        The stages' reports: their statuses give the overall status, their verdicts (each naming its
        stage) the decision's list.
    """
    cycle = gains = tracking = drives = None
    problem = context.get("selected_problem", problem)   # the drive the selection recommends, planned with
    timing = context.get("timing")
    if timing is not None and timing.success and timing.trajectory is not None:
        cycle = cycle_figures(timing, problem.model, actuators=problem.actuators)
    if context.get("tuning") is not None:
        gains = gain_figures(context["tuning"])
    runs = context.get("simulation")
    if runs is not None and not runs.skipped:
        tracking = tracking_figures(runs, problem.model)
    before = None
    if context.get("timing_before") is not None and context.get("simulation_before") is not None:
        before = {"cycle": cycle_figures(context["timing_before"], problem.model, actuators=problem.actuators),
                  "tracking": tracking_figures(context["simulation_before"], problem.model)}
    motors = context.get("motors")
    if motors is not None and hasattr(motors, "decision"):
        drives = motors.decision()
        for j, entry in enumerate(drives):           # the four margin verdicts of the recommended drive
            vs = motors.verdicts[j] if j < len(motors.verdicts or ()) else ()
            entry["verdicts"] = [dict(v.to_dict(), stage=v.stage or "select-motors") for v in vs]
            # the drive model's numbers of the pick (reflected inertia, joint limits; drives.decision_numbers)
            entry.update(decision_numbers(motors.catalog, entry, problem.drives[j] if problem.drives_given else None))
    verdicts = ordered(v for s in stages for v in s.verdicts)
    statuses = [s.status for s in stages if s.status != "skipped"] + [v.status for v in verdicts]
    status = "fail" if "fail" in statuses else ("warn" if "warn" in statuses else "pass")
    return Decision(status, cycle, gains, tracking, drives, verdicts, before)
