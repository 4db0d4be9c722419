"""The parametric model (geometry and inertial parameters as the input p) and the regressor.

Checked for the paper's orthogonal shoulder (with rotor inertia, friction and a payload, so every
block of p acts) and the non-orthogonal problems/spm_symmetric.toml (likewise loaded):

* the bound model's Functions equal ShoulderModel's to rounding. The parametric Functions always
  take the general formulas (symbolic link angles), ShoulderModel the paper's 90 deg closed forms
  with its constants folded, so they agree only to rounding: relative tolerances of 1e-12 of each
  output's largest value over the states (measured at most 1.5e-15 for the Functions and 7.7e-15 for
  the path coefficients, which go through K^-1; the forward dynamics and the joint inertia go through
  M^-1 and K^-1 too, whose condition numbers at other regular states can be some ten times larger:
  1e-12 leaves two decades over the measured rounding);
* a second design (other link angles, masses, payload, friction) through ``with_parameters``
  equals a ShoulderModel built from ``mechanism_from_parameters`` (the round trip of p);
* a new design generates and compiles no code, and a population (N, N_PARAMETERS) equals the
  per-design calls;
* tau = Y pi, Y independent of pi and against central differences of tau in pi, and the base
  parameters (rank, tau = Y_b beta, Y_d = Y_b K_d, the same set for another seed and more samples,
  and what is structural about them).
"""

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

import shoulder_ctrl
from shoulder_ctrl import codegen, parametric as par, regressor as rg
from shoulder_ctrl.errors import InputError
from shoulder_ctrl.mechanism import RigidBody
from shoulder_ctrl.model import ShoulderModel

ROOT = Path(__file__).resolve().parents[1]
#: relative tolerance of parametric against ShoulderModel (see the module docstring)
RTOL = 1e-12
NAMES = par.parameter_names()
PI_NAMES = NAMES[par.N_GEOMETRY:]


def _loaded(mech):
    """``mech`` with rotor inertia, friction and a payload: every inertial block of p non-zero."""
    act = replace(mech.actuators, rotor_inertia=np.array([2e-6, 3e-6, 4e-6]), gear_ratio=np.array([10.0, 12.0, 8.0]),
                  viscous_friction=np.array([1e-3, 2e-3, 1.5e-3]), coulomb_friction=np.array([5e-3, 4e-3, 6e-3]),
                  coulomb_smoothing=0.05)
    arm = RigidBody("arm", 0.3, [0.01, -0.02, 0.05], [[4e-4, 1e-5, 2e-5], [1e-5, 3.5e-4, -1e-5], [2e-5, -1e-5, 1e-4]])
    return mech.with_actuators(act).with_payload(arm)


@pytest.fixture(scope="module", params=["zhang2015_shoulder", "spm_symmetric"])
def shoulder(request):
    problem = shoulder_ctrl.load_problem(ROOT / "problems" / f"{request.param}.toml")
    return request.param, ShoulderModel(_loaded(problem.mechanism))


def _states(model, n, seed):
    return rg.regular_states(model, n, np.random.default_rng(seed), extent=0.4)


def _inputs(name, psi, dpsi, ddpsi, tau):
    return {"ik": (psi,), "velocity_map": (psi,), "joint_rates": (psi, dpsi), "joint_accelerations": (psi, dpsi, ddpsi),
            "mass_matrix": (psi,), "coriolis": (psi, dpsi), "gravity": (psi,), "task_forces": (psi, dpsi, ddpsi),
            "inverse_dynamics": (psi, dpsi, ddpsi), "forward_dynamics": (psi, dpsi, tau), "joint_inertia": (psi,),
            "kinetic_energy": (psi, dpsi), "potential_energy": (psi,), "singularity": (psi,)}[name]


def _rel(a, b):
    a, b = np.asarray(a), np.asarray(b)
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


def _assert_models_agree(bound, ref, n=40, seed=3):
    """Every Function of ``bound`` equals ``ref``'s on ``n`` regular states to RTOL (each output's scale)."""
    psi, dpsi, ddpsi = _states(ref, n, seed)
    tau = np.random.default_rng(seed).uniform(-0.3, 0.3, psi.shape)
    worst = {}
    for name in par._SIGNATURES:
        args = _inputs(name, psi, dpsi, ddpsi, tau)
        a, b = bound.np.call(name, *args), ref.np.call(name, *args)
        for k, (x, y) in enumerate(zip(a, b) if isinstance(b, tuple) else [(a, b)]):
            worst[f"{name}[{k}]"] = _rel(x, y)
    # single samples take the one-sample buffers: the same numbers
    assert _rel(bound.np.inverse_dynamics(psi[0], dpsi[0], ddpsi[0]), ref.np.inverse_dynamics(psi[0], dpsi[0], ddpsi[0])) < RTOL
    # forward kinematics: both Newton iterations converge to 1e-13 rad from a guess 0.03 rad away
    theta = ref.np.ik(psi)
    assert np.max(np.abs(bound.forward_kinematics(theta, psi + 0.03) - ref.forward_kinematics(theta, psi + 0.03))) < 1e-11
    bad = {k: v for k, v in worst.items() if not v < RTOL}
    assert not bad, f"relative differences above {RTOL:g}: {bad}"
    return worst


def test_bound_model_equals_shoulder_model(shoulder):
    """The bound model of a ShoulderModel's own p gives its Functions to rounding (RTOL, see the module doc)."""
    _, model = shoulder
    bound = model.with_parameters(model.parameters)
    # the round trip p -> Mechanism -> p: I_O -> I_c -> I_O and J N^2 / N^2 round at 1e-16 of the largest term
    assert np.max(np.abs(par.parameter_vector(bound.mechanism) - model.parameters)) <= 1e-15 * np.abs(model.parameters).max()
    _assert_models_agree(bound, model)


def test_path_coefficients_equal_timings(shoulder):
    """The parametric path coefficients equal those TOPP uses (timing.path_dynamics), RTOL of each block's scale."""
    from shoulder_ctrl.timing.path_dynamics import _Coefficients
    _, model = shoulder
    psi, p1, p2 = _states(model, 30, 4)
    ref = _Coefficients(model)(psi, p1, p2)
    got = model.with_parameters(model.parameters).np.call("path_coefficients", psi, p1, p2)
    for k, key in enumerate("abckj"):
        assert _rel(got[:, 3 * k:3 * k + 3], ref[key]) < RTOL, key


def test_timing_coefficients_of_a_design(shoulder, monkeypatch):
    """timing.path_dynamics on a bound model takes the shared path_coefficients (no code for the design) and gives
    the coefficients of the design's ShoulderModel, rebuilt here from its task forces (the definition in
    timing.path_dynamics): RTOL of each block's scale."""
    from shoulder_ctrl.timing.path_dynamics import _Coefficients
    name, model = shoulder
    _Coefficients(model.with_parameters(model.parameters))         # the library compiled (or loaded) once
    p2 = _second_design(name, model)
    ref = ShoulderModel(par.mechanism_from_parameters(p2, model.mechanism))
    psi, p1, p2_ = _states(ref, 20, 5)

    def refuse(fun):
        raise AssertionError(f"code generated for {fun.name()}")
    monkeypatch.setattr(codegen, "_entry", refuse)
    got = _Coefficients(model.with_parameters(p2))(psi, p1, p2_)
    zero = np.zeros_like(psi)
    fc = ref.np.task_forces(psi, zero, zero)
    KiT = np.linalg.inv(ref.np.velocity_map(psi)).transpose(0, 2, 1)
    want = {"a": np.einsum("nij,nj->ni", KiT, ref.np.task_forces(psi, zero, p1) - fc),
            "b": np.einsum("nij,nj->ni", KiT, ref.np.task_forces(psi, p1, p2_) - fc),
            "c": np.einsum("nij,nj->ni", KiT, fc), "k": ref.np.joint_rates(psi, p1),
            "j": ref.np.joint_accelerations(psi, p1, p2_)}
    for key, value in want.items():
        assert _rel(got[key], value) < RTOL, key


def _second_design(name, model):
    """Another design: link angles per limb, each body's ten parameters scaled (a consistent body), the payload
    and the friction changed."""
    p = model.parameters.copy()
    la = p[18:24].reshape(3, 2)
    la += np.array([[0.05, -0.04], [-0.03, 0.06], [0.02, 0.03]]) if name == "spm_symmetric" else \
        np.array([[-0.1, 0.08], [0.06, -0.12], [0.09, 0.05]])
    p[18:24] = la.ravel()
    q = p[par.INERTIAL]
    for k, f in enumerate([1.2, 0.8, 1.1, 0.9, 1.3, 0.7, 1.5, 0.6]):
        q[10 * k:10 * k + 10] *= f
    q[80:] *= np.array([1.5, 0.5, 2.0, 3.0, 0.2, 1.0, 0.5, 2.0, 1.5])
    p[par.INERTIAL] = q
    return p


def test_second_design_equals_its_mechanism(shoulder):
    """with_parameters(p2) against a ShoulderModel built from mechanism_from_parameters(p2) (its own code path:
    the non-orthogonal closed forms with constants); p2 survives the round trip to rounding."""
    name, model = shoulder
    p2 = _second_design(name, model)
    bound = model.with_parameters(p2)
    mech2 = par.mechanism_from_parameters(p2, model.mechanism)
    assert mech2.link_angles is not None                     # the general formulas on both sides
    back = par.parameter_vector(mech2)
    # I_O -> I_c (parallel axes) -> I_O: rounding of the largest term, m |c|^2
    assert np.max(np.abs(back - p2)) <= 1e-15 * np.max(np.abs(p2))
    ref = ShoulderModel(mech2)
    _assert_models_agree(bound, ref)
    # and it is another design: the torques differ from the first one's by far more than the tolerance
    psi, dpsi, ddpsi = rg.regular_states(model, 5, np.random.default_rng(6), extent=0.25)   # in both designs' reach
    assert _rel(bound.np.inverse_dynamics(psi, dpsi, ddpsi), model.np.inverse_dynamics(psi, dpsi, ddpsi)) > 1e-2


def _population(model, n, seed):
    """n designs around ``model``'s: link angles within +-0.03 rad, bodies scaled in [0.7, 1.3], friction too."""
    rng = np.random.default_rng(seed)
    P = np.tile(model.parameters, (n, 1))
    P[:, 18:24] += rng.uniform(-0.03, 0.03, (n, 6))
    scale = np.repeat(rng.uniform(0.7, 1.3, (n, 8)), 10, axis=1)
    P[:, par.N_GEOMETRY:par.N_GEOMETRY + 80] *= scale
    P[:, par.N_GEOMETRY + 80:] *= rng.uniform(0.5, 1.5, (n, 9))
    return P


def test_new_design_generates_no_code(shoulder, monkeypatch):
    """Once the parametric library is compiled (the first design; disk cache), a new design's model, its
    compile call and its single and batched calls generate and load no code: no codegen entry is keyed,
    no library loaded, the cache folder unchanged."""
    if codegen.compiler() is None:
        pytest.skip("no C compiler (or SHOULDER_CTRL_JIT=0): nothing is compiled for any design")
    _, model = shoulder
    names = ["inverse_dynamics", "mass_matrix", "ik"]
    first = model.with_parameters(model.parameters).compile(names, lazy=False)
    assert all(first.np._fun(n).is_a("External") for n in names)
    big = _states(model, 1, 0)
    psi, dpsi, ddpsi = (np.repeat(a, 2100, axis=0) for a in big)    # >= BLOCK_MIN: the compiled block map
    first.np.inverse_dynamics(psi, dpsi, ddpsi)
    first.np.inverse_dynamics(psi[0], dpsi[0], ddpsi[0])
    loaded, files = len(codegen._loaded), sorted(p.name for p in codegen.cache_dir().iterdir())

    def refuse(fun):
        raise AssertionError(f"code generated for {fun.name()}")
    monkeypatch.setattr(codegen, "_entry", refuse)
    p2 = _population(model, 1, 1)[0]
    second = model.with_parameters(p2).compile(names, lazy=False)
    tau_block = second.np.inverse_dynamics(psi, dpsi, ddpsi)
    tau_one = second.np.inverse_dynamics(psi[0], dpsi[0], ddpsi[0])
    second.np.mass_matrix(psi[:10])
    assert len(codegen._loaded) == loaded
    assert sorted(p.name for p in codegen.cache_dir().iterdir()) == files
    # the second design's numbers, not the first's
    ref = ShoulderModel(par.mechanism_from_parameters(p2, model.mechanism))
    assert _rel(tau_one, ref.np.inverse_dynamics(psi[0], dpsi[0], ddpsi[0])) < RTOL
    assert np.array_equal(tau_block[-1], tau_one)                   # block map and one sample: the same code


@pytest.mark.parametrize("n", [7, 2100])
def test_population_equals_per_design_calls(shoulder, n):
    """parametric.np.f(states (N, 3), P (N, N_PARAMETERS)) row k = design k's bound model at state k, bit for
    bit (the same Function; N = 2100 goes through the compiled block map with its padded tail)."""
    _, model = shoulder
    pm = model.parametric
    if n >= pm.np.BLOCK_MIN:
        pm.compile(["inverse_dynamics", "mass_matrix"], lazy=False)
    P = _population(model, n, 2)
    # postures within 0.25 rad: inside every design's reach (0.4 rad leaves some out of reach: NaN)
    psi, dpsi, ddpsi = (np.resize(a, (n, 3)) for a in rg.regular_states(model, 50, np.random.default_rng(7), extent=0.25))
    tau = pm.np.inverse_dynamics(psi, dpsi, ddpsi, P)
    M = pm.np.mass_matrix(psi, P)
    assert tau.shape == (n, 3) and M.shape == (n, 3, 3)
    assert np.isfinite(tau).all()
    for k in sorted({0, 1, n // 2, n - 2, n - 1}):
        design = model.with_parameters(P[k])
        assert np.array_equal(tau[k], design.np.inverse_dynamics(psi[k], dpsi[k], ddpsi[k]))
        assert np.array_equal(M[k], design.np.mass_matrix(psi[k]))
    serial, parallel, euler = pm.np.singularity_measures(psi[:5], P[:5])
    for k in range(5):
        one_s, one_p, one_e = model.with_parameters(P[k]).np.singularity_measures(psi[k])
        assert np.array_equal(serial[k], one_s[0]) and parallel[k] == one_p[0] and euler[k] == one_e[0]
    # a batch of states for one design broadcasts p
    one = model.with_parameters(P[3])
    assert np.array_equal(pm.np.inverse_dynamics(psi[:5], dpsi[:5], ddpsi[:5], P[3]),
                          one.np.inverse_dynamics(psi[:5], dpsi[:5], ddpsi[:5]))


def test_bad_parameters_are_refused(paper_model):
    """One-line InputError naming the entry, its value and the rule."""
    p = paper_model.parameters

    def at(**values):
        q = p.copy()
        for k, v in values.items():
            q[int(k[1:])] = v
        return q
    cases = [
        (p[:10], r"^parameters: shape \(10,\): must be \(120,\)"),
        (at(k61=np.nan), r"^parameters: connecting_link1\.m = nan: must be finite"),
        (at(k3=0.5), r"^parameters: base_axes\[1\] has norm .*: must be a unit vector"),
        (at(k19=3.5), r"^parameters: link_angles\[0\]\[1\] = 3\.5 rad: must lie in \(0, pi\)"),
        (at(k25=0.5), r"^parameters: working_mode\[1\] = 0\.5: must be \+1 or -1"),
        (at(k31=0.0), r"^parameters: frame_link1\.m = 0 kg: must be > 0"),
        (at(k18=0.2, k19=0.2), r"^parameters: limb 1 cannot be assembled at psi = 0"),
    ]
    for bad, message in cases:
        with pytest.raises(InputError, match=message):
            paper_model.with_parameters(bad)


# ----------------------------------------------------------------------------- regressor
def test_regressor_reproduces_the_torques(shoulder):
    """tau(pi) = Y pi on random regular states, for the model's pi and for a random (non-physical) pi: to 1e-13 of
    the torques' scale (Y pi sums 89 products; the torque expressions round at 1e-16 of their terms)."""
    _, model = shoulder
    psi, dpsi, ddpsi = _states(model, 60, 8)
    Y = rg.regressor(model, psi, dpsi, ddpsi)
    assert Y.shape == (60, 3, par.N_INERTIAL)
    assert _rel(Y @ rg.inertial_parameters(model), model.np.inverse_dynamics(psi, dpsi, ddpsi)) < 1e-13
    p = model.parameters.copy()
    p[par.INERTIAL] = np.random.default_rng(9).normal(size=par.N_INERTIAL) * np.abs(p[par.INERTIAL]).max()
    tau = model.parametric.np.inverse_dynamics(psi, dpsi, ddpsi, p)
    assert _rel(Y @ p[par.INERTIAL], tau) < 1e-13


def test_regressor_is_linear_and_matches_finite_differences(shoulder):
    """Y does not depend on pi (structurally, and its values at another pi are the same bits); Y against central
    differences of tau in each entry of pi, h = 1e-4 (tau is linear in pi, so only rounding remains: about
    1e-16 |tau| / h; tolerance 1e-9 of Y's scale)."""
    _, model = shoulder
    pm = model.parametric
    assert pm.regressor_is_linear
    psi, dpsi, ddpsi = _states(model, 8, 10)
    p = model.parameters
    Y = rg.regressor(model, psi, dpsi, ddpsi)
    q = p.copy()
    q[par.INERTIAL] *= np.random.default_rng(11).uniform(0.1, 3.0, par.N_INERTIAL)
    assert np.array_equal(pm.np.call("regressor", psi, dpsi, ddpsi, q), Y)
    h = 1e-4
    P = np.repeat(p[None, :], 2 * par.N_INERTIAL, axis=0)
    idx = par.N_GEOMETRY + np.arange(par.N_INERTIAL)
    P[np.arange(par.N_INERTIAL), idx] += h
    P[par.N_INERTIAL + np.arange(par.N_INERTIAL), idx] -= h
    for s in range(len(psi)):
        tau = pm.np.inverse_dynamics(psi[s], dpsi[s], ddpsi[s], P)          # one state, 178 designs
        fd = (tau[:par.N_INERTIAL] - tau[par.N_INERTIAL:]).T / (2 * h)      # (3, N_INERTIAL)
        assert np.max(np.abs(fd - Y[s])) < 1e-9 * np.abs(Y[s]).max()


#: (rank, an upper bound from the structure below) per shoulder; the rank is the closed chain's
RANKS = {"zhang2015_shoulder": 37, "spm_symmetric": 39}
#: the frame link's parameters that cannot act: it turns about its fixed U_i (its x axis)
FRAME_LINK_IDLE = ("m", "mcx", "Iyy", "Izz", "Ixy", "Ixz", "Iyz")


def _col(name):
    return PI_NAMES.index(name)


def test_regressor_structure(shoulder):
    """What the structure says about Y, checked numerically: no mass column (bodies about O: only m c and I_O
    act); a frame link only through I_xx (its column the rotor inertia's: both turn about U_i) and m c normal to
    U_i; the payload's columns the platform's. That leaves at most 89 - 8 - 3*6 - 3 - 9 = 51 columns."""
    _, model = shoulder
    psi, dpsi, ddpsi = _states(model, 60, 12)
    W = rg.regressor(model, psi, dpsi, ddpsi).reshape(-1, par.N_INERTIAL)
    scale = np.linalg.norm(W, axis=0).max()
    norm = lambda name: np.linalg.norm(W[:, _col(name)])      # noqa: E731
    for body in par.BODIES:
        assert norm(f"{body}.m") == 0.0
    for i in range(3):
        for q in FRAME_LINK_IDLE:
            assert norm(f"frame_link{i + 1}.{q}") < 1e-14 * scale
        d = W[:, _col(f"frame_link{i + 1}.Ixx")] - W[:, _col(f"rotor_inertia_reflected[{i}]")]
        assert np.linalg.norm(d) < 1e-14 * scale
    for q in par.BODY_PARAMETERS:
        assert np.linalg.norm(W[:, _col(f"payload.{q}")] - W[:, _col(f"platform.{q}")]) < 1e-14 * scale


def test_base_parameters(shoulder):
    """The base parameters: rank found with a clear gap; tau = Y_b beta and Y_d = Y_b K_d on fresh states (1e-12 of
    scale: K_d holds O(1) coefficients found to about 1e-14); the same set and K_d (to 1e-10 of its scale) for
    another seed and twice the samples; the structural facts of test_regressor_structure seen in the set (every
    structurally idle or duplicate column dependent, the rotor inertia merged into the frame link's I_xx with
    coefficient 1, the payload into the platform); the platform's first moment lumped into the links' first
    moments (points on V_i move with connecting link i): its K_d columns have no entry on an inertia row."""
    name, model = shoulder
    bp = rg.base_parameters(model)
    assert bp.rank == RANKS[name] <= 51
    assert bp.diagonal[bp.independent].min() > 1e-3 and bp.diagonal[bp.dependent].max() < 1e-12
    psi, dpsi, ddpsi = _states(model, 50, 13)
    Y = rg.regressor(model, psi, dpsi, ddpsi)
    tau = model.np.inverse_dynamics(psi, dpsi, ddpsi)
    Yb = bp.base_regressor(Y)
    assert Yb.shape == (50, 3, bp.rank)
    assert _rel(Yb @ bp.beta(rg.inertial_parameters(model)), tau) < 1e-12
    assert np.max(np.abs(Yb @ bp.K_d - Y[..., bp.dependent])) < 1e-12 * np.abs(Y).max()
    pis = np.random.default_rng(14).normal(size=(4, par.N_INERTIAL))
    assert _rel(bp.beta(pis), np.stack([bp.beta(x) for x in pis])) < 1e-14      # batched pi: the same numbers

    other = rg.base_parameters(model, n_samples=400, seed=1)
    assert np.array_equal(other.independent, bp.independent)
    assert np.max(np.abs(other.K_d - bp.K_d)) < 1e-10 * np.abs(bp.K_d).max()

    ind = set(bp.names)
    idle = {f"{b}.m" for b in par.BODIES} | {f"frame_link{i + 1}.{q}" for i in range(3) for q in FRAME_LINK_IDLE}
    idle |= {f"payload.{q}" for q in par.BODY_PARAMETERS} | {f"rotor_inertia_reflected[{i}]" for i in range(3)}
    assert not ind & idle
    dep = list(bp.dependent)
    for i in range(3):
        col = bp.K_d[:, dep.index(_col(f"rotor_inertia_reflected[{i}]"))]
        row = list(bp.independent).index(_col(f"frame_link{i + 1}.Ixx"))
        assert abs(col[row] - 1) < 1e-12 and np.abs(np.delete(col, row)).max() < 1e-12
    for q in ("mcx", "mcy", "mcz"):
        assert f"platform.{q}" not in ind
        col = bp.K_d[:, dep.index(_col(f"platform.{q}"))]
        first_moment_rows = [k for k, n in enumerate(bp.names) if n.split(".")[-1] in ("mcx", "mcy", "mcz")]
        assert np.abs(np.delete(col, first_moment_rows)).max() < 1e-12 * np.abs(col).max()
        assert np.abs(col).max() > 0.1


def test_base_parameters_refuses_too_few_samples(paper_model):
    with pytest.raises(InputError, match=r"^n_samples = 10: must be >= 30"):
        rg.base_parameters(paper_model, n_samples=10)
