"""The exported C controller against the simulator: compiled with the system cc, driven through
ctypes inside the project's own closed loop (``simulation.simulate``), tick by tick."""

from __future__ import annotations

import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from shoulder_ctrl.cli import main
from shoulder_ctrl.controllers import Controller
from shoulder_ctrl.errors import InputError
from shoulder_ctrl.export import ExportedLibrary, build_shared_library, export_controller, reference_spec
from shoulder_ctrl.scenario import build_reference, load_scenario, plant_model_for, run_scenario
from shoulder_ctrl.simulation import simulate

ROOT = Path(__file__).resolve().parents[1]
SIMS = sorted((ROOT / "sims").glob("*.toml"))
SLOW = {"topp_cycle_qp", "topp_cycle_saturation", "arm_payload_mismatch"}

needs_cc = pytest.mark.skipif(shutil.which("cc") is None,
                              reason="no C compiler ('cc' not on PATH): the exported C cannot be built")

#: agreement of the C torques with the Python controller's, N*m (the QP: OSQP's tolerances)
TOL = {"qp_computed_torque": 1e-8}
TOL_LAW = 1e-12


class CStepController(Controller):
    """The exported C step as a controller inside the simulator's loop (law None: Python loop).

    With encoders it reads only ``estimate.theta`` (the reading) and runs its own estimator;
    with exact state it takes ``estimate.psi``/``dpsi``. The reference comes from the library
    at t. The simulator resets its controller twice before the loop and, with a torque lag,
    asks for one command on the exact initial state in between: that call uses step_state.
    """

    law = None

    def __init__(self, model, lib: ExportedLibrary, encoders: bool, reset_state: dict):
        super().__init__(model)
        self.name = lib.result.kind
        self.lib, self.encoders, self.reset_state = lib, encoders, reset_state
        self.statuses: list[int] = []
        self._resets = 0

    def reset(self) -> None:
        self._resets += 1
        self.lib.reset(**self.reset_state)

    def torque(self, t, estimate, reference):
        if self.encoders and self._resets >= 2:
            status, _ = self.lib.step(t, estimate.theta)
        else:
            status, _ = self.lib.step_state(t, estimate.psi, estimate.dpsi)
        self.statuses.append(status)
        return self.lib.last_command()


def _encoder_reset_state(model, sensors, psi0, dpsi0, dt) -> dict:
    """The estimator state the simulator assumes before t = 0 (its encoder sensor's reset):
    the initial state extrapolated one tick back, read by the encoder (delay 0)."""
    assert sensors.delay_ticks == 0, "the shipped encoder scenarios have no delay"
    theta0 = model.np.ik(psi0)
    dtheta0 = model.np.joint_rates(psi0, dpsi0)
    gear = np.asarray(model.mechanism.actuators.gear_ratio, float) * np.ones(3)
    cpr = np.broadcast_to(np.asarray(sensors.counts_per_rev, float), (3,))
    res = np.where(cpr > 0, 2 * np.pi / np.where(cpr > 0, cpr * gear, 1.0), 0.0)
    x = theta0 - dt * dtheta0
    q = np.where(res > 0, res * np.floor(x / np.where(res > 0, res, 1.0) + 0.5), x)
    return {"psi_guess": psi0, "theta_prev": np.angle(np.exp(1j * q)), "dtheta_prev": dtheta0}


@pytest.fixture(scope="module")
def out_root(tmp_path_factory):
    return tmp_path_factory.mktemp("export")


def _export_and_load(path: Path, out: Path):
    sc = load_scenario(path)
    reference = build_reference(sc)
    result = export_controller(sc, out / sc.name, reference=reference)
    lib = ExportedLibrary(result, build_shared_library(result))
    return sc, reference, result, lib


def _params():
    return [pytest.param(p, id=p.stem, marks=[pytest.mark.slow] if p.stem in SLOW else []) for p in SIMS]


@needs_cc
@pytest.mark.parametrize("path", _params())
def test_c_step_matches_python_controller_in_closed_loop(path, out_root):
    _c_step_matches_python(path, out_root)


@needs_cc
def test_qp_c_step_with_gear_losses_and_active_limits(tmp_path, out_root):
    """The QP law's exported C step on a lossy drive (efficiency 0.75: its command is the joint torque through
    the drive, its bounds tau_max times the drive's divisors) while the limits bind. The drive is the
    catalogue's GP 32 C 23:1 by its numbers, without its backlash: on a backlashed plant the C step and the
    simulator's QP part at OSQP's tolerance (1e-8 N*m, before this change too) and the contacts amplify it."""
    problem = tmp_path / "geared.toml"
    text = (ROOT / "problems" / "zhang2015_shoulder.toml").read_text(encoding="utf-8")
    text = text.replace("max_torque = 0.3", "").replace("max_speed = 6.0", "")    # the drive gives them
    assert "max_torque =" not in text.split("[motion]")[0]
    problem.write_text(text + "\n[drives]\nratio = 23.04\nefficiency = 0.75\nrotor_inertia = 1.35e-05\n"
                       "gear_inertia = 8e-08\nmotor_peak_torque = 1.19\nmotor_max_speed = 1047.2\n"
                       "gear_peak_torque = 3.75\n", encoding="utf-8")
    scenario = tmp_path / "geared_qp.toml"
    scenario.write_text((ROOT / "sims" / "paper_qp_computed_torque.toml").read_text(encoding="utf-8")
                        .split("[criteria]")[0]             # a 0.6 s recovery from 40 deg: no final-error criterion
                        .replace('name = "paper_qp_computed_torque"', 'name = "geared_qp"')
                        .replace('problem = "../problems/zhang2015_shoulder.toml"', 'problem = "geared.toml"')
                        .replace("duration = 5.0", "duration = 0.6")
                        .replace("offset = [0.0872665, 0.0, 0.0]", "offset = [0.7, -0.5, 0.0]"), encoding="utf-8")
    ref_run = _c_step_matches_python(scenario, out_root)
    assert load_scenario(scenario).problem.actuators.has_losses
    assert ref_run.qp["active_ticks"] >= 5                   # the limits bind: the QP is solved


def _c_step_matches_python(path, out_root):
    """The exported C step in the simulator's loop against the scenario's own run; returns that run."""
    sc, reference, result, lib = _export_and_load(path, out_root)
    model = sc.problem.model.compile()
    plant = plant_model_for(sc, model)
    settings = sc.settings
    if settings.duration is None and sc.extra_time > 0:
        settings = replace(settings, duration=float(reference.duration) + sc.extra_time)
    ref_run = run_scenario(sc)
    psi0, dpsi0 = result.initial_state["psi"], result.initial_state["dpsi"]
    state = (_encoder_reset_state(model, settings.sensors, psi0, dpsi0, settings.dt) if result.encoders
             else {"psi_guess": psi0})
    ctrl = CStepController(model, lib, result.encoders, state)
    c_run = simulate(model, ctrl, reference, replace(settings, method="python"), plant_model=plant, name=sc.name)
    assert c_run.success == ref_run.success, c_run.message
    assert len(c_run.t) == len(ref_run.t)
    dtau = np.abs(c_run.tau_cmd - ref_run.tau_cmd).max()
    tol = TOL.get(result.kind, TOL_LAW)
    assert dtau <= tol, f"{sc.name}: max |tau_C - tau_python| = {dtau:.3g} N*m > {tol:g}"
    assert not any(s & 15 for s in ctrl.statuses), "a fault bit was set"
    # the reference the library evaluates is the simulator's
    ts = np.array([0.0, 0.5 * reference.duration, reference.duration + 0.25])
    for t, pr, vr, ar in zip(ts, *map(np.atleast_2d, _sample(reference, ts))):
        for a, b in zip(lib.reference(t), (pr, vr, ar)):
            # C against numpy, rounding of the magnitude (psi in rad: unit scale; ddpsi up to ~300 rad/s^2)
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-12 * max(1.0, np.abs(b).max()))
    return ref_run


def _sample(reference, t):
    from shoulder_ctrl.simulation import sample_reference
    return sample_reference(reference, t)


@needs_cc
def test_faults_give_status_and_zero_torque_never_nan(out_root):
    path = ROOT / "sims" / "paper_encoders_4096.toml"
    sc, reference, result, lib = _export_and_load(path, out_root)
    model = sc.problem.model
    psi0 = result.initial_state["psi"]
    lib.reset(psi0, model.np.ik(psi0), np.zeros(3))
    status, tau = lib.step(0.0, model.np.ik(psi0))
    assert status & 15 == 0 and np.all(np.isfinite(tau)) and np.any(tau != 0)
    # garbage: not finite
    for theta in ([np.nan, 0.1, 0.2], [0.1, np.inf, 0.2]):
        status, tau = lib.step(0.001, theta)
        assert status == 1 | 128 and np.array_equal(tau, np.zeros(3))     # BAD_INPUT, latched
    # garbage: a set of angles far from the warm start, and angles of an Euler-singular posture
    for theta in ([3.0, -2.9, 1.7], model.np.ik(np.array([0.3, np.pi / 2, 0.2]))):
        lib.reset(psi0, theta, np.zeros(3))
        status, tau = lib.step(0.002, theta)
        assert np.all(np.isfinite(tau))
        if status & 15:
            assert np.array_equal(tau, np.zeros(3)), status
    lib.reset(psi0, None, None)
    status, tau = lib.step(0.002, model.np.ik(np.array([0.3, np.pi / 2, 0.2])))
    assert status & (2 | 4) and np.array_equal(tau, np.zeros(3))
    # a fault keeps the last good estimate as the warm start: the next good reading recovers
    lib.reset(psi0, model.np.ik(psi0), np.zeros(3))
    lib.step(0.0, [np.nan, 0.0, 0.0])
    status, tau = lib.step(0.0, model.np.ik(psi0))
    assert status & 15 == 0 and np.all(np.isfinite(tau))


def test_export_writes_header_makefile_readme(tmp_path):
    result = export_controller(ROOT / "sims" / "paper_pd_feedforward.toml", tmp_path, prefix="pdff")
    assert result.success
    names = {p.name for p in result.files}
    assert {"pdff.h", "pdff.c", "pdff_casadi.c", "Makefile", "README.md", "export.json"} <= names
    header = (tmp_path / "pdff.h").read_text()
    for text in ("int pdff_step(pdff_ctx *ctx, double t, const double theta_measured[3], double tau_out[3])",
                 "N*m", "rad", "PDFF_STATUS_FK_FAILED", "PDFF_SZ_W"):
        assert text in header
    assert "malloc" not in (tmp_path / "pdff.c").read_text()


def test_unsupported_reference_and_bad_prefix_are_refused(tmp_path):
    with pytest.raises(InputError, match="reference kind"):
        reference_spec(object())
    with pytest.raises(InputError, match="prefix = 'Bad-Name'"):
        export_controller(ROOT / "sims" / "paper_pd_feedforward.toml", tmp_path, prefix="Bad-Name")


def test_cli_export(tmp_path, capsys):
    assert main(["export", str(ROOT / "sims" / "paper_computed_torque.toml"), "--out", str(tmp_path / "c")]) == 0
    assert (tmp_path / "c" / "shc.h").is_file()
    assert main(["export", str(ROOT / "sims" / "paper_computed_torque.toml"), "--out", str(tmp_path / "d"),
                 "--prefix", "9x"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "prefix = '9x'" in err[0]


@needs_cc
def test_plant_tick_matches_the_simulator_plant_step(tmp_path):
    import ctypes
    from shoulder_ctrl.simulation import plant_step_function
    sc = load_scenario(ROOT / "sims" / "arm_payload_mismatch.toml")
    result = export_controller(sc, tmp_path, with_plant=True)
    lib = ExportedLibrary(result, build_shared_library(result))
    s = sc.settings
    plant = plant_model_for(sc, sc.problem.model)
    step = plant_step_function(plant, s.dt, s.substeps, s.actuator_lag, plant.mechanism.actuators.max_torque,
                               s.saturate)
    x = np.array([0.2, -0.1, 0.3, 1.0, -0.5, 0.7, 0.01, -0.02, 0.03])
    u = np.array([0.5, -0.05, 0.1, 0.02, 0.0, 0.0])
    x_ref, tau_ref = (np.asarray(v, float).reshape(-1) for v in step(x, u))
    D9, D6, D3 = ctypes.c_double * 9, ctypes.c_double * 6, ctypes.c_double * 3
    xn, ts = D9(), D3()
    fn = lib.lib[f"{lib.prefix}_plant_tick"]
    assert fn(lib._ctx, D9(*x), D6(*u), xn, ts) == 0
    # the same generated expressions in C: rounding of |x| (rad, rad/s, N*m, all of order 1; measured: identical)
    np.testing.assert_allclose(np.array(xn[:]), x_ref, rtol=0, atol=1e-13 * max(1.0, np.abs(x_ref).max()))
    np.testing.assert_allclose(np.array(ts[:]), tau_ref, rtol=0, atol=0)
