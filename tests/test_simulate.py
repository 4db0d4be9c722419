"""Closed-loop simulation: integrator order, energy and power balance, sensors, actuators,
determinism, stabilisation, saturation, scenarios and the CLI.

Figures measured when these tests were written (paper problem, 1 kHz):
* exact model, exact state, computed torque evaluated at every RK4 stage ("continuous"):
  max orientation error 1.8e-8 deg over 2 s (RK4 with h = 1 ms), 1.1e-9 deg with h = 0.5 ms;
* RK4 step halving at 100 Hz, 1 s: max state error vs 64 substeps 2.1e-6, 1.3e-7, 8.4e-9 with
  1, 2, 4 substeps (ratios 15.9, 16.0: fourth order);
* zero torque, no friction, 10 s of oscillation about the stable equilibrium: energy drift
  4.4e-13 J (|E| = 0.106 J, peak kinetic energy 4.3e-3 J);
* zero-order-hold computed torque: max error 0.0169 deg at 1 kHz, 0.0085 deg at 2 kHz (first
  order in the control period).
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from shoulder_ctrl import InputError, ProblemFileError, load_problem
from shoulder_ctrl.controllers import ComputedTorque, PDFeedforward, QPComputedTorque, ZeroTorque, default_gains
from shoulder_ctrl.scenario import TableReference, load_scenario, read_csv_reference, run_scenario
from shoulder_ctrl.report.simulation import write_outputs
from shoulder_ctrl.simulation import (Disturbance, SensorSettings, SimulationSettings, geodesic_angle,
                                      plant_step_function, simulate)

ROOT = Path(__file__).resolve().parents[1]
PROBLEM = ROOT / "problems" / "zhang2015_shoulder.toml"
SIMS = sorted((ROOT / "sims").glob("*.toml"))
OFFSET_5DEG = (np.radians(5.0), 0.0, 0.0)


@pytest.fixture(scope="module")
def problem():
    p = load_problem(PROBLEM)
    p.model.compile()
    return p


@pytest.fixture(scope="module")
def model(problem):
    return problem.model


class Hold:
    """A reference that holds one posture at rest."""

    def __init__(self, psi, duration=10.0):
        self.psi = np.asarray(psi, float)
        self.duration = duration

    def sample(self, t):
        n = len(t)
        return np.tile(self.psi, (n, 1)), np.zeros((n, 3)), np.zeros((n, 3))


# ----------------------------------------------------------------------------- integrator
def test_exact_model_exact_state_computed_torque_tracks_at_integrator_level(problem, model):
    ct = ComputedTorque(model, 900.0, 60.0)
    errs = []
    for substeps in (1, 2):
        r = simulate(model, ct, problem.motion, SimulationSettings(duration=2.0, substeps=substeps,
                                                                   sampling="continuous"))
        assert r.success, r.message
        errs.append(r.metrics()["max_error_deg"])
    assert errs[0] < 1e-7          # measured 1.8e-8 deg
    assert 10 < errs[0] / errs[1] < 25     # and it is the integrator's: it falls as h^4


def test_rk4_step_halving_is_fourth_order(problem, model):
    pd = PDFeedforward(model, *default_gains(model, "pd_feedforward"))
    runs = {}
    for substeps in (1, 2, 4, 64):
        r = simulate(model, pd, problem.motion, SimulationSettings(duration=1.0, control_rate=100.0, method="python",
                                                                   substeps=substeps, initial_offset=OFFSET_5DEG))
        runs[substeps] = np.hstack([r.psi, r.dpsi])
    e = [np.abs(runs[s] - runs[64]).max() for s in (1, 2, 4)]
    for a, b in zip(e, e[1:]):
        assert 12 < a / b < 20, e


def test_zero_order_hold_error_is_first_order_in_the_control_period(problem, model):
    ct = ComputedTorque(model, 900.0, 60.0)
    err = [simulate(model, ct, problem.motion, SimulationSettings(duration=1.0, control_rate=rate)).metrics()
           ["max_error_deg"] for rate in (1000.0, 2000.0)]
    assert 1.8 < err[0] / err[1] < 2.2
    assert err[0] < 0.03           # measured 0.0169 deg at 1 kHz


def test_energy_is_conserved_without_torque_and_friction(model):
    assert not model.mechanism.actuators.has_friction
    equilibrium = [0.0475, 0.2991, 1.8842]      # minimum of the potential energy (not singular)
    r = simulate(model, ZeroTorque(model), Hold(equilibrium), SimulationSettings(
        duration=10.0, initial_rate_offset=(1.0, -1.0, 1.0)))
    assert r.success, r.message
    kinetic = model.np.kinetic_energy(r.psi, r.dpsi)
    assert kinetic.max() > 1e-3                       # it really moves (swings of +-0.65 rad)
    drift = np.abs(r.energy - r.energy[0]).max()
    # against the kinetic energy exchanged (|E| has an arbitrary zero): measured 5.7e-13 J of 4.3e-3 J
    assert drift < 2e-8 * kinetic.max()


def test_power_balance_per_tick(problem, model):
    """With the torque held over a tick and no friction, the work tau_k . (theta_k+1 - theta_k)
    equals the change of kinetic + potential energy over the tick."""
    ct = ComputedTorque(model, 900.0, 60.0)
    r = simulate(model, ct, problem.motion, SimulationSettings(duration=1.0, initial_offset=OFFSET_5DEG))
    theta = np.unwrap(np.vstack([r.theta, model.np.ik(r.final_psi)]), axis=0)
    energy = np.append(r.energy, model.np.kinetic_energy(r.final_psi, r.final_dpsi)
                       + model.np.potential_energy(r.final_psi))
    work = np.sum(r.tau * np.diff(theta, axis=0), axis=1)
    residual = np.diff(energy) - work
    assert np.abs(work).max() > 1e-4
    assert np.abs(residual).max() < 1e-10 * max(1.0, np.abs(work).max() * 1e3)


def test_compiled_and_python_paths_agree(problem, model):
    ct = ComputedTorque(model, 900.0, 60.0)
    s = SimulationSettings(duration=0.7, initial_offset=OFFSET_5DEG, actuator_lag=0.002,
                           disturbance=Disturbance((0.05, 0.0, -0.05), 0.2, 0.1))
    a = simulate(model, ct, problem.motion, replace(s, method="compiled"))
    b = simulate(model, ct, problem.motion, replace(s, method="python"))
    assert a.method == "compiled" and b.method == "python"
    np.testing.assert_allclose(a.psi, b.psi, rtol=0, atol=1e-12 * max(1.0, np.abs(b.psi).max()))   # rad (measured: identical)
    np.testing.assert_allclose(a.tau, b.tau, rtol=0, atol=5e-12 * np.abs(b.tau).max())   # rounding, of |tau|


# ----------------------------------------------------------------------------- actuators
def test_torque_lag_is_the_exact_first_order_response(model):
    lag, dt = 0.004, 1e-3
    step = plant_step_function(model, dt, 1, lag, np.full(3, 0.3), True)
    x = np.concatenate([[0.1, 0.2, 0.3], np.zeros(3), [0.0, 0.1, -0.1]])
    cmd = np.array([0.2, 0.5, -0.05])              # joint 2 above the 0.3 N*m limit
    x_next, tau_sat = (np.asarray(v).reshape(-1) for v in step(x, np.concatenate([cmd, np.zeros(3)])))
    np.testing.assert_allclose(tau_sat, [0.2, 0.3, -0.05])
    expected = tau_sat + (x[6:9] - tau_sat) * np.exp(-dt / lag)
    np.testing.assert_allclose(x_next[6:9], expected, rtol=1e-14)


def test_disturbance_pulse_acts_only_during_its_window(problem, model):
    ct = ComputedTorque(model, 900.0, 60.0)
    base = SimulationSettings(duration=0.6)
    a = simulate(model, ct, problem.motion, base)
    b = simulate(model, ct, problem.motion, replace(base, disturbance=Disturbance((0.1, 0.0, 0.0), 0.3, 0.05)))
    k0 = int(round(0.3 / a.dt))
    np.testing.assert_array_equal(a.psi[:k0 + 1], b.psi[:k0 + 1])
    assert b.error_deg[k0 + 10:k0 + 80].max() > 10 * a.error_deg[k0 + 10:k0 + 80].max()


# ----------------------------------------------------------------------------- sensors
def test_encoder_readings_are_quantised_and_delayed(problem, model):
    ct = ComputedTorque(model, 900.0, 60.0)
    cpr, delay = 4096, 3
    sensors = SensorSettings("encoders", counts_per_rev=cpr, delay_ticks=delay, velocity_cutoff=None)
    r = simulate(model, ct, problem.motion, SimulationSettings(duration=0.3, sensors=sensors))
    assert r.success, r.message
    res = 2 * np.pi / cpr
    theta_m = model.np.ik(r.psi_est)           # FK then IK recovers the readings
    counts = theta_m / res
    np.testing.assert_allclose(counts, np.round(counts), atol=1e-6)
    # the reading at tick k is the true angle at tick k - delay, rounded to the nearest count
    true = r.theta[:-delay]
    np.testing.assert_array_less(np.abs(np.angle(np.exp(1j * (theta_m[delay:] - true)))), res / 2 + 1e-9)


def test_exact_readings_through_fk_recover_the_state(problem, model):
    ct = ComputedTorque(model, 900.0, 60.0)
    sensors = SensorSettings("encoders", counts_per_rev=0, delay_ticks=0, velocity_cutoff=None)
    r = simulate(model, ct, problem.motion, SimulationSettings(duration=0.3, sensors=sensors,
                                                               initial_offset=OFFSET_5DEG))
    np.testing.assert_allclose(r.psi_est, r.psi, atol=1e-9)
    # backward differences of exact angles: dpsi_est lags by half a tick, an O(dt) error
    assert np.abs(r.dpsi_est - r.dpsi).max() < 0.05


def test_reruns_with_noise_are_bit_identical_and_seeds_matter(problem, model):
    pd = PDFeedforward(model, *default_gains(model, "pd_feedforward"))
    sensors = SensorSettings("encoders", counts_per_rev=65536, noise_std=2e-4, delay_ticks=1,
                             velocity_cutoff=150.0, seed=5)
    s = SimulationSettings(duration=0.5, sensors=sensors, initial_offset=OFFSET_5DEG)
    a = simulate(model, pd, problem.motion, s)
    b = simulate(model, pd, problem.motion, s)
    for name in ("psi", "dpsi", "psi_est", "tau_cmd", "tau"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    c = simulate(model, pd, problem.motion, replace(s, sensors=replace(sensors, seed=6)))
    assert not np.array_equal(a.tau_cmd, c.tau_cmd)


# ----------------------------------------------------------------------------- controllers in the loop
@pytest.mark.parametrize("kind", ["pd_feedforward", "computed_torque", "qp_computed_torque"])
def test_each_controller_stabilises_the_paper_motion_from_5_degrees(problem, model, kind):
    from shoulder_ctrl.controllers import make_controller
    ctrl = make_controller(kind, model)
    r = simulate(model, ctrl, problem.motion, SimulationSettings(duration=2.0, initial_offset=OFFSET_5DEG))
    assert r.success, r.message
    err = r.error_deg
    assert err[0] == pytest.approx(5.0, rel=1e-3)
    k1 = int(round(1.0 / r.dt))
    assert err[k1:].max() < 0.05      # measured about 0.02 deg for each law
    assert np.all(np.abs(r.tau) <= r.tau_max)


def test_saturation_and_the_qp_never_exceed_the_limits(problem, model):
    big = (np.radians(25.0), np.radians(-15.0), 0.0)
    s = SimulationSettings(duration=0.6, initial_offset=big)
    ct = simulate(model, ComputedTorque(model, 900.0, 60.0), problem.motion, s)
    assert max(ct.metrics()["saturated_fraction"]) > 0.02        # the limits were hit
    assert np.abs(ct.tau_cmd).max() > 0.3
    assert np.all(np.abs(ct.tau) <= ct.tau_max)                   # delivered torque never beyond
    qp = simulate(model, QPComputedTorque(model, 900.0, 60.0), problem.motion, s)
    assert qp.success, qp.message
    assert np.all(np.abs(qp.tau_cmd) <= qp.tau_max)               # the QP never commands beyond
    assert qp.qp["active_ticks"] > 10 and qp.qp["failures"] == 0
    assert np.isclose(np.abs(qp.tau_cmd).max(), 0.3)
    assert qp.metrics()["saturated_fraction"] == [0.0, 0.0, 0.0]


def test_divergence_is_a_failed_result_not_an_exception(model):
    r = simulate(model, ZeroTorque(model), Hold([0.0, 0.0, 0.0]), SimulationSettings(duration=1.0))
    assert not r.success
    assert "non-finite" in r.message or "singular" in r.message


# ----------------------------------------------------------------------------- metrics
def test_geodesic_angle():
    psi = np.array([[0.0, 0.0, 0.0], [0.3, -0.2, 0.1]])
    other = psi + np.array([[0.0, 0.0, 0.01], [0.0, 0.0, 0.0]])
    # from entries of unit rotation matrices: rounding a few eps of 1 rad
    np.testing.assert_allclose(geodesic_angle(psi, other), [0.01, 0.0], atol=16 * np.finfo(float).eps)
    # against scipy's rotations: R = Rz Ry Rx is the intrinsic "ZYX" sequence
    from scipy.spatial.transform import Rotation
    rng = np.random.default_rng(2)
    a, b = rng.uniform(-3, 3, (50, 3)), rng.uniform(-3, 3, (50, 3))
    expected = (Rotation.from_euler("ZYX", a).inv() * Rotation.from_euler("ZYX", b)).magnitude()
    # angles up to pi rad; the two paths (rotation matrices here, quaternions in scipy) round apart by a
    # few eps of that scale (measured 4.4e-16 rad)
    np.testing.assert_allclose(geodesic_angle(a, b), expected, atol=64 * np.finfo(float).eps * np.pi)


def test_outputs(problem, model, tmp_path):
    r = simulate(model, ComputedTorque(model, 900.0, 60.0), problem.motion,
                 SimulationSettings(duration=0.2), name="demo")
    files = write_outputs(r, tmp_path, json_path=tmp_path / "extra.json")
    names = {f.name for f in files}
    assert {"demo.csv", "demo.json", "extra.json", "demo_tracking.png", "demo_error.png",
            "demo_torque.png"} <= names
    s = json.loads((tmp_path / "demo.json").read_text())
    for key in ("rms_error_deg", "max_error_deg", "peak_torque", "rms_torque", "saturated_fraction", "success"):
        assert key in s
    assert len(s["peak_torque"]) == 3 and s["success"] is True
    header = (tmp_path / "demo.csv").read_text().splitlines()[0].split(",")
    assert header[0] == "t" and "error_deg" in header and "tau3" in header


# ----------------------------------------------------------------------------- scenarios
@pytest.mark.parametrize("path", SIMS, ids=[p.stem for p in SIMS])
def test_every_shipped_scenario_runs(path):
    sc = load_scenario(path)
    if sc.reference["kind"] == "plan":
        pytest.importorskip("shoulder_ctrl.timing", reason="reference.kind = 'plan' needs shoulder_ctrl.timing")
    r = run_scenario(sc)
    assert r.success, r.message
    s = r.summary()
    assert np.isfinite(s["rms_error_deg"]) and np.isfinite(s["max_error_deg"])
    assert np.all(np.abs(r.tau) <= r.tau_max)
    if sc.name.startswith("topp"):
        # the cycle uses the full torque (to OSQP's tolerance, eps = 1e-7, for the QP law): of max_torque
        assert s["peak_torque"] == pytest.approx(r.tau_max, rel=3e-6)
    if sc.name == "topp_cycle_saturation":
        assert max(s["saturated_fraction"]) > 0                          # saturation is active
    if sc.name == "arm_payload_mismatch":
        assert r.settings["sensors"]["kind"] == "encoders"


def test_mismatch_scenario_builds_a_heavier_plant():
    from shoulder_ctrl.scenario import plant_model_for
    sc = load_scenario(ROOT / "sims" / "arm_payload_mismatch.toml")
    nominal = sc.problem.mechanism.payload
    assert sc.plant_payload.mass == pytest.approx(1.2 * nominal.mass)
    np.testing.assert_allclose(sc.plant_payload.inertia, 1.2 * nominal.inertia)
    plant = plant_model_for(sc, sc.problem.model)
    psi = np.array([0.2, 0.1, -0.1])
    g_nom = sc.problem.model.np.gravity(psi)
    g_plant = plant.np.gravity(psi)
    assert np.linalg.norm(g_plant) > np.linalg.norm(g_nom)
    # computed torque with the nominal model: exact on the nominal plant up to the hold error,
    # visibly worse on the heavier one
    model = sc.problem.model
    ct = ComputedTorque(model, 900.0, 60.0)
    s = SimulationSettings(duration=1.0)
    same = simulate(model, ct, sc.problem.motion, s).metrics()["rms_error_deg"]
    heavier = simulate(model, ct, sc.problem.motion, s, plant_model=plant).metrics()["rms_error_deg"]
    assert heavier > 5 * same


def test_pipeline_stage_tracks_the_trajectory_with_the_tuned_gains(problem, tmp_path):
    from shoulder_ctrl.pipeline import _simulate as simulate_stage
    from shoulder_ctrl.simulation import STAGE_CONTROLLERS
    trajectory = Hold([0.1, -0.1, 0.2], duration=0.2)
    gains = {"pd_feedforward": {"kp": [1.0] * 3, "kd": [0.05] * 3},
             "computed_torque": {"kp": [400.0] * 3, "kd": [40.0] * 3}, "rate_hz": 500.0}
    rep = simulate_stage(problem, tmp_path, {"trajectory": trajectory, "gains": gains}, extra_time=0.1)
    assert rep.success and rep.name == "simulate"
    assert rep.summary["rate_hz"] == 500.0 and rep.summary["reference"] == "the planned trajectory"
    for kind in STAGE_CONTROLLERS:
        run = rep.summary["runs"][kind]
        assert run["gains"] == "tuned" and run["duration"] == pytest.approx(0.3)
        assert (tmp_path / f"sim_{kind}.csv").is_file() and (tmp_path / f"sim_{kind}_torque.png").is_file()
    assert rep.summary["runs"]["qp_computed_torque"]["controller"]["kp"] == [400.0] * 3


def _write(tmp_path, text, name="s.toml"):
    p = tmp_path / name
    p.write_text(f'problem = "{PROBLEM.as_posix()}"\n' + text)
    return p


@pytest.mark.parametrize("text, match", [
    ('[controller]\nkind = "pid"\n', r"controller.kind = 'pid': must be one of"),
    ('[controller]\nkind = "computed_torque"\nkp = 1\nkd = 1\ngain = 3\n', r"controller.gain: unknown key"),
    ('[controller]\nkind = "computed_torque"\nkp = 1\nkd = 1\nbandwidth = 3\n', r"not both"),
    ('[controller]\nkind = "computed_torque"\n[control]\nrate = -5\n', r"control.rate = -5: must be > 0"),
    ('[controller]\nkind = "computed_torque"\n[sensors]\nkind = "encoders"\ndelay_ticks = 1.5\n',
     r"sensors.delay_ticks = 1.5: must be an integer"),
    ('[controller]\nkind = "computed_torque"\n[mismatch]\npayload_scale = 1.2\n', r"has no \[payload\] to scale"),
    ('[controller]\nkind = "computed_torque"\n[initial]\noffset = [0.1, 0.2]\n', r"initial.offset = .*must have 3"),
    ('[controller]\nkind = "qp_computed_torque"\n[control]\nmethod = "compiled"\n', r"control.method = 'compiled'"),
    ('[controller]\nkind = "computed_torque"\n[reference]\nkind = "csv"\nfile = "nope.csv"\n',
     r"reference.file = .*file not found"),
    ('[controller]\nkind = "computed_torque"\nspeed = 3\n', r"speed: unknown key"),
])
def test_bad_scenarios_are_one_line_errors(tmp_path, text, match):
    with pytest.raises(ProblemFileError, match=match) as info:
        load_scenario(_write(tmp_path, text))
    assert "\n" not in str(info.value)
    assert "s.toml" in str(info.value)


def test_csv_reference_reproduces_the_motion(problem, model, tmp_path):
    t = np.arange(0.0, 1.0 + 1e-9, 0.002)
    psi, dpsi, ddpsi = problem.motion.sample(t)
    rows = np.column_stack([t, psi, dpsi, ddpsi])
    header = "t,alpha,beta,gamma,dalpha,dbeta,dgamma,ddalpha,ddbeta,ddgamma"
    np.savetxt(tmp_path / "ref.csv", rows, delimiter=",", header=header, comments="")
    ref = read_csv_reference(tmp_path / "ref.csv")
    assert isinstance(ref, TableReference) and ref.duration == pytest.approx(1.0)
    tt = np.linspace(0, 1, 777)
    for a, b in zip(ref.sample(tt), problem.motion.sample(tt)):
        np.testing.assert_allclose(a, b, atol=2e-3 * max(1.0, np.abs(b).max()))
    sc_path = _write(tmp_path, '[reference]\nkind = "csv"\nfile = "ref.csv"\n[controller]\nkind = "computed_torque"\n'
                               'kp = 900\nkd = 60\n')
    r = run_scenario(sc_path)
    assert r.success and r.metrics()["max_error_deg"] < 0.05
    (tmp_path / "bad.csv").write_text("t,alpha,beta\n0,0,0\n")
    with pytest.raises(ProblemFileError, match="must have columns t, alpha, beta, gamma"):
        read_csv_reference(tmp_path / "bad.csv")


def test_settings_validation():
    with pytest.raises(InputError, match="substeps = 0"):
        SimulationSettings(substeps=0)
    with pytest.raises(InputError, match="sampling = 'continuous' needs"):
        SimulationSettings(sampling="continuous", sensors=SensorSettings("encoders"))
    with pytest.raises(InputError, match="sensors.kind = 'camera'"):
        SensorSettings("camera")


def test_compiled_method_needs_a_symbolic_law(problem, model):
    s = SimulationSettings(duration=0.1, method="compiled")
    with pytest.raises(InputError, match="method = 'compiled' needs a controller with a symbolic law"):
        simulate(model, QPComputedTorque(model, 1.0, 1.0), problem.motion, s)


@pytest.mark.parametrize("cpr, noise, delay, cutoff", [(0, 0.0, 0, None), (0, 0.0, 2, 150.0),
                                                       (131072, 1e-4, 1, 200.0)])
def test_compiled_encoder_path_agrees_with_the_python_loop(problem, model, cpr, noise, delay, cutoff):
    pd = PDFeedforward(model, *default_gains(model, "pd_feedforward"))
    sensors = SensorSettings("encoders", counts_per_rev=cpr, noise_std=noise, delay_ticks=delay,
                             velocity_cutoff=cutoff, seed=3)
    s = SimulationSettings(duration=0.6, sensors=sensors, initial_offset=OFFSET_5DEG)
    a = simulate(model, pd, problem.motion, replace(s, method="compiled"))
    b = simulate(model, pd, problem.motion, replace(s, method="python"))
    assert a.success and b.success and a.method == "compiled"
    if cpr == 0:      # no rounding: the two evaluations agree to rounding error
        np.testing.assert_allclose(a.psi, b.psi, rtol=0, atol=1e-10)
        np.testing.assert_allclose(a.psi_est, b.psi_est, rtol=0, atol=1e-10)
        # of |tau_cmd|: the FK estimates differ by Newton's stopping tolerance (measured 2e-14 N*m)
        np.testing.assert_allclose(a.tau_cmd, b.tau_cmd, rtol=0, atol=5e-9 * np.abs(b.tau_cmd).max())
    else:             # a reading exactly at a count boundary may round differently in the two
        np.testing.assert_allclose(a.psi, b.psi, rtol=0, atol=1e-6)
        assert a.metrics()["rms_error_deg"] == pytest.approx(b.metrics()["rms_error_deg"], rel=1e-3)


# ----------------------------------------------------------------------------- CLI
def test_cli_simulate(tmp_path):
    from typer.testing import CliRunner
    from shoulder_ctrl.cli import app
    runner = CliRunner()
    res = runner.invoke(app, ["simulate", str(ROOT / "sims" / "paper_computed_torque.toml"), "--out",
                              str(tmp_path / "o"), "--json", str(tmp_path / "s.json")])
    assert res.exit_code == 0, res.output
    s = json.loads((tmp_path / "s.json").read_text())
    assert s["success"] and s["rms_error_deg"] < 1.0
    assert (tmp_path / "o" / "paper_computed_torque.csv").is_file()
    bad = _write(tmp_path, '[controller]\nkind = "pid"\n')
    res = runner.invoke(app, ["simulate", str(bad)])
    assert res.exit_code == 2
    assert "controller.kind = 'pid'" in res.output
    res = runner.invoke(app, ["simulate", str(ROOT / "sims" / "paper_computed_torque.toml"), "--method", "fast"])
    assert res.exit_code == 2


def test_cli_simulate_refuses_a_problem_file_with_a_clear_reason():
    from typer.testing import CliRunner
    from shoulder_ctrl.cli import app
    res = CliRunner().invoke(app, ["simulate", str(ROOT / "problems" / "zhang2015_shoulder.toml")])
    assert res.exit_code == 2
    assert "this is a problem file, not a scenario" in res.stderr and "Traceback" not in res.output
