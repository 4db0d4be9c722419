"""The fast paths of issue 13 give the results of the paths they replace (to 1e-12 relative).

* batches through a compiled block map (:class:`~shoulder_ctrl.batch.BlockMap`) against
  ``Function.map`` of the compiled Function, for sizes below, at and between blocks;
* one sample through the prepared buffers against ``Function.call`` on ``DM``;
* the vectorised posture check against the per-sample loop with an SVD of every posture;
* ``simulate``'s in-place chunk evaluation and one-pass post-processing against ``DM`` calls of
  the chunk Function and the model's numpy adapters.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from shoulder_ctrl import build_model
from shoulder_ctrl.controllers import ComputedTorque
from shoulder_ctrl.errors import SingularPostureError
from shoulder_ctrl.simulation import SimulationSettings, simulate
from shoulder_ctrl.simulation.plant import _compiled_chunk

REL = 1e-12


def _close(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    assert a.shape == b.shape
    scale = max(1.0, float(np.max(np.abs(b)))) if b.size else 1.0
    assert np.max(np.abs(a - b), initial=0.0) <= REL * scale


@pytest.fixture(scope="module")
def model(paper_problem):
    return build_model(paper_problem.mechanism).compile()


@pytest.mark.parametrize("n", [2048, 2049, 2560, 5000])
def test_block_map_equals_map(model, n):
    rng = np.random.default_rng(n)
    psi, dpsi, ddpsi = (rng.uniform(-0.5, 0.5, (n, 3)) for _ in range(3))
    ad = model.np
    for name, args in (("inverse_dynamics", (psi, dpsi, ddpsi)), ("mass_matrix", (psi,)),
                       ("kinetic_energy", (psi, dpsi)), ("singularity", (psi,))):
        fun = ad._fun(name)
        sizes = [fun.size_out(i) for i in range(fun.n_out())]
        fast = ad.call(name, *args)
        ref = ad._mapped(name, fun, n, [np.ascontiguousarray(a) for a in args], sizes)
        fast = fast if isinstance(fast, tuple) else (fast,)
        for f, r, (rows, cols) in zip(fast, ref, sizes):
            r = r.reshape(n, rows) if cols == 1 and rows > 1 else (r.reshape(n) if cols == 1 else r.transpose(0, 2, 1))
            _close(f, r)
    assert set(ad._blocks) == {"inverse_dynamics", "mass_matrix", "kinetic_energy", "singularity"}


def test_single_sample_equals_dm_call(model):
    p, v, a = np.array([0.1, -0.2, 0.3]), np.array([1.0, 0.5, -2.0]), np.array([3.0, -4.0, 5.0])
    for name, args in (("inverse_dynamics", (p, v, a)), ("mass_matrix", (p,)), ("kinetic_energy", (p, v)),
                       ("singularity", (p,)), ("ik", (p,))):
        fun = model.np._fun(name)
        for _ in range(2):                          # first call prepares the buffers, second is the fast path
            got = model.np.call(name, *args)
            got = got if isinstance(got, tuple) else (got,)
            ref = fun.call([ca.DM(x) for x in args])
            for g, r in zip(got, ref):
                r = r.full()
                r = r.reshape(-1) if r.shape[1] == 1 and r.shape[0] > 1 else (float(r[0, 0]) if r.size == 1 else r)
                assert type(g) is type(r)
                _close(g, r)
    assert model.np.inverse_dynamics(p, v, a) is not model.np.inverse_dynamics(p, v, a)   # copies


def _check_posture_loop(model, psi):
    """The per-sample check as it was before issue 13."""
    serial, A, euler = model.np.call("singularity", psi)
    sv = np.linalg.svd(np.asarray(A).reshape(-1, 3, 3), compute_uv=False)
    parallel = sv[:, -1] / sv[:, 0]
    for k in range(len(psi)):
        i = int(np.argmin(serial[k]))
        if serial[k, i] < 0.02:
            return "serial", i + 1, float(serial[k, i])
        if parallel[k] < 0.02:
            return "parallel", None, float(parallel[k])
        if euler[k] < 0.02:
            return "euler", None, float(euler[k])
    return None


def test_vectorised_posture_check_equals_loop(model):
    rng = np.random.default_rng(3)
    kinds = set()
    for spread in (0.3, 1.2, 1.6):
        psi = rng.uniform(-spread, spread, (4000, 3))
        ref = _check_posture_loop(model, psi)
        kinds.add(ref and ref[0])
        if ref is None:
            model.check_posture(psi)
            continue
        with pytest.raises(SingularPostureError) as err:
            model.check_posture(psi)
        assert (err.value.kind, err.value.limb) == ref[:2]
        assert err.value.measure == pytest.approx(ref[2], rel=REL)
    assert None in kinds and len(kinds) > 1             # both outcomes exercised


def test_simulate_fast_paths_equal_reference_paths(model, paper_problem):
    ct = ComputedTorque(model, 900.0, 60.0)
    settings = SimulationSettings(duration=0.75, control_rate=1000.0, initial_offset=(0.05, 0.0, 0.0),
                                  method="compiled")
    r = simulate(model, ct, paper_problem.motion, settings)
    # the first chunk through DM, as before
    fun = _compiled_chunk(model, ct, settings.dt, settings.substeps, 0.0, model.mechanism.actuators.max_torque,
                          settings.saturate, settings.sampling, 500)
    R = np.hstack([r.psi_ref[:500], r.dpsi_ref[:500], r.ddpsi_ref[:500]]).T
    x0 = np.concatenate([r.psi[0], r.dpsi[0], np.zeros(3)])
    Zc, Yc = (np.asarray(a).T for a in fun(x0, R, np.zeros((3, 500))))
    _close(r.psi[1:500], Zc[:499, 0:3])
    _close(r.tau_cmd[:500], Yc[:, 0:3])
    # post-processing through the model's adapters, as before
    _close(r.theta, model.np.ik(r.psi))
    _close(r.theta_ref, model.np.ik(r.psi_ref))
    _close(r.energy, model.np.kinetic_energy(r.psi, r.dpsi) + model.np.potential_energy(r.psi))


def test_qp_through_the_compiled_solver_equals_the_wrapper(model, paper_problem):
    from shoulder_ctrl.controllers import QPComputedTorque

    class WrapperQP(QPComputedTorque):
        def _setup(self, *args):
            super()._setup(*args)
            self._core = None                       # OSQP's Python update() and solve(), as before

    # the Python loop: with exact state, method "auto" would run the QP law's C loop instead
    settings = SimulationSettings(duration=0.3, control_rate=1000.0, initial_offset=(0.05, 0.0, 0.0),
                                  method="python")
    tau_max = np.full(3, 0.4 * float(np.min(model.mechanism.actuators.max_torque)))   # limits active
    fast = QPComputedTorque(model, 900.0, 60.0, tau_max=tau_max)
    slow = WrapperQP(model, 900.0, 60.0, tau_max=tau_max)
    a = simulate(model, fast, paper_problem.motion, settings)
    b = simulate(model, slow, paper_problem.motion, settings)
    assert fast._core is not None and slow._core is None
    _close(a.tau_cmd, b.tau_cmd)
    _close(a.psi, b.psi)
    assert a.qp["iterations_max"] == b.qp["iterations_max"] and a.qp["active_ticks"] > 0
