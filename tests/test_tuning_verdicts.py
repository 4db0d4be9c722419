"""The tuning stage's verdicts (issue 11): explicit thresholds, pass / warn / fail, NaN handled, honest CLI."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from shoulder_ctrl import tuning as T
from shoulder_ctrl.criteria import DEFAULT_CRITERIA
from shoulder_ctrl.tuning.verdicts import _bandwidth_verdict

from conftest import PAPER_PROBLEM, PROBLEMS

WITH_ARM = PROBLEMS / "zhang2015_with_arm.toml"


@pytest.fixture(scope="module")
def paper_tuning(paper_problem):
    paper_problem.model.compile()
    return T.tune(paper_problem)


@pytest.fixture(scope="module")
def arm_tuning():
    import shoulder_ctrl
    prob = shoulder_ctrl.load_problem(WITH_ARM)
    prob.model.compile()
    return T.tune(prob, T.DesignTarget(bandwidth_hz=15.0))


def _by_name(result):
    return {v.name: v for v in result.verdicts}


def test_paper_defaults_pass(paper_tuning):
    v = _by_name(paper_tuning)
    assert set(v) == {"gain_margin_db", "phase_margin_deg", "least_damping", "max_pole_modulus"}
    assert all(x.status == "pass" for x in v.values()), [x.line() for x in v.values()]
    assert paper_tuning.success and paper_tuning.status == "pass"
    assert v["phase_margin_deg"].value == pytest.approx(paper_tuning.phase_margin_deg_min)
    assert v["max_pole_modulus"].value == pytest.approx(paper_tuning.coupled_spectral_radius.max())
    assert v["phase_margin_deg"].threshold == DEFAULT_CRITERIA["phase_margin_deg"]
    s = paper_tuning.summary()
    assert s["status"] == "pass" and len(s["verdicts"]) == 4
    json.dumps(s["verdicts"])


def test_tighter_criterion_warns(paper_tuning):
    pm = paper_tuning.phase_margin_deg_min                  # 48.5 deg
    r = T.judged(paper_tuning, {"phase_margin_deg": pm - 0.05 * pm})
    v = _by_name(r)
    assert v["phase_margin_deg"].status == "warn"
    assert r.success and r.status == "warn"
    r = T.judged(paper_tuning, {"phase_margin_deg": pm + 1.0})
    assert _by_name(r)["phase_margin_deg"].status == "fail" and not r.success
    assert r.message.startswith("criteria failed: phase_margin_deg")


def test_with_arm_at_15_hz_fails(arm_tuning):
    v = _by_name(arm_tuning)
    assert v["phase_margin_deg"].status == "fail" and v["phase_margin_deg"].value == pytest.approx(23.46, abs=0.05)
    assert v["least_damping"].status == "fail" and v["least_damping"].value == pytest.approx(0.0678, abs=1e-3)
    assert v["gain_margin_db"].status == "pass"
    assert not arm_tuning.success and arm_tuning.design_success
    assert "phase_margin_deg" in arm_tuning.message and "least_damping" in arm_tuning.message


def test_nan_figures_fail_with_a_reason(paper_tuning):
    from dataclasses import replace
    r = T.judged(replace(paper_tuning, verification={"rows": [], "note": "verification in simulation failed: boom"}))
    v = _by_name(r)["bandwidth_agreement"]
    assert v.status == "fail" and math.isnan(v.value)
    assert v.detail == "could not be computed: verification in simulation failed: boom"
    assert "nan" not in v.line().lower()
    row = {"case": "offset at home", "condition": "nominal", "joint": 1, "quantity": "bandwidth (Hz)",
           "predicted, per-joint loop": float("nan"), "predicted, linearised coupled": float("nan"),
           "simulated": 10.0}
    v = _bandwidth_verdict({"rows": [row]}, 0.2)
    assert v.status == "fail" and v.detail.startswith("could not be computed: no finite")
    bad = replace(paper_tuning, coupled_poles=np.full_like(paper_tuning.coupled_poles, np.nan))
    assert _by_name(T.judged(bad))["least_damping"].detail.startswith("could not be computed")


def test_bandwidth_gap_verdict():
    row = {"case": "offset at home", "condition": "nominal", "joint": 3, "quantity": "bandwidth (Hz)",
           "predicted, per-joint loop": 15.0, "predicted, linearised coupled": 1.68, "simulated": 13.7}
    v = _bandwidth_verdict({"rows": [row]}, 0.2)
    assert v.status == "fail" and v.value == pytest.approx(abs(1.68 - 13.7) / 13.7)
    assert "predicted (linearised coupled) 1.68 Hz, simulated 13.7 Hz" in v.detail
    ok = dict(row, **{"predicted, linearised coupled": 14.0})
    assert _bandwidth_verdict({"rows": [ok]}, 0.2).status == "pass"
    far = dict(row, **{"predicted, linearised coupled": float("nan"), "predicted, per-joint loop": 11.2})
    v = _bandwidth_verdict({"rows": [far]}, 0.2)                  # falls back to the per-joint loop: warn
    assert v.status == "warn" and "per-joint loop" in v.detail


def test_prediction_with_coulomb_friction_matches_simulation(arm_tuning):
    """zhang2015_with_arm has 0.01 N*m Coulomb friction smoothed over 0.01 rad/s: linearised at rest,
    it would be 1 N*m*s/rad of damping and the predicted bandwidth 1.68 Hz instead of the simulated 13.7 Hz."""
    import shoulder_ctrl
    from shoulder_ctrl.controllers import make_controller
    from shoulder_ctrl.simulation import SimulationSettings, simulate
    from shoulder_ctrl.tuning.verification import _sim_loop
    prob = shoulder_ctrl.load_problem(WITH_ARM)
    model = prob.model
    model.compile()
    r, t = arm_tuning, arm_tuning.target
    sens, _ = _sim_loop(t)
    loop = T.LoopSettings(t.rate_hz, t.delay_ticks, sens.is_exact, (0.0,) * 3, t.velocity_filter_hz, t.actuator_lag)
    off = np.linalg.solve(model.np.velocity_map(np.zeros(3)), np.full(3, math.radians(1.0)))
    ref = T.HoldReference((0.0, 0.0, 0.0), 0.3)
    tmax = np.asarray(prob.actuators.max_torque, float)
    pred = T.predict_response(model, model, ref, r.kp, r.kd, loop, 0.3, off, tmax)
    sim = simulate(model, make_controller("pd_feedforward", model, r.kp, r.kd), ref,
                   SimulationSettings(duration=0.3, control_rate=t.rate_hz, sensors=sens, initial_offset=tuple(off)))
    e_sim = -sim.joint_error
    for j in range(3):
        bw_p = T.bandwidth_from_step(pred["t"], 1 - pred["e"][:, j] / pred["e"][0, j])
        bw_s = T.bandwidth_from_step(sim.t, 1 - e_sim[:, j] / e_sim[0, j])
        assert bw_p == pytest.approx(bw_s, rel=0.05)


def test_cli_tune_fails_on_failing_criteria(tmp_path):
    from typer.testing import CliRunner
    from shoulder_ctrl.cli import app
    res = CliRunner().invoke(app, ["tune", str(WITH_ARM), "--bandwidth", "15", "--out", str(tmp_path / "t"),
                                   "--json", str(tmp_path / "t.json")])
    assert res.exit_code == 1, res.output
    assert "fail  phase_margin_deg = 23.46 (>= 30 deg" in res.stdout
    assert "pass  gain_margin_db" in res.stdout
    assert "criteria failed: phase_margin_deg" in res.stdout
    assert "tune: workspace survey (" in res.stderr and "tune: verdicts (" in res.stderr
    s = json.loads((tmp_path / "t.json").read_text())
    assert s["status"] == "fail"
    report = (tmp_path / "t" / "tune_report.md").read_text()
    assert "| criterion | value | threshold | rule | status | detail |" in report
    assert "| phase_margin_deg | 23.46 | 30 |" in report


@pytest.mark.parametrize("args, match", [
    (["--bandwidth", "200"], "--bandwidth = 200 Hz: above the largest closed-loop bandwidth"),
    (["--damping", "-1"], "--damping = -1.0: must be a finite number > 0"),
    (["--bandwidth", "3", "--settling", "0.2"], "--bandwidth = 3 and --settling = 0.2: give one target"),
])
def test_cli_tune_errors_name_the_option(tmp_path, args, match):
    from typer.testing import CliRunner
    from shoulder_ctrl.cli import app
    res = CliRunner().invoke(app, ["tune", str(PAPER_PROBLEM), "--out", str(tmp_path), *args])
    assert res.exit_code == 2
    assert match in res.stderr
    assert "bandwidth_hz" not in res.stderr and "settling_time" not in res.stderr
