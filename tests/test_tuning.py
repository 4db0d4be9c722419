"""Tests of shoulder_ctrl.tuning: every figure is checked by a second, independent route.

* margins: the loop L(z) is rebuilt from transfer-function polynomials (scipy's cont2discrete,
  numpy polynomial products) and its crossovers found by root finding, against the margins
  python-control computes on the tuning module's state-space loop;
* poles: the characteristic polynomial is built by hand and its roots compared with the
  closed-loop state matrix and with the requested pair; the delay-free, exact-velocity double
  integrator is checked against its closed-form 2x2 closed loop;
* the computed-torque stability limit against the Jury conditions of that closed form;
* the coupled loop against python-control's own c2d + feedback interconnection;
* the gravity stiffness against finite differences through FK/IK;
* the tuned gains in simulation (when shoulder_ctrl.simulation is present).
"""

from __future__ import annotations

import json
import math
import tomllib

import numpy as np
import pytest
from scipy.optimize import brentq
from scipy.signal import cont2discrete

from shoulder_ctrl import tuning as T
from shoulder_ctrl.errors import InputError

from conftest import PAPER_PROBLEM, PROBLEMS


# ----------------------------------------------------------------------------- helpers
def _loop_polynomials(plant: T.JointPlant, kp, kd, filter_pole=0.0, velocity="difference"):
    """Numerator and denominator of L(z) (descending powers of z), built from polynomials."""
    ts, d = plant.sample_time, plant.delay_ticks
    den_c = np.polymul([plant.actuator_lag, 1.0], [plant.inertia, plant.viscous_friction, 0.0])
    den_c = np.trim_zeros(den_c, "f")
    if velocity == "exact":
        # L = z^-d (Kp P_theta + Kd P_omega), P_omega the ZOH of s P(s)
        num_t, den_t, _ = cont2discrete(([1.0], den_c), ts, method="zoh")
        num_w, den_w, _ = cont2discrete(([1.0, 0.0], den_c), ts, method="zoh")
        num_t, num_w = np.trim_zeros(np.ravel(num_t), "f"), np.trim_zeros(np.ravel(num_w), "f")
        num = np.polyadd(kp * np.polymul(num_t, den_w), kd * np.polymul(num_w, den_t))
        den = np.polymul(np.polymul(den_t, den_w), np.r_[1.0, np.zeros(d)])
        return num, den
    num_p, den_p, _ = cont2discrete(([1.0], den_c), ts, method="zoh")
    num_p = np.trim_zeros(np.ravel(num_p), "f")
    a = filter_pole
    # C(z) = Kp + Kd (1 - a)(z - 1) / (ts (z - a))
    num_c = np.polyadd(kp * ts * np.array([1.0, -a]), kd * (1 - a) * np.array([1.0, -1.0]))
    den_cz = ts * np.array([1.0, -a])
    num = np.polymul(num_c, num_p)
    den = np.polymul(np.polymul(den_cz, np.ravel(den_p)), np.r_[1.0, np.zeros(d)])
    return num, den


def _independent_margins(num, den, ts):
    """(GM dB, PM deg, gain crossover rad/s) of L = num/den by root finding on the unit circle."""
    nyq = math.pi / ts
    L = lambda w: np.polyval(num, np.exp(1j * w * ts)) / np.polyval(den, np.exp(1j * w * ts))
    w = np.geomspace(nyq * 1e-5, nyq * (1 - 1e-9), 20000)
    Lw = L(w)
    mag = np.abs(Lw)
    k = np.nonzero((mag[:-1] >= 1) & (mag[1:] < 1))[0][0]
    wgc = brentq(lambda x: abs(L(x)) - 1, w[k], w[k + 1], xtol=1e-12)
    ph = np.unwrap(np.angle(Lw))
    pm = (180 + math.degrees(np.angle(L(wgc))) + 180) % 360 - 180
    # phase crossover: the first crossing of -180 deg (mod 360) above the gain crossover
    s = np.sin(ph)                       # zero at every multiple of 180 deg
    cand = np.nonzero((w[:-1] > wgc) & (np.sign(s[:-1]) != np.sign(s[1:])) & (np.cos(ph[:-1]) < 0))[0]
    gms = []
    if cand.size:
        k = cand[0]
        wpc = brentq(lambda x: np.imag(L(x)), w[k], w[k + 1], xtol=1e-12)
        gms.append(-20 * math.log10(abs(L(wpc))))
    # at the Nyquist frequency z = -1 and L is real: a crossing when it is negative
    l_nyq = np.polyval(num, -1.0) / np.polyval(den, -1.0)
    if l_nyq < 0:
        gms.append(-20 * math.log10(abs(l_nyq)))
    return (min(gms) if gms else math.inf), pm, wgc


def _roots_match(roots, poles, tol=1e-7):
    """Every root is a pole; the poles left over sit at the origin (a non-minimal realisation)."""
    poles = list(np.asarray(poles, complex))
    for r in roots:
        k = int(np.argmin([abs(p - r) for p in poles]))
        assert abs(poles[k] - r) < tol * max(1.0, abs(r)), (r, poles)
        poles.pop(k)
    assert all(abs(p) < 1e-6 for p in poles), poles


PLANTS = [
    T.JointPlant(0.0015, 0.0, 0.0, 1e-3, 1),
    T.JointPlant(0.0024, 2e-3, 5e-4, 1e-3, 2),
    T.JointPlant(0.05, 1e-2, 0.0, 5e-4, 0),
]


# ----------------------------------------------------------------------------- margins and poles
@pytest.mark.parametrize("plant", PLANTS)
@pytest.mark.parametrize("filter_hz", [None, 150.0])
def test_margins_against_independent_loop(plant, filter_hz):
    target = T.DesignTarget(rate_hz=1 / plant.sample_time, bandwidth_hz=8.0, damping=0.8,
                            delay_ticks=plant.delay_ticks, actuator_lag=plant.actuator_lag,
                            velocity_filter_hz=filter_hz)
    design = T.design_pd(plant, target)
    f = design.figures
    num, den = _loop_polynomials(plant, design.kp, design.kd, target.filter_pole)
    gm_db, pm, wgc = _independent_margins(num, den, plant.sample_time)
    assert f.phase_margin_deg == pytest.approx(pm, abs=1e-6)
    assert f.gain_margin_db == pytest.approx(gm_db, abs=1e-6)
    assert f.gain_crossover_hz == pytest.approx(wgc / (2 * math.pi), rel=1e-7)


@pytest.mark.parametrize("plant", PLANTS)
def test_margins_exact_velocity(plant):
    target = T.DesignTarget(rate_hz=1 / plant.sample_time, bandwidth_hz=12.0, damping=0.6,
                            delay_ticks=plant.delay_ticks, actuator_lag=plant.actuator_lag, velocity="exact")
    design = T.design_pd(plant, target)
    num, den = _loop_polynomials(plant, design.kp, design.kd, velocity="exact")
    gm_db, pm, _ = _independent_margins(num, den, plant.sample_time)
    assert design.figures.phase_margin_deg == pytest.approx(pm, abs=1e-6)
    assert design.figures.gain_margin_db == pytest.approx(gm_db, abs=1e-6)


@pytest.mark.parametrize("plant", PLANTS)
@pytest.mark.parametrize("zeta", [0.5, 0.7, 1.0, 1.4])
def test_placed_poles_are_roots_of_the_characteristic_polynomial(plant, zeta):
    wn = 2 * math.pi * 6.0
    a = math.exp(-2 * math.pi * 200 * plant.sample_time)
    kp, kd = T.place_pd(plant, wn, zeta, "difference", a)
    num, den = _loop_polynomials(plant, kp, kd, a)
    roots = np.roots(np.polyadd(den, num))            # 1 + L = 0
    requested = T._requested_poles(wn, zeta, plant.sample_time)
    # ZOH pole mapping by hand: z = exp(T s), s = wn(-zeta +- j sqrt(1 - zeta^2))
    s = np.roots([1.0, 2 * zeta * wn, wn * wn])
    assert np.sort_complex(requested) == pytest.approx(np.sort_complex(np.exp(s * plant.sample_time)), abs=1e-12)
    tol = 1e-4 if zeta == 1.0 else 1e-8               # a double root is found to sqrt(eps)
    for z in requested:
        assert np.min(np.abs(roots - z)) < tol
    others = sorted(np.abs(roots))[:-2]
    assert max(others) <= np.abs(requested).max() + 1e-9      # the placed pair dominates
    loop = T.SampledLoop(plant, kp, kd, "difference", a)
    _roots_match(roots, loop.poles(), tol=1e-6)
    wn_got, zeta_got = T.pole_frequency(requested, plant.sample_time)
    assert zeta_got == pytest.approx([zeta, zeta] if zeta < 1 else zeta_got)
    if zeta < 1:
        assert wn_got == pytest.approx([wn, wn])
        assert loop.figures().dominant_damping == pytest.approx(zeta, abs=1e-9)


def test_delay_free_double_integrator_closed_form():
    """Exact velocity, no delay, no lag: the 2x2 ZOH closed loop solved by hand."""
    J, ts = 0.002, 1e-3
    plant = T.JointPlant(J, 0.0, 0.0, ts, 0)
    for wn, zeta in [(40.0, 0.7), (150.0, 0.9), (300.0, 0.5)]:
        z1, z2 = T._requested_poles(wn, zeta, ts)
        trace, det = (z1 + z2).real, (z1 * z2).real
        # Acl = [[1 - ts^2 kp / 2J, ts - ts^2 kd / 2J], [-ts kp / J, 1 - ts kd / J]]
        # trace = 2 - ts^2 kp / 2J - ts kd / J ; det = 1 - ts kd / J + ts^2 kp / 2J
        kd = J * (3 - trace - det) / (2 * ts)
        kp = 2 * J * (det - 1 + ts * kd / J) / ts**2
        kp_t, kd_t = T.place_pd(plant, wn, zeta, "exact")
        assert kp_t == pytest.approx(kp, rel=1e-9)
        assert kd_t == pytest.approx(kd, rel=1e-9)
        # and not the continuous formula (the discrete design differs from it)
        kp_c, kd_c = T.formula_gains(J, wn, zeta)
        assert abs(kd_t - kd_c) > 1e-4 * kd_c


def test_ct_stability_limit_against_jury_conditions():
    """Zero delay, exact velocity: Jury's conditions on the 2x2 closed loop, solved independently."""
    ts = 1e-3
    for zeta in (0.5, 0.7, 1.0):
        def jury(wn):
            kp, kd = wn * wn, 2 * zeta * wn
            trace = 2 - ts**2 * kp / 2 - ts * kd
            det = 1 - ts * kd + ts**2 * kp / 2
            a1, a0 = -trace, det
            return min(1 - abs(a0), 1 + a1 + a0, 1 - a1 + a0)
        w_lim = brentq(jury, 1.0, 1e4 * 0.99 * math.pi, xtol=1e-10)   # first violated condition
        got = T.stability_limit(zeta, 1 / ts, 0, velocity="exact")
        assert got == pytest.approx(w_lim, rel=1e-6)
    # with delay the limit is lower, and each is found by the closed-loop spectral radius
    lims = [T.stability_limit(0.7, 1000.0, d) for d in (0, 1, 2, 3)]
    assert all(a > b for a, b in zip(lims, lims[1:]))
    for d, w in zip((0, 1, 2, 3), lims):
        plant = T.JointPlant(1.0, 0.0, 0.0, 1e-3, d)
        assert T.SampledLoop(plant, *T.formula_gains(1.0, 0.999 * w, 0.7)).spectral_radius() < 1
        assert T.SampledLoop(plant, *T.formula_gains(1.0, 1.001 * w, 0.7)).spectral_radius() > 1


def test_bandwidth_of_a_sampled_loop_independently():
    plant = T.JointPlant(0.0015, 0.0, 0.0, 1e-3, 1)
    design = T.design_pd(plant, T.DesignTarget(bandwidth_hz=10.0, damping=0.7))
    # theta/theta_ref = Kp P z^-d / (1 + L) from the polynomials
    num_p, den_p, _ = cont2discrete(([1.0], [plant.inertia, 0.0, 0.0]), plant.sample_time, method="zoh")
    num_l, den_l = _loop_polynomials(plant, design.kp, design.kd)
    # Kp P z^-d / (1 + L) = Kp num_p * den_c / (den_l + num_l) with den_c = ts z (no filter)
    num_g = design.kp * np.polymul(np.trim_zeros(np.ravel(num_p), "f"), [plant.sample_time, 0.0])
    den_g = np.polyadd(den_l, num_l)
    G = lambda w: np.polyval(num_g, np.exp(1j * w * 1e-3)) / np.polyval(den_g, np.exp(1j * w * 1e-3))
    g0 = abs(G(0.0))
    assert g0 == pytest.approx(1.0, rel=1e-9)
    wb = brentq(lambda w: abs(G(w)) - g0 / math.sqrt(2), 2 * math.pi * 1, 2 * math.pi * 100)
    assert design.figures.bandwidth_hz == pytest.approx(wb / (2 * math.pi), rel=1e-8)
    assert wb / (2 * math.pi) == pytest.approx(10.0, rel=1e-8)


# ----------------------------------------------------------------------------- targets
def test_settling_target_met():
    plant = T.JointPlant(0.0015, 0.0, 0.0, 1e-3, 1)
    target = T.DesignTarget(settling_time=0.15, damping=0.8)
    d = T.design_pd(plant, target)
    assert d.figures.settling_time <= 0.15 + 1e-12
    assert d.figures.settling_time > 0.8 * 0.15
    import control
    info = control.step_info(T.SampledLoop(plant, d.kp, d.kd).step_system(), T=np.arange(0, 1.0, 1e-3))
    assert info["SettlingTime"] <= 0.15 + 1e-12


def test_phase_margin_target_met():
    plant = T.JointPlant(0.0015, 0.0, 0.0, 1e-3, 1)
    d = T.design_pd(plant, T.DesignTarget(bandwidth_hz=10.0, phase_margin_deg=50.0))
    num, den = _loop_polynomials(plant, d.kp, d.kd)
    _, pm, _ = _independent_margins(num, den, 1e-3)
    assert pm == pytest.approx(50.0, abs=1e-4)
    assert d.figures.bandwidth_hz == pytest.approx(10.0, rel=1e-6)
    assert 0.3 < d.zeta < 0.8
    # with one tick of delay a 10 Hz loop cannot have 60 deg: refused with the largest reachable
    with pytest.raises(InputError, match=r"phase_margin_deg = 60 deg: above the largest phase margin .*\(5\d\.\d deg"):
        T.design_pd(plant, T.DesignTarget(bandwidth_hz=10.0, phase_margin_deg=60.0))
    # ... which a faster loop (no delay) can
    d0 = T.design_pd(T.JointPlant(0.0015, 0.0, 0.0, 1e-3, 0),
                     T.DesignTarget(bandwidth_hz=10.0, phase_margin_deg=60.0, delay_ticks=0))
    assert d0.figures.phase_margin_deg == pytest.approx(60.0, abs=1e-4)


@pytest.mark.parametrize("kwargs, match", [
    ({"damping": 0.0}, r"damping = 0.*must be a finite number > 0"),
    ({"damping": -0.3}, r"damping = -0.3.*> 0"),
    ({"bandwidth_hz": 600.0}, r"bandwidth = 600 Hz: must be below the Nyquist frequency 500 Hz"),
    ({"bandwidth_hz": 5.0, "settling_time": 0.1}, r"give one target, not both"),
    ({"delay_ticks": -1}, r"delay_ticks = -1"),
    ({"velocity": "magic"}, r"velocity = 'magic'"),
    ({"settling_time": 0.001}, r"settling_time = 0.001 s: must be at least 4 control periods"),
    ({"phase_margin_deg": 95.0}, r"phase_margin_deg = 95 deg: must be in \(0, 90\)"),
])
def test_bad_targets_refused(kwargs, match):
    with pytest.raises(InputError, match=match):
        T.DesignTarget(**kwargs)


def _poly_bandwidth_hz(plant, kp, kd):
    """-3 dB bandwidth of Kp P z^-d / (1 + L) from the polynomials (difference velocity, no filter)."""
    num_p, _, _ = cont2discrete(([1.0], [plant.inertia, plant.viscous_friction, 0.0]), plant.sample_time, "zoh")
    num_l, den_l = _loop_polynomials(plant, kp, kd)
    num_g = kp * np.polymul(np.trim_zeros(np.ravel(num_p), "f"), [plant.sample_time, 0.0])
    den_g = np.polyadd(den_l, num_l)
    G = lambda w: abs(np.polyval(num_g, np.exp(1j * w * plant.sample_time))
                      / np.polyval(den_g, np.exp(1j * w * plant.sample_time)))
    w = np.geomspace(1.0, math.pi / plant.sample_time, 4000)
    k = np.nonzero(G(w) < G(0.0) / math.sqrt(2))[0][0]
    return brentq(lambda x: G(x) - G(0.0) / math.sqrt(2), w[k - 1], w[k]) / (2 * math.pi)


def test_unreachable_bandwidth_refused_with_the_computed_limit():
    plant = T.JointPlant(0.0015, 0.0, 0.0, 1e-3, 1)
    # the largest bandwidth: the peak over w_n of the placed loops' bandwidth, found independently
    scan = max(_poly_bandwidth_hz(plant, *T.place_pd(plant, w, 0.7)) for w in np.linspace(200, 360, 161))
    assert T.design_pd(plant, T.DesignTarget()).bandwidth_max_hz == pytest.approx(scan, rel=1e-4)
    with pytest.raises(InputError, match=r"bandwidth = 100 Hz: above the largest closed-loop bandwidth .*\(3\d\.\d Hz"):
        T.design_pd(plant, T.DesignTarget(bandwidth_hz=100.0))
    with pytest.raises(InputError, match=r"settling_time = 0.005 s: below the shortest"):
        T.design_pd(plant, T.DesignTarget(settling_time=0.005))
    # the limit falls with the delay: 30 Hz is fine with 1 tick and refused with 4
    T.design_pd(plant, T.DesignTarget(bandwidth_hz=30.0))
    with pytest.raises(InputError, match="bandwidth = 30 Hz: above"):
        T.design_pd(T.JointPlant(0.0015, 0.0, 0.0, 1e-3, 4), T.DesignTarget(bandwidth_hz=30.0, delay_ticks=4))


# ----------------------------------------------------------------------------- workspace and coupled loop
@pytest.fixture(scope="module")
def paper(paper_problem):
    paper_problem.model.compile()
    return paper_problem


@pytest.fixture(scope="module")
def paper_tuning(paper):
    return T.tune(paper)


def test_gravity_stiffness_against_finite_differences(paper):
    model = paper.model
    Gf = T.gravity_stiffness_function(model)
    rng = np.random.default_rng(3)
    for psi0 in rng.uniform(-0.6, 0.6, (3, 3)):
        theta0 = model.np.ik(psi0)
        h = 1e-6
        G_fd = np.zeros((3, 3))
        for j in range(3):
            cols = []
            for sgn in (1, -1):
                th = theta0.copy()
                th[j] += sgn * h
                psi = model.forward_kinematics(th, psi0, tol=1e-12)
                cols.append(model.np.inverse_dynamics(psi, np.zeros(3), np.zeros(3)))
            G_fd[:, j] = (cols[0] - cols[1]) / (2 * h)
        G = np.asarray(Gf(psi0).full())
        # the FK is solved to 1e-12 rad, so the central difference (h = 1e-6) carries ~1e-12 / h = 1e-6 of |G|
        assert G == pytest.approx(G_fd, abs=1e-6 * np.abs(G).max())
        # a Hessian of the potential in theta: symmetric to rounding, a few hundred eps of |G| (measured 7e-16)
        assert G == pytest.approx(G.T, abs=1e-13 * np.abs(G).max())


def test_workspace_survey(paper):
    s = T.workspace_inertia(paper.model, trajectory=paper.motion, n_trajectory=50)
    assert np.all(s.psi[0] == 0) and s.source[0] == "home"
    assert (s.source == "trajectory").sum() == 50
    M = s.M_theta
    assert np.abs(M - M.transpose(0, 2, 1)).max() < 1e-13 * np.abs(M).max()   # rounding of J^T M J: eps-level
    assert np.linalg.eigvalsh(M).min() > 0
    assert M[0] == pytest.approx(paper.model.np.joint_inertia(np.zeros(3)))
    assert np.all(s.effective("min") <= s.effective("nominal")) and np.all(s.effective("nominal") <= s.effective("max"))
    # the postures named as min / max really carry those inertias
    for case in ("min", "max"):
        idx = s.argcase(case)
        for j in range(3):
            assert paper.model.np.joint_inertia(s.psi[idx[j]])[j, j] == pytest.approx(s.effective(case)[j])
    # reaching beta = +-pi/2 (Euler singularity) drops postures
    wide = T.workspace_inertia(paper.model, extent=1.565, grid=5, n_random=0)
    assert wide.skipped > 0
    serial, parallel, euler = paper.model.np.singularity_measures(wide.psi)
    assert euler.min() >= 0.02 and parallel.min() >= 0.02


def test_coupled_loop_against_python_control_interconnection(paper, paper_tuning):
    import control
    r = paper_tuning
    t = r.target
    psi = np.array([0.5, -0.4, 0.3])
    M = paper.model.np.joint_inertia(psi)
    G = np.asarray(T.gravity_stiffness_function(paper.model)(psi).full())
    B = np.diag(r.friction)
    mine = T.coupled_poles(M[None], G[None], r.friction, r.kp, r.kd, t)[0]
    # python-control: continuous plant, c2d zoh, one tick of delay, PD on differences, feedback
    Minv = np.linalg.inv(M)
    A = np.block([[np.zeros((3, 3)), np.eye(3)], [-Minv @ G, -Minv @ B]])
    P = control.c2d(control.ss(A, np.vstack([np.zeros((3, 3)), Minv]), np.hstack([np.eye(3), np.zeros((3, 3))]),
                               np.zeros((3, 3))), t.sample_time, "zoh")
    z = control.tf([1, 0], [1], t.sample_time)
    delay = control.append(*[control.ss(1 / z)] * 3)
    Cs = [control.ss(r.kp[j] + r.kd[j] * (z - 1) / (t.sample_time * z)) for j in range(3)]
    C = control.append(*Cs)
    cl = control.feedback(control.series(delay, P), C)
    theirs = cl.poles()
    assert len(theirs) == len(mine)
    assert np.sort_complex(np.round(theirs, 9)) == pytest.approx(np.sort_complex(np.round(mine, 9)), abs=1e-7)


def test_zoh_batch_matches_control_c2d():
    import control
    rng = np.random.default_rng(0)
    for scale in (1.0, 1e3):            # ||A T|| from ~1e-2 to ~10 (scaling and squaring at work)
        A = scale * rng.normal(size=(4, 5, 5))
        B = rng.normal(size=(4, 5, 2))
        Ad, Bd = T._zoh(A, B, 2e-3)
        for k in range(4):
            sysd = control.c2d(control.ss(A[k], B[k], np.eye(5), np.zeros((5, 2))), 2e-3, "zoh")
            assert Ad[k] == pytest.approx(sysd.A, rel=1e-10, abs=1e-12 * np.abs(sysd.A).max())
            assert Bd[k] == pytest.approx(sysd.B, rel=1e-10, abs=1e-12 * np.abs(sysd.B).max())


# ----------------------------------------------------------------------------- the paper's shoulder
def test_paper_default_design(paper_tuning):
    r = paper_tuning
    assert r.success, r.message
    assert r.stable_all_postures
    assert r.coupled_spectral_radius.max() < 1
    assert r.bandwidth_hz == pytest.approx([10.0] * 3, rel=1e-6)
    for j, jd in enumerate(r.joints):
        assert jd.figures.dominant_damping == pytest.approx(0.7, abs=1e-9)
    # robustness cases use the surveyed extremes
    for c in ("min", "nominal", "max"):
        assert [f.inertia for f in r.robustness[c]] == pytest.approx(r.survey.effective(c))
    # the heaviest posture has the least damping and the lowest bandwidth
    for j in range(3):
        assert r.robustness["max"][j].dominant_damping < r.robustness["nominal"][j].dominant_damping
        assert r.robustness["max"][j].bandwidth_hz < r.robustness["nominal"][j].bandwidth_hz
    ct = r.computed_torque
    assert ct.kp == pytest.approx(ct.wn**2) and ct.kd == pytest.approx(2 * 0.7 * ct.wn)
    assert ct.figures.bandwidth_hz == pytest.approx(10.0, rel=1e-6)
    assert ct.wn < r.ct_stability_limit[1]
    s = r.summary()
    for key in ("kp", "kd", "gain_margin_db_min", "phase_margin_deg_min", "bandwidth_hz", "stable_all_postures"):
        assert key in s
    json.dumps(__import__("shoulder_ctrl.report", fromlist=["to_jsonable"]).to_jsonable(s))


def test_coupled_check_catches_what_the_diagonal_misses(paper_tuning):
    """Gains stable on every joint at its min / nominal / max diagonal inertia can still be
    unstable in the coupled loop: the smallest eigenvalue of M_theta is below every diagonal term."""
    r = paper_tuning
    sv = r.survey
    assert np.linalg.eigvalsh(sv.M_theta).min() < 0.8 * sv.diagonal.min()
    kp, kd = np.full(3, 4.75), np.full(3, 1.0)       # a lot of derivative gain with one tick of delay
    robustness, poles, problems = T.check_gains(sv, r.friction, kp, kd, r.target)
    assert all(f.stable for c in robustness for f in robustness[c])
    assert np.abs(poles).max() > 1
    assert len(problems) == 1 and problems[0].startswith("coupled loop unstable at")
    # the unstable postures are those whose lightest inertia direction is lighter than any diagonal
    rho = np.abs(poles).max(axis=1)
    lam = np.linalg.eigvalsh(sv.M_theta[rho >= 1])[:, 0]
    assert lam.max() < sv.diagonal.min()


def test_gain_scheduling_keeps_the_per_joint_poles(paper_tuning):
    """Scaled by J(psi)/J(home), a frictionless joint's sampled loop is the same at every inertia."""
    r = paper_tuning
    sv = r.survey
    kps, kds = T.scheduled_gains(r.kp, r.kd, sv, sv.M_theta)
    t = r.target
    for case in ("min", "max"):
        k = sv.argcase(case)
        for j in range(3):
            J = sv.M_theta[k[j], j, j]
            loop = T.SampledLoop(T.JointPlant(float(J), 0.0, 0.0, t.sample_time, t.delay_ticks), kps[k[j], j], kds[k[j], j])
            ref = T.SampledLoop(T.JointPlant(float(sv.effective("nominal")[j]), 0.0, 0.0, t.sample_time,
                                             t.delay_ticks), r.kp[j], r.kd[j])
            assert np.sort_complex(loop.poles()) == pytest.approx(np.sort_complex(ref.poles()), abs=1e-10)
    # batched per-posture gains in the coupled loop equal one posture at a time
    one = T.coupled_poles(sv.M_theta[5:6], sv.G_theta[5:6], r.friction, kps[5], kds[5], t)
    assert np.sort_complex(one[0]) == pytest.approx(np.sort_complex(r.scheduled_poles[5]), abs=1e-12)
    # the coupling is what is left: the scheduled loop still spreads its damping over the postures
    st = T.dominant_pole_stats(r.scheduled_poles, t.sample_time)
    assert st["zeta_min"] < 0.65 and st["max_modulus"] < 1


def test_toml_fragment_is_a_scenario_controller(paper_tuning, tmp_path):
    text = paper_tuning.to_toml()
    data = tomllib.loads(text)
    assert data["controller"]["kind"] == "pd_feedforward"
    assert data["controller"]["kp"] == pytest.approx(paper_tuning.kp.tolist(), rel=1e-5)
    assert data["control"]["rate"] == 1000.0
    scenario = pytest.importorskip("shoulder_ctrl.scenario")
    sc = tmp_path / "tuned.toml"
    sc.write_text(f'problem = "{PAPER_PROBLEM}"\nduration = 0.1\n\n' + text)
    loaded = scenario.load_scenario(sc)
    assert loaded.controller["kp"] == pytest.approx(paper_tuning.kp, rel=1e-5)
    assert loaded.settings.control_rate == paper_tuning.target.rate_hz


@pytest.mark.parametrize("path", sorted(PROBLEMS.glob("*.toml")), ids=lambda p: p.stem)
def test_every_problem_tunes(path):
    import shoulder_ctrl
    prob = shoulder_ctrl.load_problem(path)
    prob.model.compile()
    r = T.tune(prob, T.DesignTarget(bandwidth_hz=8.0))
    assert r.design_success, r.design_message
    assert r.bandwidth_hz == pytest.approx([8.0] * 3, rel=1e-6)


# ----------------------------------------------------------------------------- LQR comparison
@pytest.fixture(scope="module")
def paper_lqr(paper, paper_tuning):
    r = paper_tuning
    return T.lqr_comparison(r.survey, r.friction, r.kp, r.kd, r.target, min(r.bandwidth_hz), model=paper.model,
                            pd_poles=r.coupled_poles)


def test_lqr_gain_solves_the_discrete_riccati_equation(paper_lqr):
    from scipy.linalg import solve_discrete_are
    d = paper_lqr.design
    assert d.success, d.message
    A, B, Q, R = d.A, d.B, d.Q, d.R
    assert A.shape == (9, 9) and B.shape == (9, 3) and d.K.shape == (3, 9)      # e, de, one tick of commands
    S = solve_discrete_are(A, B, Q, R)
    K = np.linalg.solve(R + B.T @ S @ B, B.T @ S @ A)
    assert d.K == pytest.approx(K, rel=1e-7, abs=1e-9 * np.abs(K).max())
    assert d.riccati == pytest.approx(S, rel=1e-7, abs=1e-9 * np.abs(S).max())
    resid = A.T @ S @ A - S - A.T @ S @ B @ K + Q
    assert np.abs(resid).max() < 1e-9 * np.abs(S).max()
    sv = paper_lqr.figures
    assert d.kp == pytest.approx(d.K[:, :3]) and d.kd == pytest.approx(d.K[:, 3:6])
    # symmetric plant at home and symmetric weights make kp symmetric exactly; what is left is the
    # rounding of the Riccati solve, bounded by eps * cond(S) ~ 2e-16 * 3e8 ~ 7e-8 relative (the K check
    # above uses 1e-7 for that reason). Measured: 3e-13 of max |kp| with 1 and 2 BLAS threads.
    assert d.kp == pytest.approx(d.kp.T, abs=1e-9 * np.abs(d.kp).max())
    assert np.all(np.linalg.eigvalsh(d.kp) > 0) and np.all(np.linalg.eigvalsh(d.kd) > 0)
    assert sv["lqr_pd"]["n_postures"] == sv["pd"]["n_postures"]


def test_lqr_design_model_against_python_control(paper, paper_lqr, paper_tuning):
    import control
    d = paper_lqr.design
    r = paper_tuning
    M, G = r.survey.M_theta[0], r.survey.G_theta[0]
    Minv = np.linalg.inv(M)
    Ac = np.block([[np.zeros((3, 3)), np.eye(3)], [-Minv @ G, -Minv @ np.diag(r.friction)]])
    P = control.c2d(control.ss(Ac, np.vstack([np.zeros((3, 3)), Minv]), np.eye(6), np.zeros((6, 3))),
                    r.target.sample_time, "zoh")
    assert d.A[:6, :6] == pytest.approx(P.A, abs=1e-12)
    assert d.A[:6, 6:9] == pytest.approx(P.B, abs=1e-12)       # the delayed command acts on the plant
    assert d.B[6:9] == pytest.approx(np.eye(3)) and np.all(d.B[:6] == 0) and np.all(d.A[6:] == 0)


def test_lqr_closed_loop_stable_with_the_dlqr_poles(paper_lqr):
    d = paper_lqr.design
    eig = np.linalg.eigvals(d.A - d.B @ d.K)
    assert np.abs(eig).max() < 1
    assert np.sort_complex(np.round(eig, 10)) == pytest.approx(np.sort_complex(np.round(d.poles, 10)), abs=1e-9)
    # the dominant pair of each mode sits at the weight's w_n (three unit double integrators) within 5 %
    wn, zeta = T.pole_frequency(eig, 1e-3)
    slow = np.argsort(-np.abs(eig))[:6]
    assert wn[slow] == pytest.approx(d.wn, rel=0.05)
    assert paper_lqr.figures["lqr_state"]["home_pole_modulus"] == pytest.approx(np.abs(eig).max(), abs=1e-12)


def test_lqr_pd_matches_the_bandwidth_and_beats_the_pd_on_the_worst_pole(paper_lqr, paper_tuning):
    f = paper_lqr.figures
    assert min(f["lqr_pd"]["bandwidth_home_hz"]) == pytest.approx(10.0, rel=1e-6)
    # the coupled PD law, sampled with the delay and the differences, is stable everywhere and its
    # slowest pole over the postures is no slower than the designed diagonal PD's
    assert f["lqr_pd"]["stable_all_postures"] and f["lqr_state"]["stable_all_postures"]
    assert f["lqr_pd"]["max_pole_modulus"] <= f["pd"]["max_pole_modulus"]
    assert f["pd"]["max_pole_modulus"] == pytest.approx(paper_tuning.coupled_spectral_radius.max(), abs=1e-12)


def test_lqr_pd_poles_against_python_control_interconnection(paper, paper_lqr, paper_tuning):
    """The full-matrix PD law in the coupled loop, against c2d + delay + MIMO PD + feedback."""
    import control
    d = paper_lqr.design
    r = paper_tuning
    t = r.target
    ts = t.sample_time
    for psi in (np.zeros(3), np.array([0.5, -0.4, 0.3]), np.full(3, math.pi / 4)):
        M = paper.model.np.joint_inertia(psi)
        G = np.asarray(T.gravity_stiffness_function(paper.model)(psi).full())
        mine = T.coupled_poles(M[None], G[None], r.friction, d.kp, d.kd, t, gain_matrices=True)[0]
        Minv = np.linalg.inv(M)
        A = np.block([[np.zeros((3, 3)), np.eye(3)], [-Minv @ G, -Minv @ np.diag(r.friction)]])
        P = control.c2d(control.ss(A, np.vstack([np.zeros((3, 3)), Minv]), np.hstack([np.eye(3), np.zeros((3, 3))]),
                                   np.zeros((3, 3))), ts, "zoh")
        z = control.tf([1, 0], [1], ts)
        delay = control.append(*[control.ss(1 / z)] * 3)
        # v_k = (theta_k - theta_(k-1)) / ts: state theta_(k-1); u = Kp theta + Kd v
        C = control.ss(np.zeros((3, 3)), np.eye(3), -d.kd / ts, d.kp + d.kd / ts, ts)
        theirs = control.feedback(control.series(delay, P), C).poles()
        assert np.sort_complex(np.round(theirs, 9)) == pytest.approx(np.sort_complex(np.round(mine, 9)), abs=1e-7)


def test_lqr_margins_put_a_pole_on_the_unit_circle(paper_lqr, paper_tuning):
    """Loop j times its gain margin (or rotated by its phase margin), the others closed, has a
    closed-loop pole on the unit circle: the margins checked through eigenvalues, not L(z)."""
    r = paper_tuning
    d = paper_lqr.design
    sv = r.survey
    t = r.target
    laws = {"pd": (r.kp, r.kd, False), "lqr_pd": (d.kp, d.kd, True)}
    systems = {}
    for name, (kp, kd, mat) in laws.items():
        ol = T.coupled_closed_loop(sv.M_theta[:1], sv.G_theta[:1], r.friction, kp, kd, t, open_loop=True,
                                   gain_matrices=mat)
        systems[name] = (ol["A"][0], ol["B"][0], ol["C"] if ol["C"].ndim == 2 else ol["C"][0])
    systems["lqr_state"] = (d.A, d.B, d.K)
    for name, (A, B, K) in systems.items():
        f = paper_lqr.figures[name]
        for j in range(3):
            o = [i for i in range(3) if i != j]
            base = A - B[:, o] @ K[o]
            g = 10 ** (f["gain_margin_db"][j] / 20)
            assert np.abs(np.linalg.eigvals(base - g * np.outer(B[:, j], K[j]))).max() == pytest.approx(1, abs=1e-7)
            rot = np.exp(-1j * math.radians(f["phase_margin_deg"][j]))
            lam = np.abs(np.linalg.eigvals(base - rot * np.outer(B[:, j], K[j])))
            assert np.abs(lam - 1).min() < 1e-7
            assert f["gain_margin_db"][j] > 6 and f["phase_margin_deg"][j] > 45
    # the PD's coupled margins at home agree with its per-joint loops (home is nearly decoupled)
    for j in range(3):
        per_joint = r.robustness["nominal"][j]
        assert paper_lqr.figures["pd"]["phase_margin_deg"][j] == pytest.approx(per_joint.phase_margin_deg, abs=0.2)
        assert paper_lqr.figures["pd"]["gain_margin_db"][j] == pytest.approx(per_joint.gain_margin_db, abs=0.05)


def test_lqr_prediction_with_matrix_gains_equals_diagonal(paper, paper_tuning):
    """predict_response with diagonal matrices gives exactly the vector-gain prediction."""
    r = paper_tuning
    t = r.target
    loop = T.LoopSettings(t.rate_hz, t.delay_ticks, False, (0.0, 0.0, 0.0), None, 0.0)
    ref = T.HoldReference((0.0, 0.0, 0.0), 0.1)
    off = np.array([0.01, -0.005, 0.004])
    a = T.predict_response(paper.model, paper.model, ref, r.kp, r.kd, loop, 0.1, off)
    b = T.predict_response(paper.model, paper.model, ref, np.diag(r.kp), np.diag(r.kd), loop, 0.1, off)
    assert np.array_equal(a["e"], b["e"])


def test_an_unstable_loop_prediction_stops_as_diverged_without_numeric_warnings(paper, paper_tuning):
    """A negated damping gain makes the sampled loop unstable: the prediction stops at DIVERGED, says from which
    tick, gives an infinite error (never settles, no bandwidth) and no overflow warning; the stable
    gains' prediction of the same case is finite and not diverged."""
    import warnings
    r = paper_tuning
    # exact state: the rates are not bounded by the encoder's wrapped differences (pi per tick)
    loop = T.LoopSettings(r.target.rate_hz, r.target.delay_ticks, True, (0.0, 0.0, 0.0), None, 0.0)
    ref = T.HoldReference((0.0, 0.0, 0.0), 2.0)
    off = np.array([0.01, -0.005, 0.004])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        bad = T.predict_response(paper.model, paper.model, ref, r.kp, -r.kd, loop, 2.0, off)
        good = T.predict_response(paper.model, paper.model, ref, r.kp, r.kd, loop, 2.0, off)
        k = bad["diverged_at"]
        assert k is not None and 0 < k < len(bad["t"])
        assert np.isfinite(bad["e"][:k]).all() and np.isinf(bad["e"][k:]).all()
        assert np.abs(bad["e"][k - 1]).max() > 1e3 * np.abs(off).max()     # it grew before it stopped
        assert np.isnan(T.bandwidth_from_step(bad["t"], 1 - bad["e"][:, 0] / bad["e"][0, 0]))
        assert T.step_metrics(bad["t"], bad["e"][:, 0], bad["e"][0, 0])["settling_time"] == np.inf
        assert good["diverged_at"] is None and np.isfinite(good["e"]).all()

def test_cli_tune_lqr(tmp_path):
    from typer.testing import CliRunner
    from shoulder_ctrl.cli import app
    out = tmp_path / "tune"
    res = CliRunner().invoke(app, ["tune", str(PAPER_PROBLEM), "--bandwidth", "6", "--damping", "0.8", "--lqr",
                                   "--out", str(out), "--json", str(tmp_path / "t.json")])
    assert res.exit_code == 0, res.output
    s = json.loads((tmp_path / "t.json").read_text())
    lqr = s["lqr"]
    assert lqr["success"] is True
    assert np.array(lqr["kp"]).shape == (3, 3) and np.array(lqr["kd"]).shape == (3, 3)
    assert lqr["weights"]["zeta"] == pytest.approx(0.8)            # c = 4 zeta^2 - 2 > 0
    assert min(lqr["figures"]["lqr_pd"]["bandwidth_home_hz"]) == pytest.approx(6.0, rel=1e-6)
    for law in ("pd", "lqr_pd", "lqr_state"):
        assert {"max_pole_modulus", "gain_margin_db", "phase_margin_deg", "dominant_poles"} <= set(lqr["figures"][law])
    assert "LQR on the linearised coupled model" in (out / "tune_report.md").read_text()
    res = CliRunner().invoke(app, ["tune", str(PAPER_PROBLEM), "--out", str(out), "--json", str(tmp_path / "n.json")])
    assert res.exit_code == 0, res.output
    assert json.loads((tmp_path / "n.json").read_text())["lqr"] is None      # off by default


# ----------------------------------------------------------------------------- CLI
def test_cli_tune(tmp_path):
    from typer.testing import CliRunner
    from shoulder_ctrl.cli import app
    out = tmp_path / "tune"
    res = CliRunner().invoke(app, ["tune", str(PAPER_PROBLEM), "--bandwidth", "6", "--damping", "0.8",
                                   "--out", str(out), "--json", str(tmp_path / "t.json")])
    assert res.exit_code == 0, res.output
    s = json.loads((tmp_path / "t.json").read_text())
    assert s["bandwidth_hz"] == pytest.approx([6.0] * 3, rel=1e-6)
    assert s["stable_all_postures"] is True
    for f in ("tune_gains.toml", "tune_report.md", "tune_bode.png", "tune_step.png", "tune_poles.png"):
        assert (out / f).is_file()


@pytest.mark.parametrize("args, match", [
    (["--damping", "-1"], "damping = -1.0: must be a finite number > 0"),
    (["--bandwidth", "80"], "bandwidth = 80 Hz: above the largest closed-loop bandwidth"),
    (["--bandwidth", "3", "--settling", "0.2"], "give one target, not both"),
])
def test_cli_tune_bad_targets(tmp_path, args, match):
    from typer.testing import CliRunner
    from shoulder_ctrl.cli import app
    res = CliRunner().invoke(app, ["tune", str(PAPER_PROBLEM), "--out", str(tmp_path), *args])
    assert res.exit_code == 2
    assert match in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1
    assert "Traceback" not in res.stderr


# ----------------------------------------------------------------------------- verification in simulation
simulate_mod = pytest.importorskip("shoulder_ctrl.simulation")


def test_predictor_equals_the_closed_loop_matrices(paper, paper_tuning):
    """The explicit tick-by-tick predictor (measurement delay, as the simulator) and the
    closed-loop state matrix (actuation delay) give the same recovery from an offset."""
    r = paper_tuning
    t = r.target
    psi0 = np.array([0.3, -0.2, 0.25])
    model = paper.model
    e0 = np.array([0.01, -0.006, 0.004])
    off = np.linalg.solve(model.np.velocity_map(psi0), e0)
    loop = T.LoopSettings(t.rate_hz, t.delay_ticks, False, (0.0, 0.0, 0.0), None, 0.0)
    pred = T.predict_response(model, model, T.HoldReference(tuple(psi0), 0.3), r.kp, r.kd, loop, 0.3, off)
    e_start = pred["e"][0]           # the exact nonlinear joint offset of that psi offset
    M = model.np.joint_inertia(psi0)[None]
    G = T._unmap(T.gravity_stiffness_function(model), psi0[None])
    cl = T.coupled_closed_loop(M, G, r.friction, r.kp, r.kd, t)
    A = cl["A"][0]
    X = np.zeros(A.shape[0])
    X[0:3] = e_start
    X[6:9] = -r.kp * e_start          # the delay line holds the command the offset produced
    X[9:12] = e_start                 # the previous reading
    traj = []
    for _ in range(len(pred["t"])):
        traj.append(X[0:3].copy())
        X = A @ X
    assert np.abs(np.array(traj) - pred["e"]).max() < 1e-12 * 1e3 * np.abs(e_start).max()


@pytest.fixture(scope="module")
def sim_recovery(paper, paper_tuning):
    """The tuned gains recovering from a 1 degree offset of every joint at home, in simulation."""
    from shoulder_ctrl.controllers import make_controller
    r = paper_tuning
    model = paper.model
    sens, _ = T._sim_loop(r.target)
    off = np.linalg.solve(model.np.velocity_map(np.zeros(3)), np.full(3, math.radians(1.0)))
    settings = simulate_mod.SimulationSettings(duration=0.8, control_rate=r.target.rate_hz, sensors=sens,
                                               initial_offset=tuple(off))
    sim = simulate_mod.simulate(model, make_controller("pd_feedforward", model, r.kp, r.kd),
                                T.HoldReference((0.0, 0.0, 0.0), 0.8), settings)
    assert sim.success, sim.message
    return sim, off


def test_tuned_gains_meet_their_targets_in_simulation(paper_tuning, sim_recovery):
    r = paper_tuning
    sim, _ = sim_recovery
    e = -sim.joint_error
    for j in range(3):
        y = 1 - e[:, j] / e[0, j]
        # the bandwidth measured from the simulated response (its own DTFT), against the 10 Hz target
        assert T.bandwidth_from_step(sim.t, y) == pytest.approx(10.0, rel=0.04)
        m = T.step_metrics(sim.t, e[:, j], e[0, j])
        f = r.robustness["nominal"][j]
        assert m["overshoot_pct"] == pytest.approx(f.overshoot_pct, abs=0.6)   # gravity stiffness: < 0.6 point
        assert abs(m["settling_time"] - f.settling_time) <= 3 * r.target.sample_time


def test_simulated_recovery_matches_the_linearised_prediction(paper, paper_tuning, sim_recovery):
    r = paper_tuning
    sim, off = sim_recovery
    t = r.target
    loop = T.LoopSettings(t.rate_hz, t.delay_ticks, False, (0.0, 0.0, 0.0), None, 0.0)
    pred = T.predict_response(paper.model, paper.model, T.HoldReference((0.0, 0.0, 0.0), 0.8), r.kp, r.kd,
                              loop, 0.8, off)
    e = -sim.joint_error
    # 1 deg offsets: the nonlinearity about the posture is a few 1e-3 of the offset
    assert np.abs(pred["e"] - e).max() < 5e-3 * np.abs(e[0]).max()


def test_exact_state_design_in_simulation(paper):
    """Another target (6 Hz, damping 1, no delay, exact rates) on the simulator's exact sensors."""
    from shoulder_ctrl.controllers import make_controller
    target = T.DesignTarget(bandwidth_hz=6.0, damping=1.0, delay_ticks=0, velocity="exact")
    r = T.tune(paper, target)
    assert r.success
    model = paper.model
    off = np.linalg.solve(model.np.velocity_map(np.zeros(3)), np.array([0.0, math.radians(1.0), 0.0]))
    sens, _ = T._sim_loop(target)
    assert sens.kind == "exact"
    sim = simulate_mod.simulate(model, make_controller("pd_feedforward", model, r.kp, r.kd),
                                T.HoldReference((0.0, 0.0, 0.0), 1.0),
                                simulate_mod.SimulationSettings(duration=1.0, sensors=sens, initial_offset=tuple(off)))
    e = -sim.joint_error
    j = int(np.argmax(np.abs(e[0])))
    assert T.bandwidth_from_step(sim.t, 1 - e[:, j] / e[0, j]) == pytest.approx(6.0, rel=0.03)
    m = T.step_metrics(sim.t, e[:, j], e[0, j])
    assert m["overshoot_pct"] == pytest.approx(r.robustness["nominal"][j].overshoot_pct, abs=0.3)


def test_computed_torque_gains_in_simulation(paper, paper_tuning):
    from shoulder_ctrl.controllers import make_controller
    r = paper_tuning
    ct = r.computed_torque
    model = paper.model
    sens, _ = T._sim_loop(r.target)
    off = np.full(3, math.radians(1.0))
    sim = simulate_mod.simulate(model, make_controller("computed_torque", model, np.full(3, ct.kp), np.full(3, ct.kd)),
                                T.HoldReference((0.0, 0.0, 0.0), 0.8),
                                simulate_mod.SimulationSettings(duration=0.8, sensors=sens, initial_offset=tuple(off)))
    err = sim.psi - sim.psi_ref
    for a in range(3):
        y = 1 - err[:, a] / err[0, a]
        assert T.bandwidth_from_step(sim.t, y) == pytest.approx(10.0, rel=0.03)
        m = T.step_metrics(sim.t, err[:, a], err[0, a])
        assert m["overshoot_pct"] == pytest.approx(ct.figures.overshoot_pct, abs=0.5)


def test_bandwidth_from_step_against_the_model():
    """The response-based bandwidth of a known loop's step response equals its model bandwidth."""
    import control
    plant = T.JointPlant(0.002, 1e-3, 3e-4, 1e-3, 1)
    d = T.design_pd(plant, T.DesignTarget(bandwidth_hz=7.0, damping=0.9, actuator_lag=3e-4))
    loop = T.SampledLoop(plant, d.kp, d.kd)
    tt = np.arange(0, 3.0, 1e-3)
    y = np.asarray(control.step_response(loop.step_system(), T=tt).outputs).reshape(-1)
    assert T.bandwidth_from_step(tt, y) == pytest.approx(7.0, rel=1e-6)


@pytest.mark.slow
def test_verify_end_to_end(paper, paper_tuning, tmp_path, monkeypatch):
    v = T.verify(paper_tuning, paper)
    rows = v.verification["rows"]
    cases = {r["case"] for r in rows}
    assert {"offset at home", "rest-to-rest move", "computed torque, offset at home"} <= cases
    assert any(c in cases for c in ("time-optimal cycle", "problem motion"))
    for r in rows:
        if r["condition"] == "nominal" and r["quantity"] in ("overshoot (%)", "bandwidth (Hz)") \
                and np.isfinite(r["predicted, linearised coupled"]):
            assert r["simulated"] == pytest.approx(r["predicted, linearised coupled"], rel=0.05, abs=0.1)
        if r["quantity"].startswith("rms joint error") and "counts" not in r["condition"]:
            assert r["simulated"] == pytest.approx(r["predicted, linearised coupled"], rel=0.1)
    import shoulder_ctrl.report.tuning as rt
    from shoulder_ctrl.report.tuning import write_outputs
    handed, render = [], rt.render_figure
    monkeypatch.setattr(rt, "render_figure", lambda draw, data, path: handed.append(path.name) or render(draw, data, path))
    files = write_outputs(v, tmp_path)
    assert (tmp_path / "tune_verify.png") in files
    assert "Verification in simulation" in (tmp_path / "tune_report.md").read_text()
    # the stage's largest figure handed to a figure worker first (the small ones left for the tail's end);
    # the files listed design first, as before
    assert handed[0] == "tune_verify.png" and sorted(handed) == sorted(f.name for f in files if f.suffix == ".png")
    assert [f.name for f in files if f.suffix == ".png"][-1] == "tune_verify.png"
