"""Regression: holding a posture with alpha = gamma = 0 under encoders.

The warm-started Newton FK shrank the estimate's zero angles tick by tick (1e-154, 1e-156, ...)
until the Jacobian underflowed (x^2 -> 0, 0 * inf) and FK returned NaN: the closed loop failed
0.6 s into a hold at psi = (0, pi/6, 0). Found when the main job held the smooth plan's end.
"""

import numpy as np
import pytest


@pytest.mark.parametrize("tiny", [1e-150, 1e-156, 1e-200, 1e-300, 5e-324])
def test_fk_from_a_tiny_warm_start_is_finite(paper_model, tiny):
    q = 2 * np.pi / 4096
    theta = np.array([0.0, 341 * q, 0.0])
    psi = paper_model.np.fk(theta, np.array([tiny, 342 * q, 0.9 * tiny]))
    ref = paper_model.np.fk(theta, np.array([0.0, 342 * q, 0.0]))
    assert np.all(np.isfinite(psi))
    assert psi == pytest.approx(ref, abs=1e-12)               # the same root (rad)
    assert paper_model.np.ik(psi) == pytest.approx(theta, abs=1e-12)


@pytest.mark.parametrize("method", ["compiled", "python"])
def test_hold_at_zero_roll_and_yaw_with_encoders(paper_model, method):
    from shoulder_ctrl.controllers import make_controller
    from shoulder_ctrl.simulation import SimulationSettings, simulate
    from shoulder_ctrl.simulation.stage import realistic_sensors
    from shoulder_ctrl.trajectory import HoldReference
    ref = HoldReference(np.array([0.0, np.pi / 6, 0.0]), 1.0)
    ctl = make_controller("pd_feedforward", paper_model, np.full(3, 4.75), np.full(3, 0.115))
    res = simulate(paper_model, ctl, ref, SimulationSettings(duration=1.0, sensors=realistic_sensors(), method=method,
                                                             initial_offset=(1e-3, 0.0, -1e-3)), name="hold")
    assert res.success, res.message
    assert np.all(np.isfinite(res.psi_est))
