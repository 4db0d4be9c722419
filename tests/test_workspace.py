"""Workspace and dexterity (issue 22, item 3): reachability, singularity distances, the inverse condition
number of the omega -> dtheta map, the global conditioning index on the Haar measure, link clearance,
the [workspace] table and the ``workspace`` command."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from typer.testing import CliRunner

from conftest import PAPER_PROBLEM
from shoulder_ctrl.errors import InputError, ProblemFileError
from shoulder_ctrl.workspace import (arc_distance, chart, cone_grid, cone_margin, cone_measure, evaluate_orientations,
                                     inverse_condition, link_angle, point_arc_distance, tilt_torsion_angles,
                                     tilt_torsion_rotation, velocity_jacobian, workspace, workspace_settings, zyx_angles)
from shoulder_ctrl.workspace.geometry import link_arcs


@pytest.fixture(scope="module")
def model(paper_problem):
    m = paper_problem.model
    m.compile(["ik", "velocity_map", "singularity"])
    return m


def _haar_rotations(n, rng):
    """n rotations uniform on SO(3) (Haar): unit quaternions uniform on S^3."""
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    return np.stack([np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
                     np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
                     np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1)], -2)


def _skew(w):
    return np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])


def _expm(w):
    from scipy.linalg import expm
    return expm(_skew(w))


# ----------------------------------------------------------------------------- dexterity
def test_inverse_condition_matches_svd():
    rng = np.random.default_rng(1)
    J = rng.normal(size=(2000, 3, 3)) * rng.uniform(1e-3, 1e3, size=(2000, 1, 1))
    sv = np.linalg.svd(J, compute_uv=False)
    assert np.allclose(inverse_condition(J), sv[:, 2] / sv[:, 0], rtol=1e-9, atol=1e-13)
    # nearly singular: sigma_min / sigma_max down to 1e-10, accurate relative to itself
    U, _ = np.linalg.qr(rng.normal(size=(200, 3, 3)))
    V, _ = np.linalg.qr(rng.normal(size=(200, 3, 3)))
    s = np.stack([np.ones(200), rng.uniform(1e-3, 1, 200), 10.0 ** rng.uniform(-10, -2, 200)], axis=1)
    Js = U @ (s[:, :, None] * V)
    assert np.allclose(inverse_condition(Js), s[:, 2], rtol=1e-5, atol=0)
    # exactly singular, isotropic (scaled orthogonal, a signed permutation), not finite
    special = np.stack([np.diag([1.0, 2.0, 0.0]), 3.0 * U[0], -np.eye(3)[[2, 0, 1]], np.full((3, 3), np.nan)])
    out = inverse_condition(special)
    assert out[0] == 0.0 and abs(out[1] - 1) < 1e-14 and out[2] == 1.0 and np.isnan(out[3])


def test_dexterity_is_exactly_one_at_home(model, paper_problem):
    J = velocity_jacobian(model, np.zeros((1, 3)))
    assert abs(inverse_condition(J)[0] - 1.0) <= 4 * np.finfo(float).eps
    sv = np.linalg.svd(J[0], compute_uv=False)
    assert sv[0] / sv[2] == pytest.approx(1.0, abs=1e-14)           # isotropic (Gosselin & Angeles 1989)
    m = evaluate_orientations(model, np.zeros((1, 3)))
    assert m.reachable[0] and m.dexterity[0] == pytest.approx(1.0, abs=4e-16)
    assert np.allclose(m.serial, 1.0) and m.parallel[0] == pytest.approx(1.0) and m.euler[0] == pytest.approx(1.0)


def test_velocity_jacobian_maps_angular_velocity_to_joint_rates(model):
    """dtheta = J omega against central differences of the model's IK along R(e) = exp(e [omega]) R."""
    rng = np.random.default_rng(2)
    for psi in rng.uniform(-0.6, 0.6, size=(5, 3)):
        J = velocity_jacobian(model, psi[None])[0]
        R = chart(psi[None])[0][0]
        w = rng.normal(size=3)
        h = 1e-6
        th = [model.np.ik(zyx_angles(_expm(s * h * w) @ R)[0]) for s in (1, -1)]
        fd = np.angle(np.exp(1j * (th[0] - th[1]))) / (2 * h)
        assert np.allclose(J @ w, fd, rtol=1e-7, atol=1e-7 * np.abs(fd).max())


def test_dexterity_does_not_depend_on_the_euler_angles(model):
    """The same rotation by two ZYX triples (alpha + pi, pi - beta, gamma + pi): K and E differ, J = K E^-1 does not."""
    rng = np.random.default_rng(3)
    psi1 = rng.uniform([-3, -1.2, -3], [3, 1.2, 3], size=(50, 3))
    psi2 = np.angle(np.exp(1j * (np.array([np.pi, np.pi, np.pi]) + np.array([1, -1, 1]) * psi1)))
    R1, R2 = chart(psi1)[0], chart(psi2)[0]
    assert np.allclose(R1, R2, atol=1e-14)
    K1, K2 = model.np.velocity_map(psi1), model.np.velocity_map(psi2)
    assert not np.allclose(K1, K2, atol=1e-3)                          # the charts really differ
    J1, J2 = velocity_jacobian(model, psi1), velocity_jacobian(model, psi2)
    assert np.allclose(J1, J2, rtol=1e-10, atol=1e-10)
    assert np.allclose(inverse_condition(J1), inverse_condition(J2), rtol=1e-10, atol=0)
    m1, m2 = evaluate_orientations(model, psi1), evaluate_orientations(model, psi2)
    assert np.allclose(m1.dexterity, m2.dexterity, rtol=1e-10) and np.allclose(m1.parallel, m2.parallel, rtol=1e-10)


def test_parallel_singular_posture_has_zero_dexterity(model):
    """Approaching a posture where A loses rank, 1/kappa -> 0; where the model calls a posture
    parallel-singular (check_posture), 1/kappa is as small. (For the orthogonal design the parallel
    singular set borders the serial one: A's rank drops next to U_i || V_i.)"""
    from scipy.optimize import minimize

    from shoulder_ctrl.errors import SingularPostureError
    from shoulder_ctrl.model import PARALLEL_TOL, SERIAL_TOL

    def parallel(psi):
        return float(inverse_condition(np.asarray(model.np.call("singularity", psi)[1]).reshape(1, 3, 3))[0])

    best = min((minimize(parallel, x0, method="Nelder-Mead", options={"xatol": 1e-12, "fatol": 1e-14, "maxiter": 4000})
                for x0 in np.random.default_rng(4).uniform(-1.2, 1.2, size=(6, 3))), key=lambda r: r.fun)
    psi_s = best.x
    assert parallel(psi_s) < 1e-5
    d = np.random.default_rng(5).normal(size=3)
    lam = np.geomspace(0.3, 1e-7, 60)
    m = evaluate_orientations(model, psi_s + lam[:, None] * d / np.linalg.norm(d), links=False)
    assert m.reachable.all() and m.dexterity[-1] < 1e-5 and m.dexterity[-1] < 1e-3 * m.dexterity[0]
    flagged = np.flatnonzero((m.raw_parallel < PARALLEL_TOL) & (m.raw_serial.min(axis=1) >= SERIAL_TOL))
    assert flagged.size
    for k in flagged:
        with pytest.raises(SingularPostureError) as info:
            model.check_posture(m.psi[k])
        assert info.value.kind == "parallel"
        assert m.dexterity[k] < PARALLEL_TOL


# ----------------------------------------------------------------------------- reachability
def test_reachable_orientations_reproduce_their_rotation(model, paper_problem):
    """Reachable: the model's FK from a perturbed guess returns the same R, and the middle axes rebuilt
    from theta lie on both cones (angle(U, W) = alpha1, angle(W, V) = alpha2)."""
    from shoulder_ctrl.kinematics import initial_middle_axes
    mech = paper_problem.mechanism
    rng = np.random.default_rng(6)
    R = tilt_torsion_rotation(rng.uniform(0, 1.0, 40), rng.uniform(0, 2 * np.pi, 40), rng.uniform(-1, 1, 40),
                              [1, 1, 1])
    m = evaluate_orientations(model, R=R)
    assert m.reachable.all()
    theta = model.np.ik(m.psi)
    psi_fk = model.forward_kinematics(theta, m.psi + rng.uniform(-0.05, 0.05, m.psi.shape))
    assert np.allclose(chart(psi_fk)[0], R, atol=1e-9)
    W0 = initial_middle_axes(mech)
    for i, (frame, conn) in enumerate(link_arcs(mech, R, theta)):
        U, W = frame
        V = conn[1]
        a1 = math.acos(np.clip(mech.base_axes[i] @ W0[i], -1, 1))
        a2 = math.acos(np.clip(W0[i] @ mech.platform_axes[i], -1, 1))
        assert np.allclose(np.arccos(np.clip(np.sum(U * W, 0), -1, 1)), a1, atol=1e-9)
        assert np.allclose(np.arccos(np.clip(np.sum(W * V, 0), -1, 1)), a2, atol=1e-9)


@pytest.mark.parametrize("path", sorted(PAPER_PROBLEM.parent.glob("*.toml")), ids=lambda p: p.stem)
def test_reachability_is_the_models_inverse_kinematics(path):
    """Over a wide cone of every shipped problem: the orientations declared reachable are those where the
    model's IK is finite and FK from a perturbed guess returns their R; each declared unreachable has a limb
    whose cones miss each other by -margin (sampled)."""
    from shoulder_ctrl.kinematics import initial_middle_axes
    from shoulder_ctrl.problem import load_problem
    prob = load_problem(path)
    model = prob.model
    mech = prob.mechanism
    rng = np.random.default_rng(13)
    n = 400
    R = tilt_torsion_rotation(rng.uniform(0, 1.6, n), rng.uniform(0, 2 * np.pi, n), rng.uniform(-1.5, 1.5, n),
                              rng.normal(size=3))
    m = evaluate_orientations(model, R=R, links=False)
    theta = model.np.ik(m.psi)
    assert np.array_equal(m.reachable, np.isfinite(theta).all(axis=1))
    ok = np.flatnonzero(m.reachable & (m.raw_serial.min(axis=1) > 0.05) & (m.raw_parallel > 0.05))[:40]
    psi_fk = model.forward_kinematics(theta[ok], m.psi[ok] + rng.uniform(-0.02, 0.02, (len(ok), 3)))
    assert np.allclose(chart(psi_fk)[0], R[ok], atol=1e-9)
    W0 = initial_middle_axes(mech)
    phi = np.linspace(0, 2 * np.pi, 4001)
    for k in np.flatnonzero(~m.reachable)[:20]:
        i = int(np.argmin(m.reach_margin[k]))
        U, V = np.asarray(mech.base_axes[i], float), R[k] @ mech.platform_axes[i]
        a1, a2 = np.arccos(U @ W0[i]), np.arccos(W0[i] @ mech.platform_axes[i])
        e1 = np.cross(U, W0[i])
        e1 /= np.linalg.norm(e1)
        W = np.cos(a1) * U[:, None] + np.sin(a1) * (np.cos(phi) * e1[:, None] + np.sin(phi) * np.cross(U, e1)[:, None])
        miss = np.abs(np.arccos(np.clip(V @ W, -1, 1)) - a2).min()
        assert miss == pytest.approx(-m.reach_margin[k, i], abs=1e-5) and miss > 0


def test_cone_margin_against_sampled_cones():
    """Positive margin: some W on the cone about U (half-angle a1) is at a2 from V; negative: none is, the
    nearest misses a2 by -margin. Non-orthogonal link angles, unreachable cases included."""
    rng = np.random.default_rng(7)
    phi = np.linspace(0, 2 * np.pi, 20001)
    seen = {True: 0, False: 0}
    for _ in range(200):
        U, V = (v / np.linalg.norm(v) for v in rng.normal(size=(2, 3)))
        a1, a2 = rng.uniform(0.2, 2.0, 2)
        e1 = np.cross(U, rng.normal(size=3))
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(U, e1)
        W = (np.cos(a1) * U[:, None] + np.sin(a1) * (np.cos(phi) * e1[:, None] + np.sin(phi) * e2[:, None]))
        miss = np.abs(np.arccos(np.clip(V @ W, -1, 1)) - a2).min()
        margin = float(cone_margin(U[:, None], V[:, None], a1, a2)[0])
        if abs(margin) < 1e-3:
            continue
        seen[margin > 0] += 1
        if margin > 0:
            assert miss < 2 * np.pi / 20000         # the sampling step (the angle changes at most 1 rad per rad)
        else:
            assert miss == pytest.approx(-margin, abs=1e-6)
    assert min(seen.values()) > 20


# ----------------------------------------------------------------------------- the measure
def test_haar_density_of_tilt_and_torsion():
    """|det| of the body angular velocities d/dx (R^T dR) for x = tilt, direction, torsion is sin(tilt):
    dV = sin(t) dt dphi ds, by central differences."""
    rng = np.random.default_rng(8)
    axis = rng.normal(size=3)
    h = 1e-6
    for t, p, s in zip(rng.uniform(0.05, 3.0, 20), rng.uniform(0, 2 * np.pi, 20), rng.uniform(-3, 3, 20)):
        R = tilt_torsion_rotation(t, p, s, axis)[0]
        cols = []
        for k in range(3):
            dx = np.zeros(3)
            dx[k] = h
            dR = (tilt_torsion_rotation(t + dx[0], p + dx[1], s + dx[2], axis)[0]
                  - tilt_torsion_rotation(t - dx[0], p - dx[1], s - dx[2], axis)[0]) / (2 * h)
            Om = R.T @ dR
            cols.append([Om[2, 1], Om[0, 2], Om[1, 0]])
        assert abs(np.linalg.det(np.array(cols))) == pytest.approx(math.sin(t), abs=1e-8)


def test_cone_measure_numerically_and_by_haar_sampling():
    tmax, lo, hi = 0.9, -0.7, 0.4
    g = cone_grid(tmax, (lo, hi), 16)
    closed = cone_measure(tmax, hi - lo)
    assert closed == pytest.approx(2 * np.pi * (1 - np.cos(tmax)) * (hi - lo), rel=1e-15)
    assert g.weights.sum() == pytest.approx(closed, rel=1e-12)
    assert cone_measure(np.pi - 1e-12, 2 * np.pi) == pytest.approx(8 * np.pi ** 2, rel=1e-9)  # all of SO(3)
    # midpoint rule of the density sin(t) on the cell centres: second order in the cell width
    assert (np.sin(g.tilt)[:, None, None] * (tmax / 16) * (2 * np.pi / 32) * (hi - lo) / 16 * np.ones(g.weights.shape)
            ).sum() == pytest.approx(closed, rel=(tmax / 16) ** 2)
    # Haar-uniform rotations: the fraction inside the cone is its measure over 8 pi^2
    rng = np.random.default_rng(9)
    n = 400_000
    axis = [0.3, -0.5, 0.8]
    t, _, s = tilt_torsion_angles(_haar_rotations(n, rng), axis)
    frac = np.mean((t <= tmax) & (s >= lo) & (s <= hi))
    p = closed / (8 * np.pi ** 2)
    assert abs(frac - p) < 4 * math.sqrt(p * (1 - p) / n)


def test_tilt_torsion_round_trip():
    rng = np.random.default_rng(10)
    t, p, s = rng.uniform(0.01, 3.1, 500), rng.uniform(-3.1, 3.1, 500), rng.uniform(-3.1, 3.1, 500)
    axis = rng.normal(size=3)
    R = tilt_torsion_rotation(t, p, s, axis)
    t2, p2, s2 = tilt_torsion_angles(R, axis)
    assert np.allclose(t2, t, atol=1e-10) and np.allclose(np.angle(np.exp(1j * (p2 - p))), 0, atol=1e-8)
    assert np.allclose(np.angle(np.exp(1j * (s2 - s))), 0, atol=1e-8)
    k = axis / np.linalg.norm(axis)
    assert np.allclose(np.arccos(np.clip(R @ k @ k, -1, 1)), t, atol=1e-7)     # R k leans by the tilt
    assert np.allclose(chart(zyx_angles(R))[0], R, atol=1e-13)                  # zyx_angles inverts rotation_zyx


def test_gci_of_a_tiny_cone_is_the_home_dexterity(paper_problem, model):
    for torsion in ((0.0, 0.0), (-1e-4, 1e-4)):
        st = workspace_settings(paper_problem, max_tilt=1e-4, torsion=list(torsion), resolution=4)
        r = workspace(paper_problem, st)
        gci = r.summary()["cone"]["gci"]
        assert gci == pytest.approx(r.home["dexterity"], abs=1e-3) and r.home["dexterity"] == pytest.approx(1.0)
    big = workspace(paper_problem, workspace_settings(paper_problem, max_tilt=1.0, resolution=6)).summary()
    assert big["cone"]["gci"] < 0.9                       # a larger cone averages in poorer postures
    assert big["cone"]["measure"] == pytest.approx(big["cone"]["measure_closed_form"], rel=1e-12)
    json.dumps(big)                                      # JSON-able


# ----------------------------------------------------------------------------- link clearance
def _arc_points(a, b, n):
    ang = np.arccos(np.clip(a @ b, -1, 1))
    t = np.linspace(0, 1, n)[:, None]
    return (np.sin((1 - t) * ang) * a + np.sin(t * ang) * b) / np.sin(ang), ang / (n - 1)


def _brute(a0, a1, b0, b1, n=700):
    P, da = _arc_points(a0, a1, n)
    Q, db = _arc_points(b0, b1, n)
    i, j = np.unravel_index(np.argmax(P @ Q.T), (n, n))              # the nearest pair, its angle by atan2
    return float(np.arctan2(np.linalg.norm(np.cross(P[i], Q[j])), P[i] @ Q[j])), 0.5 * (da + db)


def test_arc_distance_against_brute_force():
    rng = np.random.default_rng(11)
    cases = []
    for _ in range(150):
        v = rng.normal(size=(4, 3))
        cases.append(v / np.linalg.norm(v, axis=1, keepdims=True))
    # on one great circle (overlapping and apart), and one arc's end on the other
    e = np.eye(3)
    c = lambda a: np.cos(a) * e[0] + np.sin(a) * e[1]
    cases += [np.array([c(0), c(1.0), c(0.5), c(2.0)]), np.array([c(0), c(1.0), c(1.5), c(2.5)]),
              np.array([e[0], e[1], e[1], e[2]])]
    for a0, a1, b0, b1 in cases:
        exact = float(arc_distance(a0[:, None], a1[:, None], b0[:, None], b1[:, None])[0])
        brute, res = _brute(a0, a1, b0, b1)
        assert exact <= brute + 1e-12 and brute - exact <= res + 1e-12, (exact, brute, res)
    p = rng.normal(size=3)
    p /= np.linalg.norm(p)
    P, _ = _arc_points(e[0], e[1], 20001)
    assert float(point_arc_distance(p[:, None], e[0][:, None], e[1][:, None])[0]) == pytest.approx(
        np.arccos(np.clip(P @ p, -1, 1)).min(), abs=1e-7)


def test_link_angle_of_the_mechanism_against_brute_force(paper_problem, model):
    mech = paper_problem.mechanism
    rng = np.random.default_rng(12)
    R = tilt_torsion_rotation(rng.uniform(0, 1.2, 8), rng.uniform(0, 6.3, 8), rng.uniform(-1, 1, 8), [1, 1, 1])
    psi = zyx_angles(R)
    theta = model.np.ik(psi)
    exact = link_angle(mech, R, theta)
    arcs = link_arcs(mech, R, theta)
    for n in range(len(R)):
        best, res = np.inf, 0.0
        for i in range(3):
            for j in range(i + 1, 3):
                for a in arcs[i]:
                    for b in arcs[j]:
                        d, r = _brute(a[0][:, n], a[1][:, n], b[0][:, n], b[1][:, n], 400)
                        best, res = min(best, d), max(res, r)
        assert exact[n] <= best + 1e-12 and best - exact[n] <= res + 1e-12
    # at home the paper's limb 1 ends on limb 3's base axis (V_1 = Z = U_3): the links meet
    assert link_angle(mech, np.eye(3)[None], np.zeros((1, 3)))[0] == 0.0


# ----------------------------------------------------------------------------- settings and command line
def _with_table(tmp_path, text):
    p = tmp_path / "p.toml"
    p.write_text(PAPER_PROBLEM.read_text() + "\n[workspace]\n" + text + "\n")
    return p


@pytest.mark.parametrize("line, match", [
    ("max_tilt = 4.0", r"workspace.max_tilt = 4: must lie in \(0, 3.14159\) rad"),
    ("torsion = [1.0, 0.0]", r"workspace.torsion = \[1, 0\]: the minimum must not exceed the maximum"),
    ("resolution = 1", r"workspace.resolution = 1: must be an integer in \[2, 100\]"),
    ("min_link_angle = -0.1", r"workspace.min_link_angle = -0.1: must lie in \[0, 3.14159\) rad"),
    ("torsion_axis = [0, 0, 0]", r"workspace.torsion_axis = \[0, 0, 0\]: must not be the zero vector"),
    ("max_tilts = 0.5", r"workspace.max_tilts: unknown key \(did you mean 'max_tilt'\? known here: "),
])
def test_bad_workspace_table_is_one_line(tmp_path, line, match):
    from shoulder_ctrl.problem import load_problem
    with pytest.raises(ProblemFileError, match=match) as info:
        load_problem(_with_table(tmp_path, line))
    assert "\n" not in str(info.value)


def test_workspace_table_is_read(tmp_path):
    from shoulder_ctrl.problem import load_problem
    prob = load_problem(_with_table(tmp_path, "max_tilt = 0.4\ntorsion = [-0.2, 0.3]\nmin_link_angle = 0.05\n"
                                               "torsion_axis = [0, 0, 2]"))
    st = workspace_settings(prob)
    assert st.max_tilt == 0.4 and st.torsion == (-0.2, 0.3) and st.min_link_angle == 0.05
    assert np.allclose(st.torsion_axis, [0, 0, 1]) and st.torsions == pytest.approx((-0.2, 0.05, 0.3), abs=1e-15)
    assert workspace_settings(prob, max_tilt=0.7).max_tilt == 0.7
    with pytest.raises(InputError, match=r"^max_tilt = -1 rad: must lie in"):
        workspace_settings(prob, max_tilt=-1.0)


runner = CliRunner()


@pytest.mark.parametrize("args, match", [
    (["--max-tilt", "-1"], "--max-tilt = -1 rad: must lie in (0, 3.14159) rad"),
    (["--max-tilt", "nan"], "--max-tilt = nan: must be a finite number"),
    (["--resolution", "1000"], "--resolution = 1000: must be an integer in [2, 100]"),
    (["--torsion", "1", "0"], "--torsion = [1, 0] rad: the minimum must not exceed the maximum"),
    (["--torsions", "0,x"], "--torsions = '0,x': must be numbers separated by commas (rad)"),
    (["--torsions", "0,9"], "--torsions = [0, 9]: entry 1 must lie in [-3.14159, 3.14159] rad"),
    (["--min-link-angle", "-2"], "--min-link-angle = -2 rad: must lie in [0, 3.14159) rad"),
])
def test_cli_bad_options_are_one_line_exit_2(tmp_path, args, match):
    out = tmp_path / "o"
    res = runner.invoke(app_(), ["workspace", str(PAPER_PROBLEM), "--out", str(out), *args])
    assert res.exit_code == 2, res.output
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0] == f"error: {match}", res.stderr
    assert not out.exists()


def app_():
    from shoulder_ctrl.cli import app
    return app


def test_cli_writes_json_and_figures(tmp_path):
    out = tmp_path / "ws"
    res = runner.invoke(app_(), ["workspace", str(PAPER_PROBLEM), "--out", str(out), "--resolution", "6",
                                 "--max-tilt", "0.6", "--torsions", "0", "--json", str(tmp_path / "s.json")])
    assert res.exit_code == 0, res.output
    s = json.loads((out / "workspace.json").read_text())
    assert s == json.loads((tmp_path / "s.json").read_text())
    assert s["settings"]["max_tilt"] == 0.6 and s["settings"]["torsions"] == [0.0] and s["success"] is True
    assert s["home"]["dexterity"] == pytest.approx(1.0, abs=1e-15)
    assert [c["kind"] for c in s["curves"]] == ["path", "motion"]
    for name in ("workspace_maps.png", "workspace_curves.png", "workspace_maps.csv", "workspace_path.csv",
                 "workspace_motion.csv"):
        assert (out / name).is_file(), name
    res = runner.invoke(app_(), ["workspace", str(PAPER_PROBLEM), "--out", str(out), "--resolution", "4",
                                 "--min-link-angle", "0.1"])
    assert res.exit_code == 1 and "links of two limbs come within" in res.output
