"""Issue 19, items 3 and 4: the decision opens with what failed (number, threshold, stage), a stage's
status follows from its verdicts, every judged figure of the decision carries its mark, and one
vocabulary (a limit is the problem's, a budget is named a budget, each plan is named by its method)."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from shoulder_ctrl.criteria import Verdict, judge, ordered
from shoulder_ctrl.report.index import StageReport, decision_markdown

from conftest import PAPER_PROBLEM, PROBLEMS


# ----------------------------------------------------------------------------- verdicts and stages
def test_a_stage_status_follows_from_its_verdicts():
    ok = judge("phase_margin_deg", 48.5, 30.0, rule=">= 30 deg")
    close = judge("gain_margin_db", 6.2, 6.0, rule=">= 6 dB")
    assert close.status == "warn"
    rep = StageReport("tune", "Tuning", {}, "", True, verdicts=(ok, close))
    assert rep.status == "warn" and rep.success
    assert [v.stage for v in rep.verdicts] == ["tune", "tune"]          # each verdict names its stage
    assert rep.deciding() == "warns gain_margin_db"
    bad = judge("least_damping", 0.1999, 0.3)
    rep = StageReport("tune", "Tuning", {}, "", True, verdicts=(ok, bad))
    assert rep.status == "fail" and not rep.success
    # a failure no criterion explains (a solver failure) becomes the verdict stage_completed, with the reason
    rep = StageReport("plan", "Plan", {"message": "IPOPT failed: Maximum_Iterations_Exceeded"}, "", False)
    assert rep.status == "fail"
    (v,) = rep.verdicts
    assert (v.name, v.status, v.stage) == ("stage_completed", "fail", "plan")
    assert v.detail == "IPOPT failed: Maximum_Iterations_Exceeded"
    assert v.to_dict()["value"] is None and v.to_dict()["threshold"] is None
    assert rep.deciding() == "IPOPT failed: Maximum_Iterations_Exceeded"
    # a stage that passes has no failing verdict
    assert StageReport("simulate", "Sim", {}, "", True, verdicts=(ok,)).status == "pass"


def test_verdicts_are_ordered_worst_first_and_carry_their_stage():
    vs = [Verdict("a", "pass", 1, 0, ">= 0", stage="plan"), Verdict("b", "fail", -1, 0, ">= 0", stage="tune"),
          Verdict("c", "skipped", math.nan, math.nan, "n/a"), Verdict("d", "warn", 0.01, 0, ">= 0", stage="simulate"),
          Verdict("e", "fail", -2, 0, ">= 0", stage="simulate")]
    assert [v.name for v in ordered(vs)] == ["b", "e", "d", "a", "c"]
    assert vs[1].to_dict()["stage"] == "tune"
    assert vs[1].line() == "fail  tune: b = -1 (>= 0)"
    assert judge("x", 1.0, 0.0).line() == "pass  x = 1 (>= 0)"      # outside the main job: no stage


def _decision(status="fail"):
    """A decision block as Decision.to_dict() gives it: the arm's three tune failures, one warning."""
    def v(name, st, value, thr, rule, stage, detail=""):
        return Verdict(name, st, value, thr, rule, detail, stage)
    verdicts = [v("phase_margin_deg", "fail", 24.42, 30.0, ">= 30 deg (worst over min/nominal/max inertia)", "tune",
                  "joint 3 at max inertia"),
                v("least_damping", "fail", 0.1999, 0.3, ">= 0.3 (six slowest coupled poles)", "tune"),
                v("rms_margin", "warn", 1.092, 1.0, ">= 1 (nominal torque / RMS motor torque, joint 3)",
                  "select-motors"),
                v("gain_margin_db", "pass", 13.31, 6.0, ">= 6 dB", "tune"),
                v("feedback_torque_headroom", "pass", 0.1996, 0.1, ">= 0.1 of max_torque", "plan"),
                v("max_tracking_error_deg", "pass", 0.8354, 1.0, "<= 1 deg", "simulate"),
                v("saturated_fraction", "pass", 0.0, 0.01, "<= 0.01 of the ticks", "simulate")]
    cycle = {"duration_s": 0.6087, "method": "smooth",
             "plan": "smooth: torque budget 0.24 N*m (0.8 x max_torque), max_torque_rate 15 N*m/s",
             "peak_torque_Nm": [0.24, 0.197, 0.24], "max_torque_Nm": [0.3] * 3, "torque_budget_Nm": [0.24] * 3,
             "torque_headroom": [0.2, 0.343, 0.2], "peak_speed_rad_s": [6.0] * 3, "max_speed_rad_s": [6.0] * 3,
             "binding": {"joint": 2, "limit": "speed", "use_of_limit": 1.0, "at_t_s": 0.46, "at_s": 0.75}}
    gains = {"pd_feedforward": {"kp_Nm_rad": [4.75] * 3, "kd_Nms_rad": [0.115] * 3},
             "computed_torque": {"kp_1_s2": 3346.7, "kd_1_s": 80.99}, "rate_hz": 1000.0, "delay_ticks": 1,
             "gain_margin_db": 13.31, "phase_margin_deg": 24.42}
    run = {"max_error_deg": 0.8354, "rms_error_deg": 0.343, "saturated_fraction": [0.0] * 3,
           "peak_torque_Nm": [0.29] * 3, "peak_feedback_torque_Nm": [0.07] * 3}
    tracking = {"sensing": "encoders 16384 counts/rev", "reference": "the planned trajectory",
                "controllers": {"pd_feedforward": run, "computed_torque": dict(run, max_error_deg=0.8034)}}
    before_cycle = dict(cycle, duration_s=0.5706, method="topp", plan="topp: torque limit max_torque 0.3 N*m",
                        torque_headroom=[-0.0032, 0.2, 0.1])
    before = {"cycle": before_cycle, "tracking": {"controllers": {"pd_feedforward": dict(
        run, max_error_deg=0.9292, saturated_fraction=[0.068, 0.0, 0.0])}}}
    drives = [{"margins": {"peak_margin": 4.87, "rms_margin": 1.63},
               "verdicts": [v("peak_margin", "pass", 4.87, 1.0, ">= 1", "select-motors").to_dict(),
                            v("rms_margin", "pass", 1.63, 1.0, ">= 1", "select-motors").to_dict()]}] * 3
    return {"status": status, "cycle": cycle, "gains": gains, "tracking": tracking, "drives": drives,
            "verdicts": [x.to_dict() for x in ordered(verdicts)], "before": before}


def test_the_decision_opens_with_every_failure_then_every_warning():
    md = decision_markdown(_decision())
    lines = [ln for ln in md.splitlines() if ln.strip()]
    assert lines[0] == "**Verdict: FAIL**"
    assert lines[1] == "Failing criteria:"
    assert lines[2] == ("- **fail** tune: `phase_margin_deg` = 24.42, threshold 30 (>= 30 deg (worst over "
                        "min/nominal/max inertia)): joint 3 at max inertia")
    assert lines[3] == "- **fail** tune: `least_damping` = 0.1999, threshold 0.3 (>= 0.3 (six slowest coupled poles))"
    assert lines[4].startswith("Warnings")
    assert lines[5] == ("- **warn** select-motors: `rms_margin` = 1.092, threshold 1 (>= 1 (nominal torque / RMS "
                        "motor torque, joint 3))")
    assert lines[6] == "Of 7 criteria judged: 2 fail, 1 warn, 4 pass."


def test_every_judged_figure_of_the_decision_is_marked():
    md = decision_markdown(_decision())
    assert "worst gain margin 13.3 dB [pass], worst phase margin 24.4 deg [fail]" in md
    assert "pd_feedforward: max 0.835 deg [pass], rms 0.343 deg, saturated 0 % [pass]" in md
    assert "computed_torque: max 0.803 deg, rms" in md                  # no criterion judges it: no mark
    assert "| 20.0 % [pass] |" in md and "| 34.3 % [pass] |" in md      # per-joint torque headroom
    assert "peak_margin 4.87 [pass], rms_margin 1.63 [pass]" in md
    # before (marked against the same thresholds) and after, each plan named by its method and its limits
    assert ("| before: topp: torque limit max_torque 0.3 N*m | 0.5706 | -0.32 [fail] | 0.9292 [warn] | 6.8 [fail] |"
            in md)
    assert ("| after: smooth: torque budget 0.24 N*m (0.8 x max_torque), max_torque_rate 15 N*m/s | 0.6087 | "
            "20 [pass] | 0.8354 [pass] | 0 [pass] |") in md
    assert "torque-only plan" not in md and "torque limit max_torque (N*m)" in md


def test_all_passing_decision_says_so():
    d = _decision("pass")
    d["verdicts"] = [v for v in d["verdicts"] if v["status"] == "pass"]
    lines = [ln for ln in decision_markdown(d).splitlines() if ln.strip()]
    assert lines[:2] == ["**Verdict: PASS**", "Every criterion passes (4 judged; the stages' tables list them)."]


# ----------------------------------------------------------------------------- one vocabulary
@pytest.fixture(scope="module")
def paper_smooth(paper_problem):
    from shoulder_ctrl import timing
    paper_problem.model.compile()
    return timing.plan(paper_problem)           # the shipped [timing]: smooth, torque budget 0.8 x max_torque


def test_plan_table_shows_the_limit_and_the_budget(paper_problem, paper_smooth, tmp_path):
    from shoulder_ctrl import timing
    from shoulder_ctrl.decision import plan_label
    from shoulder_ctrl.report.timing import plan_report
    res = paper_smooth
    assert res.method == "smooth" and res.success, res.message
    fraction = float(paper_problem.raw["timing"]["torque_headroom"])          # 0.8: the budget's fraction
    limit = float(paper_problem.actuators.max_torque[0])                      # 0.3 N*m
    rep = plan_report(res, timing.model_for(paper_problem), tmp_path, actuators=paper_problem.actuators)
    head = next(ln for ln in rep.markdown.splitlines() if ln.startswith("| joint | peak abs torque"))
    cols = [c.strip() for c in head.strip("|").split("|")]
    assert cols[2:4] == ["torque budget (N*m)", "torque limit max_torque (N*m)"]
    row = next(ln for ln in rep.markdown.splitlines() if ln.startswith("| 1 |"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert float(cells[2]) == pytest.approx(fraction * limit, rel=1e-3) and float(cells[3]) == limit
    assert "torque headroom" not in res.message and f"torque budget {fraction:g} x max_torque" in res.message
    assert plan_label(res, paper_problem.actuators).startswith(
        f"smooth: torque budget {fraction * limit:.4g} N*m ({fraction:g} x max_torque)")
    # the torque-only plan of the section is named by its method and by the limits it obeys
    assert (f"topp (torque-only: torque steps at grid points) under the same torque budget "
            f"({fraction * limit:.4g} N*m, {fraction:g} x max_torque): "
            f"{res.details['torque_only_duration_s']:.4f} s") in rep.markdown


def test_the_main_jobs_cycle_is_named_by_the_method_that_made_it(paper_problem, paper_smooth):
    import dataclasses

    import shoulder_ctrl
    from shoulder_ctrl.motors import default_cycles, stage_study, study_settings
    assert default_cycles(paper_problem) == ("plan:smooth", "motion")
    plain = dataclasses.replace(paper_problem, raw={k: v for k, v in paper_problem.raw.items() if k != "timing"})
    assert default_cycles(plain) == ("plan:topp", "motion")
    assert default_cycles(shoulder_ctrl.load_problem(PROBLEMS / "zhang2015_with_arm.toml")) == ("motion",)
    settings = dataclasses.replace(study_settings(paper_problem), cycles=("plan:smooth",))
    res = stage_study(paper_problem, settings, paper_smooth.trajectory, method=paper_smooth.method)
    (cycle,) = [e.cycle for e in res.evaluations]
    assert cycle.name == "plan:smooth"
    assert cycle.period == pytest.approx(paper_smooth.duration_s + settings.dwell, rel=1e-3)


# ----------------------------------------------------------------------------- no raw numeric warnings
def test_prediction_with_fast_reference_and_coulomb_friction_warns_nothing():
    """The smoothed Coulomb friction's slope sech^2(dtheta / s) at 5 rad/s over s = 0.01 rad/s: cosh^2
    overflowed (predict.py: "RuntimeWarning: overflow encountered in square"); the slope is 0 there."""
    import shoulder_ctrl
    from shoulder_ctrl import tuning as T
    prob = shoulder_ctrl.load_problem(PROBLEMS / "zhang2015_with_arm.toml")
    model = prob.model
    model.compile()
    loop = T.LoopSettings(1000.0, 1, False, (2 * math.pi / 40960,) * 3, None, 0.0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")                 # numpy's overflow warning becomes an error
        pred = T.predict_response(model, model, prob.motion, np.full(3, 6.0), np.full(3, 0.15), loop, 0.3)
    assert np.all(np.isfinite(pred["e"])) and np.abs(pred["e"]).max() < 0.05     # rad: tracks, not diverging
