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
