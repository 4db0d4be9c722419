"""The QP computed-torque law's C loop (simulation.qp_compiled) against the Python loop, tick by tick."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from shoulder_ctrl import codegen, load_problem
from shoulder_ctrl.controllers import QPComputedTorque
from shoulder_ctrl.scenario import load_scenario, run_scenario
from shoulder_ctrl.simulation import Disturbance, SensorSettings, SimulationSettings, simulate

ROOT = Path(__file__).resolve().parents[1]

needs_cc = pytest.mark.skipif(codegen.compiler() is None,
                              reason="no C compiler (or SHOULDER_CTRL_JIT=0): the QP loop cannot be compiled")

#: agreement of the C loop's torques with the Python loop's, N*m (OSQP's tolerance is 1e-7)
TOL = 1e-8

#: statistics that must be the same tick for tick
SAME_STATS = ("ticks", "iterations_median", "iterations_max", "active_ticks", "failures")


def _agree(c, py):
    assert c.method == "compiled_qp" and py.method == "python"
    assert c.success == py.success, (c.message, py.message)
    assert len(c.t) == len(py.t)
    dtau = np.abs(c.tau_cmd - py.tau_cmd).max()
    assert dtau <= TOL, f"max |tau_C - tau_python| = {dtau:.3g} N*m > {TOL:g}"
    assert np.abs(c.psi - py.psi).max() <= 1e-9
    for key in SAME_STATS:
        assert c.qp[key] == py.qp[key], key
    assert c.qp["max_clip_Nm"] == pytest.approx(py.qp["max_clip_Nm"], abs=1e-12)
    return dtau


@needs_cc
@pytest.mark.parametrize("name", ["paper_qp_computed_torque",
                                  pytest.param("topp_cycle_qp", marks=pytest.mark.slow)])
def test_c_loop_matches_the_python_loop_on_the_shipped_scenarios(name):
    sc = load_scenario(ROOT / "sims" / f"{name}.toml")
    c = run_scenario(sc)
    py = run_scenario(sc, method="python")
    assert c.success, c.message
    dtau = _agree(c, py)
    print(f"{name}: max |tau_C - tau_python| = {dtau:.2e} N*m over {len(c.t)} ticks")
    if name == "topp_cycle_qp":
        assert c.qp["active_ticks"] > 0                      # the limits bind: the QP is not trivial


@pytest.fixture(scope="module")
def problem():
    return load_problem(ROOT / "problems" / "zhang2015_shoulder.toml")


@needs_cc
@pytest.mark.parametrize("substeps, lag", [(2, 0.002), (3, 0.0)])
def test_c_loop_with_lag_substeps_disturbance_and_active_limits(problem, substeps, lag):
    model = problem.model.compile()
    ctrl = QPComputedTorque(model, 900.0, 60.0)
    s = SimulationSettings(duration=0.4, substeps=substeps, actuator_lag=lag,
                           initial_offset=(np.radians(25.0), np.radians(-15.0), 0.0),
                           disturbance=Disturbance((0.05, -0.05, 0.02), 0.1, 0.05))
    c = simulate(model, ctrl, problem.motion, s)
    py = simulate(model, ctrl, problem.motion, replace(s, method="python"))
    assert c.success, c.message
    _agree(c, py)
    assert c.qp["active_ticks"] > 10
    assert np.all(np.abs(c.tau_cmd) <= c.tau_max)


def test_encoders_and_explicit_python_keep_the_python_loop(problem):
    model = problem.model
    ctrl = QPComputedTorque(model, 900.0, 60.0)
    s = SimulationSettings(duration=0.02)
    assert simulate(model, ctrl, problem.motion, replace(s, method="python")).method == "python"
    enc = replace(s, sensors=SensorSettings("encoders", counts_per_rev=131072))
    assert simulate(model, ctrl, problem.motion, enc).method == "python"


def _lossy(problem, backlash: float = 0.0):
    """The paper's shoulder with a geared drive of efficiency 0.75 at every joint (the catalogue's maxon
    EC 45 flat + GP 32 C 23:1), its backlash as given."""
    from shoulder_ctrl.drives import drive_from_catalog
    from shoulder_ctrl.motors.catalog import load_catalog
    from shoulder_ctrl.selection_loop import problem_with_drives
    d = replace(drive_from_catalog(load_catalog(), "maxon-EC45flat-50W-18V-651606", "maxon-GP32C-166936"),
                backlash=backlash)
    q = problem_with_drives(problem, (d,) * 3)
    assert q.actuators.has_losses
    return q


@needs_cc
def test_qp_is_the_computed_torque_through_the_drive_when_no_limit_binds(problem):
    """With gear losses and no limit active, the QP's optimum is the computed torque itself, so its command
    is ComputedTorque's: the joint torque through the drive (the efficiency compensated while the load
    back-drives the gear). Before, the QP commanded the joint torque uncompensated (1.54 deg tracking on the
    main job's drive against computed torque's 0.56 deg). Both laws are run in their compiled loops; the
    commands agree to the rounding of two code paths (1e-9 of the peak command)."""
    from shoulder_ctrl.controllers import ComputedTorque
    q = _lossy(problem)
    model = q.model.compile()
    qp = QPComputedTorque(model, 900.0, 60.0)
    ct = ComputedTorque(model, 900.0, 60.0)
    s = SimulationSettings(duration=1.5, initial_offset=(np.radians(3.0), np.radians(-2.0), 0.0))
    a = simulate(model, qp, q.motion, s)
    b = simulate(model, ct, q.motion, s)
    assert a.method == "compiled_qp" and a.success and b.success
    assert a.qp["active_ticks"] == 0                          # no limit binds: the QP is not solved
    scale = np.abs(b.tau_cmd).max()
    assert np.abs(a.tau_cmd - b.tau_cmd).max() <= 1e-9 * scale
    # the compensation is not a rounding: where the load back-drives the gear the plant delivers the command
    # over eta^2 (eta = 0.75: 1.78 times it), so a law commanding the joint torque itself is off by that much
    from shoulder_ctrl.drives import delivered_torque
    act = q.actuators
    joint = delivered_torque(a.tau_cmd, model.np.joint_rates(a.psi, a.dpsi), act.efficiency, act.coulomb_smoothing)
    assert np.abs(joint - a.tau_cmd).max() > 0.1 * scale


@needs_cc
@pytest.mark.parametrize("backlash", [0.0, 0.0139626])
def test_c_loop_with_gear_losses_and_active_limits(problem, backlash):
    """The C loop against the Python loop with a lossy drive (and with its backlash) while the limits bind:
    the bounds on the joint torque are tau_max times the drive's divisors, the command within tau_max."""
    q = _lossy(problem, backlash)
    model = q.model.compile()
    ctrl = QPComputedTorque(model, 900.0, 60.0, tau_max=(0.6, 0.6, 0.6))
    s = SimulationSettings(duration=0.4, initial_offset=(np.radians(25.0), np.radians(-15.0), 0.0))
    c = simulate(model, ctrl, q.motion, s)
    py = simulate(model, ctrl, q.motion, replace(s, method="python"))
    assert c.success, c.message
    _agree(c, py)
    assert c.qp["active_ticks"] > 10
    assert np.all(np.abs(c.tau_cmd) <= 0.6 * (1 + 1e-12))         # within the limit, to rounding
    on = np.isclose(np.abs(c.tau_cmd), 0.6, rtol=0, atol=1e-9)
    assert on.any()                                           # the command rides the limit somewhere


def test_command_divisors_are_command_for_by_sign():
    """drives.command_divisors: command_for(tau, w) = tau / d_pos for tau > 0 and tau / d_neg for tau < 0,
    at rates in and beyond the smoothing band, to rounding (1e-15 of the command)."""
    import casadi as ca

    from shoulder_ctrl.drives import command_divisors, command_for
    eta, s = np.array([0.65, 0.75, 0.9]), 0.02
    w = np.array([-0.3, 0.004, 5.0])
    dp, dn = (np.asarray(ca.evalf(d)).ravel() for d in command_divisors(ca.DM(w), eta, s))
    for tau in (np.array([0.4, 0.2, 1.3]), np.array([-0.4, -0.2, -1.3])):
        want = command_for(tau, w, eta, s)
        got = np.where(tau > 0, tau / dp, tau / dn)
        np.testing.assert_allclose(got, want, rtol=1e-15, atol=0)
