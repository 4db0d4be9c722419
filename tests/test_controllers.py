"""The control laws, each checked against an independent computation from the model's pieces."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import lsq_linear

from shoulder_ctrl import InputError, load_problem
from shoulder_ctrl.controllers import (ComputedTorque, Estimate, PDFeedforward, QPComputedTorque, ReferencePoint,
                                       ZeroTorque, default_gains, make_controller)

PROBLEM = "problems/zhang2015_shoulder.toml"


@pytest.fixture(scope="module")
def model():
    return load_problem(PROBLEM).model.compile()


def _random_states(n, seed=3):
    rng = np.random.default_rng(seed)
    psi = rng.uniform(-0.5, 0.5, (n, 3))
    dpsi = rng.uniform(-3, 3, (n, 3))
    ddpsi = rng.uniform(-30, 30, (n, 3))
    return psi, dpsi, ddpsi


def _estimate(model, psi, dpsi):
    return Estimate(psi, dpsi, model.np.ik(psi), model.np.joint_rates(psi, dpsi))


def test_pd_feedforward_is_inverse_dynamics_on_the_reference_plus_joint_pd(model):
    kp, kd = np.array([1.0, 2.0, 3.0]), np.array([0.1, 0.2, 0.3])
    ctrl = PDFeedforward(model, kp, kd)
    psi, dpsi, ddpsi = _random_states(5)
    for k in range(5):
        ref = ReferencePoint(psi[k], dpsi[k], ddpsi[k])
        on_ref = _estimate(model, psi[k], dpsi[k])
        tau_ff = model.np.inverse_dynamics(psi[k], dpsi[k], ddpsi[k])
        # the same inverse dynamics evaluated twice: rounding only (atol for entries near 0, of |tau|)
        tol = 1e-13 * np.abs(tau_ff).max()
        np.testing.assert_allclose(ctrl.torque(0.0, on_ref, ref), tau_ff, rtol=1e-12, atol=tol)
        # the PD part acts on the joint errors exactly linearly
        d_theta, d_rate = np.array([1e-3, -2e-3, 5e-4]), np.array([0.1, 0.0, -0.2])
        off = Estimate(on_ref.psi, on_ref.dpsi, on_ref.theta - d_theta, on_ref.dtheta - d_rate)
        np.testing.assert_allclose(ctrl.torque(0.0, off, ref), tau_ff + kp * d_theta + kd * d_rate,
                                   rtol=1e-12, atol=tol)


def test_pd_feedforward_wraps_the_joint_error(model):
    ctrl = PDFeedforward(model, 1.0, 0.0)
    psi = np.array([0.1, 0.2, 0.3])
    ref = ReferencePoint(psi, np.zeros(3), np.zeros(3))
    est = _estimate(model, psi, np.zeros(3))
    shifted = Estimate(est.psi, est.dpsi, est.theta + 2 * np.pi, est.dtheta)
    tau = ctrl.torque(0, est, ref)
    # the 2 pi shift is wrapped away: what is left is rounding of kp * 2 pi and of the torque itself
    scale = np.abs(tau).max() + 1.0 * 2 * np.pi
    np.testing.assert_allclose(ctrl.torque(0, shifted, ref), tau, atol=64 * np.finfo(float).eps * scale)


def test_computed_torque_matches_the_task_space_formula(model):
    """tau = K^-T [M a + c + g], assembled here from velocity_map, mass_matrix, coriolis, gravity."""
    kp, kd = np.array([900.0, 400.0, 100.0]), np.array([60.0, 40.0, 20.0])
    ctrl = ComputedTorque(model, kp, kd)
    psi, dpsi, ddpsi = _random_states(6)
    psi_r, dpsi_r, _ = _random_states(6, seed=8)
    psi_r = psi + 0.05 * (psi_r - psi)
    for k in range(6):
        est = _estimate(model, psi[k], dpsi[k])
        ref = ReferencePoint(psi_r[k], dpsi_r[k], ddpsi[k])
        a = ddpsi[k] + kd * (dpsi_r[k] - dpsi[k]) + kp * (psi_r[k] - psi[k])
        K = model.np.velocity_map(psi[k])
        f = model.np.mass_matrix(psi[k]) @ a + model.np.coriolis(psi[k], dpsi[k]) + model.np.gravity(psi[k])
        expected = np.linalg.solve(K.T, f)
        tau = ctrl.torque(0.0, est, ref)
        # two well-conditioned 3x3 solves (cond K^T ~ 10): eps-level of |tau|, measured 1e-16 N*m
        np.testing.assert_allclose(tau, expected, rtol=1e-10, atol=1e-13 * np.abs(expected).max())
        # and the forward dynamics turns that torque back into the commanded acceleration (of |a|, ~300 rad/s^2)
        np.testing.assert_allclose(model.np.forward_dynamics(psi[k], dpsi[k], tau), a, rtol=1e-9,
                                   atol=1e-12 * np.abs(a).max())


def _qp_reference_solution(model, ctrl, est, ref):
    """The QP solved independently, in torque space: with a = A^-1 (tau - b) it is the bounded
    least-squares problem min |A^-1 (tau - tau_ct)| over the torque box (scipy's lsq_linear)."""
    kp, kd = ctrl.kp, ctrl.kd
    a_ct = ref.ddpsi + kd * (ref.dpsi - est.dpsi) + kp * (ref.psi - est.psi)
    K = model.np.velocity_map(est.psi)
    A = np.linalg.solve(K.T, model.np.mass_matrix(est.psi))
    b = np.linalg.solve(K.T, model.np.coriolis(est.psi, est.dpsi) + model.np.gravity(est.psi))
    tau_ct = A @ a_ct + b
    Ainv = np.linalg.inv(A)
    res = lsq_linear(Ainv, Ainv @ tau_ct, bounds=(-ctrl.tau_max, ctrl.tau_max), tol=1e-14, method="bvls")
    assert res.success, res.message
    return res.x, tau_ct


def test_qp_controller_equals_computed_torque_when_feasible_and_respects_limits_otherwise(model):
    ctrl = QPComputedTorque(model, 900.0, 60.0, tau_max=[0.3, 0.3, 0.3], eps=1e-9)
    ct = ComputedTorque(model, 900.0, 60.0)
    rng = np.random.default_rng(11)
    n_active, diffs = 0, []
    # OSQP stops at eps = 1e-9 (absolute and relative) and |tau| <= tau_max: a few eps of tau_max
    # (measured 5e-12 N*m = 2e-11 of tau_max); a wrong law or limit is off by a fraction of tau_max
    tol = 3e-9 * ctrl.tau_max.max()
    for k in range(40):
        psi = rng.uniform(-0.4, 0.4, 3)
        dpsi = rng.uniform(-3, 3, 3)
        est = _estimate(model, psi, dpsi)
        ref = ReferencePoint(psi + rng.uniform(-0.3, 0.3, 3), dpsi + rng.uniform(-2, 2, 3), rng.uniform(-50, 50, 3))
        tau = ctrl.torque(0.0, est, ref)
        assert np.all(np.abs(tau) <= ctrl.tau_max)
        tau_ref, tau_ct = _qp_reference_solution(model, ctrl, est, ref)
        if np.all(np.abs(tau_ct) <= ctrl.tau_max):
            np.testing.assert_allclose(tau, ct.torque(0.0, est, ref), atol=tol)   # the unconstrained optimum
        else:
            n_active += 1
        diffs.append(np.abs(tau - tau_ref).max())
        np.testing.assert_allclose(tau, tau_ref, atol=tol)
    print("largest |tau_osqp - tau_bvls| N*m:", max(diffs))
    assert n_active >= 5, "the random cases should exercise the torque limits"
    s = ctrl.stats.summary()
    assert s["ticks"] == 40 and s["failures"] == 0 and s["active_ticks"] == n_active
    assert s["solve_time_median_s"] > 0


def test_qp_mass_weighting_is_accepted_and_bounded(model):
    ctrl = QPComputedTorque(model, 900.0, 60.0, weight="mass")
    est = _estimate(model, np.array([0.1, 0.2, 0.0]), np.zeros(3))
    ref = ReferencePoint(np.array([0.6, -0.3, 0.4]), np.zeros(3), np.zeros(3))
    tau = ctrl.torque(0.0, est, ref)
    assert np.all(np.abs(tau) <= model.mechanism.actuators.max_torque)
    # a large step binds a limit: |tau| = max_torque to OSQP's eps = 1e-7 (relative to the torque)
    assert np.max(np.abs(tau)) == pytest.approx(model.mechanism.actuators.max_torque.max(), rel=3e-6)


def test_zero_torque(model):
    est = _estimate(model, np.array([0.1, 0.2, 0.0]), np.ones(3))
    ref = ReferencePoint(np.zeros(3), np.zeros(3), np.zeros(3))
    assert np.array_equal(ZeroTorque(model).torque(0.0, est, ref), np.zeros(3))


def test_default_gains(model):
    kp, kd = default_gains(model, "pd_feedforward", bandwidth=20.0, damping=0.7)
    inertia = np.diag(model.np.joint_inertia(np.zeros(3)))
    np.testing.assert_allclose(kp, 400.0 * inertia)
    np.testing.assert_allclose(kd, 2 * 0.7 * 20.0 * inertia)
    kp, kd = default_gains(model, "computed_torque", bandwidth=30.0)
    np.testing.assert_allclose(kp, 900.0)
    np.testing.assert_allclose(kd, 60.0)


@pytest.mark.parametrize("kwargs, match", [
    ({"kp": -1.0, "kd": 1.0}, r"kp\[0\] = -1 N\*m/rad: must be finite and >= 0"),
    ({"kp": [1.0, 2.0], "kd": 1.0}, r"kp = \[1.0, 2.0\]: must be one number or 3 numbers"),
    ({"kp": 1.0, "kd": float("nan")}, r"kd\[0\] = nan"),
])
def test_bad_gains_are_one_line_errors(model, kwargs, match):
    with pytest.raises(InputError, match=match):
        PDFeedforward(model, **kwargs)


def test_bad_kinds_and_options(model):
    with pytest.raises(InputError, match="controller kind = 'pid'"):
        make_controller("pid", model)
    with pytest.raises(InputError, match="weight = 'diag'"):
        QPComputedTorque(model, 1.0, 1.0, weight="diag")
    with pytest.raises(InputError, match="tau_max"):
        QPComputedTorque(model, 1.0, 1.0, tau_max=[0.3, 0.0, 0.3])
