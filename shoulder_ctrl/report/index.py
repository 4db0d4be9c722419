"""The report folder's summary page (``index.md``) and ``summary.json``.

``index.md`` opens with the decision (per joint: motor and gearhead, gains and margins, cycle time,
torque headroom and what binds it, tracking error under realistic sensing), then the stages'
statuses with the criterion that decided each, then each stage's section, then a list of every
file in the folder. ``summary.json`` follows ``docs/summary.schema.json`` (see ``docs/outputs.md``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from .markdown import markdown_table
from .writers import write_json, write_text

#: version of the ``summary.json`` layout (``docs/summary.schema.json``)
SCHEMA_VERSION = 2


@dataclass(frozen=True)
class StageReport:
    """What one stage of the main job contributes to the report folder.

    Attributes
    ----------
    name : str
        Key of the stage in ``summary.json`` (e.g. ``"analysis"``).
    title : str
        Section heading on the summary page.
    summary : dict
        JSON-able figures of the stage.
    markdown : str
        The section's body (tables, links to figures relative to the report folder).
    success : bool
        False when the stage failed (a solver failure, an infeasible plan, a failing criterion).
    files : tuple of Path
        Files the stage wrote.
    status : str
        ``"pass"``, ``"warn"``, ``"fail"`` or ``"skipped"``; default from ``success``.
    verdicts : tuple of Verdict
        The criteria the stage judged (see :mod:`shoulder_ctrl.criteria`).
    reason : str
        Why the stage was skipped, or what decided its status.
    """

    name: str
    title: str
    summary: dict
    markdown: str
    success: bool = True
    files: tuple = field(default_factory=tuple)
    status: str = ""
    verdicts: tuple = field(default_factory=tuple)
    reason: str = ""

    def __post_init__(self):
        if not self.status:
            from ..criteria import worst
            judged = worst(self.verdicts) if self.verdicts else "pass"
            status = "fail" if not self.success else (judged if judged != "skipped" else "pass")
            object.__setattr__(self, "status", status)
        if self.status == "fail" and self.success:
            object.__setattr__(self, "success", False)

    def deciding(self) -> str:
        """The criterion (or reason) that decided the status, in one line."""
        if self.reason:
            return self.reason
        bad = [v for v in self.verdicts if v.status == self.status and v.status in ("fail", "warn")]
        if bad:
            return "; ".join(v.line() for v in bad[:3])
        if self.status == "fail":
            return str(self.summary.get("message", "")) or "failed"
        return f"{len(self.verdicts)} criteria pass" if self.verdicts else ""


def skipped_stage(name: str, title: str, reason: str) -> StageReport:
    """A stage that does not apply to this problem, with the reason (status ``skipped``)."""
    return StageReport(name, title, {"skipped": reason}, f"Skipped: {reason}.", True, (), "skipped", (), reason)


def _num(v, fmt=".4g", unit="") -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return f"{v:{fmt}}{unit}"


def decision_markdown(decision: dict) -> str:
    """The decision block of ``index.md`` (from :meth:`shoulder_ctrl.decision.Decision.to_dict`)."""
    d = decision
    out = [f"**Verdict: {d['status'].upper()}**", ""]
    rows = []
    drives = d.get("drives") or []
    cyc, gains, trk = d.get("cycle"), d.get("gains"), d.get("tracking")
    for j in range(3):
        dr = drives[j] if j < len(drives) else {}
        motor = " ".join(str(x) for x in (dr.get("motor_name"), f"({dr['motor_id']})" if dr.get("motor_id") else "")
                         if x) or "-"
        gear = "direct drive" if dr.get("gearhead_id") == "direct" else (
            " ".join(str(x) for x in (dr.get("gearhead_name"), f"{dr['ratio']:g}:1" if dr.get("ratio") else "") if x)
            or "-")
        mass = _num(dr.get("mass_kg"), ".3g", " kg")
        cost = _num(dr.get("cost"), ".4g", f" {dr.get('cost_currency') or ''}".rstrip())
        margins = dr.get("margins") or {}
        mtxt = ", ".join(f"{k} {_num(v, '.3g')}" for k, v in margins.items()) or "-"
        kp = _num(gains["pd_feedforward"]["kp_Nm_rad"][j], ".4g") if gains else "-"
        kd = _num(gains["pd_feedforward"]["kd_Nms_rad"][j], ".4g") if gains else "-"
        peak = _num(cyc["peak_torque_Nm"][j], ".3g") if cyc else "-"
        head = _num(100 * cyc["torque_headroom"][j], ".1f", " %") if cyc else "-"
        rows.append([j + 1, motor, gear, mass, cost, mtxt, kp, kd, peak, head])
    out.append(markdown_table(["joint", "motor", "gearhead", "mass", "cost", "margins (peak, rms, thermal, speed)",
                               "Kp (N*m/rad)", "Kd (N*m*s/rad)", "peak ff torque (N*m)", "torque headroom"], rows))
    out.append("")
    if cyc:
        b = cyc["binding"]
        where = f"t = {b['at_t_s']:.4g} s" + (f", s = {b['at_s']:.4g}" if b.get("at_s") is not None else "")
        out.append(f"- **Cycle time:** {cyc['duration_s']:.4g} s ({cyc['method']}); binding: joint {b['joint']} "
                   f"{b['limit']} at {100 * b['use_of_limit']:.1f} % of its limit ({where}).")
    else:
        out.append("- **Cycle time:** no planned cycle.")
    if gains:
        out.append(f"- **Gains:** PD + feedforward at {gains['rate_hz']:g} Hz with {gains['delay_ticks']} tick delay; "
                   f"worst gain margin {_num(gains['gain_margin_db'], '.3g')} dB, worst phase margin "
                   f"{_num(gains['phase_margin_deg'], '.3g')} deg; computed torque kp = "
                   f"{gains['computed_torque']['kp_1_s2']:.5g} 1/s^2, kd = {gains['computed_torque']['kd_1_s']:.5g} 1/s.")
    if trk:
        parts = [f"{k}: max {_num(v['max_error_deg'], '.3g')} deg, rms {_num(v['rms_error_deg'], '.3g')} deg, "
                 f"saturated {_num(100 * max(v['saturated_fraction']), '.2g')} %, peak feedback "
                 f"{_num(max(v['peak_feedback_torque_Nm']), '.3g')} N*m" for k, v in trk["controllers"].items()]
        out.append(f"- **Tracking** of {trk['reference']} with {trk['sensing']}: " + "; ".join(parts) + ".")
    b = d.get("before")
    if b:
        pd = b["tracking"]["controllers"]["pd_feedforward"]
        now = (trk or {}).get("controllers", {}).get("pd_feedforward")
        rows = [["torque-only plan (before)", b["cycle"]["duration_s"], 100 * min(b["cycle"]["torque_headroom"]),
                 pd["max_error_deg"], 100 * max(pd["saturated_fraction"]), max(pd["peak_feedback_torque_Nm"])]]
        if cyc and now:
            rows.append([f"{cyc['method']} plan (after)", cyc["duration_s"], 100 * min(cyc["torque_headroom"]),
                         now["max_error_deg"], 100 * max(now["saturated_fraction"]),
                         max(now["peak_feedback_torque_Nm"])])
        out += ["", "Before and after the drive limits (PD + feedforward, same sensing):", "",
                markdown_table(["plan", "cycle (s)", "least torque headroom (%)", "max error (deg)",
                                "saturated ticks (%)", "peak feedback torque (N*m)"], rows), ""]
    for v in d.get("verdicts", []):
        if v["status"] != "skipped":
            val = "-" if v["value"] is None else f"{v['value']:.4g}"
            out.append(f"- {v['status']}: {v['name']} = {val} ({v['rule']})" + (f": {v['detail']}" if v["detail"] else ""))
    return "\n".join(out)


def write_report(out_dir: Path, title: str, stages: list[StageReport], preamble: str = "",
                 decision: dict | None = None, extra: dict | None = None) -> Path:
    """Write ``index.md`` and ``summary.json`` for the given stages into ``out_dir``.

    Parameters
    ----------
    out_dir : Path
        The report folder (every file a stage wrote is in it).
    title : str
        Page title.
    stages : list of StageReport
    preamble : str
        Text under the title.
    decision : dict, optional
        The decision block (:meth:`shoulder_ctrl.decision.Decision.to_dict`), shown first.
    extra : dict, optional
        More top-level keys for ``summary.json`` (e.g. ``problem``).
    """
    out_dir = Path(out_dir)
    parts = [f"# {title}", ""]
    if preamble:
        parts += [preamble, ""]
    if decision is not None:
        parts += ["## Decision", "", decision_markdown(decision), ""]
    parts += ["## Stages", "", "| stage | status | decided by |", "|---|---|---|"]
    parts += [f"| {s.title} | {s.status} | {s.deciding().replace('|', '/')} |" for s in stages]
    for s in stages:
        parts += ["", f"## {s.title}", "", s.markdown]
        if s.verdicts:
            parts += ["", markdown_table(["criterion", "value", "rule", "status"],
                                         [[v.name, v.value, v.rule, v.status] for v in s.verdicts])]
    files = sorted(p.relative_to(out_dir).as_posix() for p in out_dir.rglob("*")
                   if p.is_file() and not p.name.startswith(".") and p.name not in ("index.md", "summary.json"))
    if files:
        parts += ["", "## Files", "", "Every file of this report:", ""] + [f"- [{f}]({f})" for f in files]
    write_text(out_dir / "index.md", "\n".join(parts) + "\n")
    summary = {"schema_version": SCHEMA_VERSION}
    summary.update(extra or {})
    for s in stages:
        summary[s.name] = dict(s.summary, success=s.success, status=s.status,
                               verdicts=[v.to_dict() for v in s.verdicts])
    summary["success"] = all(s.success for s in stages)
    summary["status"] = decision["status"] if decision else (
        "fail" if not summary["success"] else "pass")
    if decision is not None:
        summary["decision"] = decision
    write_json(out_dir / "summary.json", summary)
    return out_dir / "index.md"
