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

from .markdown import markdown_table, verdict_table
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
        from dataclasses import replace

        from ..criteria import incomplete, worst
        verdicts = tuple(v if v.stage else replace(v, stage=self.name) for v in self.verdicts)
        if not self.status:
            judged = worst(verdicts) if verdicts else "pass"
            status = "fail" if not self.success else (judged if judged != "skipped" else "pass")
            object.__setattr__(self, "status", status)
        if self.status == "fail" and self.success:
            object.__setattr__(self, "success", False)
        # the status follows from the verdicts: a fail or warn that no criterion explains (a solver
        # failure, an infeasible plan) becomes the verdict ``stage_completed`` with the reason
        if self.status in ("fail", "warn") and not any(v.status == self.status for v in verdicts):
            why = self.reason or str(self.summary.get("message", "")) or self.status
            verdicts += (replace(incomplete(self.status, why), stage=self.name),)
        object.__setattr__(self, "verdicts", verdicts)

    def deciding(self) -> str:
        """The criteria (or the reason) that decided the status, in one line: the names of the failing
        (or warning) criteria, their numbers being in the decision and the stage's verdict table."""
        if self.reason:
            return self.reason
        bad = [v for v in self.verdicts if v.status == self.status and v.status in ("fail", "warn")]
        if bad:
            if [v.name for v in bad] == ["stage_completed"]:
                return bad[0].detail
            return f"{self.status}s " + ", ".join(dict.fromkeys(v.name for v in bad))
        n = sum(v.status == "pass" for v in self.verdicts)
        return (f"{n} criterion passes" if n == 1 else f"{n} criteria pass") if n else ""


def skipped_stage(name: str, title: str, reason: str) -> StageReport:
    """A stage that does not apply to this problem, with the reason (status ``skipped``)."""
    return StageReport(name, title, {"skipped": reason}, f"Skipped: {reason}.", True, (), "skipped", (), reason)


def _num(v, fmt=".4g", unit="") -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return f"{v:{fmt}}{unit}"


def _mark(status: str | None) -> str:
    """`` [pass]`` / `` [warn]`` / `` [fail]`` beside a figure judged by a criterion; "" otherwise."""
    return f" [{status}]" if status in ("pass", "warn", "fail") else ""


def verdict_line(v: dict) -> str:
    """One verdict (a ``Verdict.to_dict()``) as a Markdown bullet: status, stage, criterion, number,
    threshold, rule and where: ``- **fail** tune: `phase_margin_deg` = 24.42, threshold 30 (>= 30 deg ...)``."""
    val = "n/a" if v["value"] is None else f"{v['value']:.4g}"
    thr = "" if v.get("threshold") is None else f", threshold {v['threshold']:.4g}"
    stage = f"{v['stage']}: " if v.get("stage") else ""
    text = f"- **{v['status']}** {stage}`{v['name']}` = {val}{thr} ({v['rule']})"
    return text + (f": {v['detail']}" if v.get("detail") else "")


def _opening(verdicts: list) -> list[str]:
    """The decision's first lines: every failing, then every warning criterion (or that all pass)."""
    count = {k: sum(v["status"] == k for v in verdicts) for k in ("fail", "warn", "pass")}
    out = []
    for status, title in (("fail", "Failing criteria"), ("warn", "Warnings (passing by less than 10 % of the "
                                                                  "threshold)")):
        bad = [v for v in verdicts if v["status"] == status]
        if bad:
            out += [f"{title}:", ""] + [verdict_line(v) for v in bad] + [""]
    if not count["fail"] and not count["warn"]:
        out += [f"Every criterion passes ({count['pass']} judged; the stages' tables list them).", ""]
    else:
        out += [f"Of {sum(count.values())} criteria judged: {count['fail']} fail, {count['warn']} warn, "
                f"{count['pass']} pass.", ""]
    return out


def decision_markdown(decision: dict) -> str:
    """The decision block of ``index.md`` (from :meth:`shoulder_ctrl.decision.Decision.to_dict`).

    It opens with the verdict and every failing, then every warning criterion (number, threshold, rule,
    stage); each figure after it that a criterion judges carries that verdict as ``[pass]``,
    ``[warn]`` or ``[fail]``.
    """
    from ..criteria import judge
    d = decision
    verdicts = list(d.get("verdicts", []))
    by_name = {}
    for v in verdicts:
        if v["status"] != "skipped":
            by_name.setdefault(v["name"], v)

    def status_of(name):
        return by_name[name]["status"] if name in by_name else None

    def judged(name, value):
        """The mark of ``value`` under criterion ``name``'s threshold (a figure the verdict's worst case covers)."""
        v = by_name.get(name)
        if v is None or v.get("threshold") is None or value is None:
            return None
        return judge(name, value, v["threshold"]).status

    out = [f"**Verdict: {d['status'].upper()}**", ""] + _opening(verdicts)
    out += ["Marks: [pass], [warn] or [fail] beside a figure give the verdict of the criterion that judges it "
            "(listed above when it fails or warns, in the stage's table otherwise); a figure without a mark has "
            "no criterion.", ""]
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
        marks = {v["name"]: v["status"] for v in dr.get("verdicts") or []}
        mtxt = ", ".join(f"{k} {_num(v, '.3g')}{_mark(marks.get(k))}" for k, v in margins.items()) or "-"
        kp = _num(gains["pd_feedforward"]["kp_Nm_rad"][j], ".4g") if gains else "-"
        kd = _num(gains["pd_feedforward"]["kd_Nms_rad"][j], ".4g") if gains else "-"
        peak = _num(cyc["peak_torque_Nm"][j], ".3g") if cyc else "-"
        limit = _num(cyc["max_torque_Nm"][j], ".3g") if cyc else "-"
        head = (_num(100 * cyc["torque_headroom"][j], ".1f", " %")
                + _mark(judged("feedback_torque_headroom", cyc["torque_headroom"][j]))) if cyc else "-"
        rows.append([j + 1, motor, gear, mass, cost, mtxt, kp, kd, peak, limit, head])
    out.append(markdown_table(["joint", "motor", "gearhead", "mass", "cost", "margins (peak, rms, thermal, speed)",
                               "Kp (N*m/rad)", "Kd (N*m*s/rad)", "peak ff torque (N*m)",
                               "torque limit max_torque (N*m)", "torque headroom (of max_torque, left)"], rows))
    out.append("")
    if cyc:
        b = cyc["binding"]
        where = f"t = {b['at_t_s']:.4g} s" + (f", s = {b['at_s']:.4g}" if b.get("at_s") is not None else "")
        limit_name = "max_torque" if b["limit"] == "torque" else "max_speed"
        out.append(f"- **Cycle time:** {cyc['duration_s']:.4g} s, planned by {cyc.get('plan') or cyc['method']}; "
                   f"binding: joint {b['joint']} {b['limit']} at {100 * b['use_of_limit']:.1f} % of its limit "
                   f"{limit_name} ({where}).")
    else:
        out.append("- **Cycle time:** no planned cycle.")
    if gains:
        out.append(f"- **Gains:** PD + feedforward at {gains['rate_hz']:g} Hz with {gains['delay_ticks']} tick delay; "
                   f"worst gain margin {_num(gains['gain_margin_db'], '.3g')} dB{_mark(status_of('gain_margin_db'))}, "
                   f"worst phase margin {_num(gains['phase_margin_deg'], '.3g')} deg"
                   f"{_mark(status_of('phase_margin_deg'))}; computed torque kp = "
                   f"{gains['computed_torque']['kp_1_s2']:.5g} 1/s^2, kd = {gains['computed_torque']['kd_1_s']:.5g} 1/s.")
    if trk:
        parts = []
        for k, v in trk["controllers"].items():
            judged_here = k == "pd_feedforward"
            parts.append(
                f"{k}: max {_num(v['max_error_deg'], '.3g')} deg"
                f"{_mark(status_of('max_tracking_error_deg')) if judged_here else ''}, "
                f"rms {_num(v['rms_error_deg'], '.3g')} deg, saturated {_num(100 * max(v['saturated_fraction']), '.2g')} %"
                f"{_mark(status_of('saturated_fraction')) if judged_here else ''}, peak feedback "
                f"{_num(max(v['peak_feedback_torque_Nm']), '.3g')} N*m")
        out.append(f"- **Tracking** of {trk['reference']} with {trk['sensing']}: " + "; ".join(parts) + ".")
    b = d.get("before")
    if b:
        pd = b["tracking"]["controllers"]["pd_feedforward"]
        now = (trk or {}).get("controllers", {}).get("pd_feedforward")

        def row(label, c, t, marks):
            head, err, sat = min(c["torque_headroom"]), t["max_error_deg"], max(t["saturated_fraction"])
            m = marks(head, err, sat)
            return [label, f"{c['duration_s']:.4g}", f"{100 * head:.4g}{_mark(m[0])}", f"{_num(err, '.4g')}{_mark(m[1])}",
                    f"{100 * sat:.4g}{_mark(m[2])}", f"{max(t['peak_feedback_torque_Nm']):.4g}"]

        rows = [row(f"before: {b['cycle'].get('plan') or b['cycle']['method']}", b["cycle"], pd,
                    lambda h, e, s_: (judged("feedback_torque_headroom", h), judged("max_tracking_error_deg", e),
                                      judged("saturated_fraction", s_)))]
        if cyc and now:
            rows.append(row(f"after: {cyc.get('plan') or cyc['method']}", cyc, now,
                            lambda h, e, s_: (status_of("feedback_torque_headroom"),
                                              status_of("max_tracking_error_deg"), status_of("saturated_fraction"))))
        out += ["", "Before and after the drive limits (PD + feedforward, same sensing; each plan named by its method "
                "and the limits it obeys; the before row is marked against the same thresholds, for comparison):", "",
                markdown_table(["plan", "cycle (s)", "least torque headroom (% of max_torque left)", "max error (deg)",
                                "saturated ticks (%)", "peak feedback torque (N*m)"], rows)]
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
        table = verdict_table(s.verdicts) if s.verdicts else ""
        if table and table not in s.markdown:          # the tuning section shows its own
            parts += ["", "Criteria of this stage:", "", table]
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
