"""The exported C estimator under bad readings, in C through ctypes: plausibility (finite, in the
joint range, within the speed the drive allows), rejected readings kept out of the estimator,
rate differences over the ticks really elapsed, the safe torque, the latched fault; and the
exported code building clean under -Werror, its README example compiling as written."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from shoulder_ctrl.export import ExportedLibrary, build_shared_library, export_controller
from shoulder_ctrl.export.exporter import JUMP_COUNTS, SPEED_MARGIN, fault_clear_ticks
from shoulder_ctrl.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]
needs_cc = pytest.mark.skipif(shutil.which("cc") is None or shutil.which("gcc") is None,
                              reason="no C compiler ('cc'/'gcc' not on PATH): the exported C cannot be built")

BAD_INPUT, FK_FAILED, SATURATED, IMPLAUSIBLE, LATCHED = 1, 2, 32, 64, 128
FAULT_MASK = 1 | 2 | 4 | 8 | 64
W = np.array([0.5, -0.3, 0.4])          # joint rates of the test motion, rad/s (max_speed 6)


@pytest.fixture(scope="module")
def enc(tmp_path_factory):
    """The PD + feedforward controller of the 4096-count encoder scenario (200 Hz velocity filter)."""
    sc = load_scenario(ROOT / "sims" / "paper_encoders_4096.toml")
    result = export_controller(sc, tmp_path_factory.mktemp("faults") / "enc")
    so = build_shared_library(result)
    return sc, result, so


def _motion(sc, result, n):
    """Readings of a motion at constant joint rates W from the scenario's initial posture: (n, 3) rad."""
    psi0 = result.initial_state["psi"]
    theta0 = sc.problem.model.np.ik(psi0)
    return psi0, theta0, theta0 + W[None, :] * (result.dt * np.arange(n))[:, None]


def _alpha(sc, dt):
    fc = sc.settings.sensors.velocity_cutoff
    return 1.0 - np.exp(-2 * np.pi * fc * dt)


def _run(lib, readings, dt, bad=None):
    """Step through ``readings`` (with ``bad``: {tick: reading} replacing some): statuses, torques, states."""
    out = []
    for k, th in enumerate(readings):
        th = (bad or {}).get(k, th)
        st, tau = lib.step(k * dt, th)
        out.append((st, tau, lib.state()))
    return out


@needs_cc
@pytest.mark.parametrize("name, glitch", [
    ("nan", lambda th: np.array([np.nan, th[1], th[2]])),
    ("jump 1.5 rad", lambda th: th + np.array([1.5, 0.0, 0.0])),
    ("1e6 rad", lambda th: np.array([th[0], 1e6, th[2]])),
    ("glitch 0.3 rad", lambda th: th + np.array([0.0, 0.3, 0.0])),
])
def test_one_bad_reading_is_rejected_and_the_next_velocity_is_right(enc, name, glitch):
    sc, result, so = enc
    dt, n, kbad = result.dt, 80, 20
    psi0, theta0, readings = _motion(sc, result, n)
    faulty, clean = ExportedLibrary(result, so), ExportedLibrary(result, so)
    for lib in (faulty, clean):          # primed in steady motion: previous reading one tick back, rates W
        lib.reset(psi0, theta0 - W * dt, W)
    got = _run(faulty, readings, dt, {kbad: glitch(readings[kbad])})
    ref = _run(clean, readings, dt)
    tau_max = result.tau_max
    st, tau, s = got[kbad]
    expected_bit = BAD_INPUT if name == "nan" else IMPLAUSIBLE
    assert st & FAULT_MASK == expected_bit and st & LATCHED, st
    assert np.array_equal(tau, np.zeros(3))                              # the safe torque: zero
    before = got[kbad - 1][2]
    # the rejected reading never entered the estimator's state
    for key in ("theta_prev", "dtheta_f", "psi_good", "dpsi_good"):
        assert np.array_equal(s[key], before[key]), key
    assert s["since_good"] == 1 and s["rejected"] == 1
    # the estimate is the last good one propagated one tick at its rates
    want = before["psi_good"] + dt * before["dpsi_good"]
    # the same sum in C and numpy: equal to a few ulp of the posture's scale (rad)
    np.testing.assert_allclose(s["psi_est"], want, rtol=0, atol=8 * np.finfo(float).eps * max(1.0, np.abs(want).max()))
    # the next good reading: the difference spans two ticks and is divided by two (no spike)
    st, tau, s = got[kbad + 1]
    assert st & FAULT_MASK == 0 and not st & SATURATED and st & LATCHED, st
    np.testing.assert_allclose(s["dtheta_f"], W, rtol=1e-9)
    assert s["since_good"] == 0
    assert np.all(np.abs(tau) < tau_max)
    # from then on the faulty run is the clean one (FK from another warm start: Newton's rounding)
    for k in range(kbad + 1, n):
        np.testing.assert_allclose(got[k][1], ref[k][1], rtol=0, atol=1e-9 * np.abs(ref[k][1]).max())
        np.testing.assert_allclose(got[k][2]["dtheta_f"], ref[k][2]["dtheta_f"], rtol=1e-9)
    # latched for FAULT_CLEAR_TICKS good ticks in a row, then clear
    N = fault_clear_ticks(dt)
    assert N == 50 and [bool(g[0] & LATCHED) for g in got[kbad + 1:kbad + N + 2]] == [True] * (N - 1) + [False] * 2
    assert got[kbad + 1][2]["latched"] == expected_bit and got[kbad + N][2]["latched"] == 0
    assert all(g[0] == r[0] for g, r in zip(got[kbad + N:], ref[kbad + N:]))


@needs_cc
def test_rates_divide_by_the_elapsed_ticks_through_the_filter(enc):
    """Several rejected readings in a row, from a state away from steady: dtheta_f after each accepted
    reading against the filter computed here: df += a_n (wrap(theta - theta_last_good) / (n dt) - df),
    a_n = 1 - (1 - alpha)^n, n the ticks since the last accepted reading."""
    sc, result, so = enc
    dt, n = result.dt, 40
    psi0, theta0, readings = _motion(sc, result, n)
    lib = ExportedLibrary(result, so)
    lib.reset(psi0, theta0 - W * dt, np.zeros(3))                       # rates start at zero
    bad = {5: readings[5] + [0.0, 0.0, 0.3], 6: [np.inf, 0.0, 0.0], 7: readings[7] - [1.5, 0, 0],
           12: [0.0, 1e6, 0.0], 30: [np.nan] * 3, 31: readings[31] + [0.3, 0.3, 0.3]}
    got = _run(lib, readings, dt, bad)
    alpha = _alpha(sc, dt)
    df, last, since = np.zeros(3), theta0 - W * dt, 0
    for k, (st, tau, s) in enumerate(got):
        if k in bad:
            since += 1
            assert st & FAULT_MASK and np.array_equal(tau, np.zeros(3)) and s["since_good"] == since
            continue
        m = since + 1
        a = 1.0 - (1.0 - alpha) ** m
        step = np.angle(np.exp(1j * (readings[k] - last)))
        df = df + a * (step / (m * dt) - df)
        last, since = readings[k], 0
        assert st & FAULT_MASK == 0, (k, st)
        np.testing.assert_allclose(s["dtheta_f"], df, rtol=1e-12, atol=1e-12 * np.abs(W).max())
        # dpsi from the rates: K(psi)^-1 dtheta_f with the model's velocity map
        K = sc.problem.model.np.velocity_map(s["psi_est"])
        # a 3x3 solve and its product back: conditioned by K, 1e-9 of the rates' scale
        np.testing.assert_allclose(K @ s["dpsi_est"], df, rtol=1e-9, atol=1e-9 * max(np.abs(df).max(), 1e-3))
    assert got[-1][2]["rejected"] == len(bad)


@needs_cc
def test_plausibility_bounds_and_a_real_move_accepted_once_the_speed_allows_it(enc):
    """The jump bound is SPEED_MARGIN x max_speed x elapsed + JUMP_COUNTS counts; a step just inside
    passes, just outside is rejected; a genuine step stays rejected until enough ticks elapsed, then
    is accepted (no lock-out); shc_reset clears a latched fault."""
    sc, result, so = enc
    dt = result.dt
    act = sc.problem.model.mechanism.actuators
    bound = SPEED_MARGIN * float(act.max_speed[0]) * dt + JUMP_COUNTS * float(
        act.encoder_resolution(sc.settings.sensors.counts_per_rev)[0])
    psi0, theta0, _ = _motion(sc, result, 1)
    lib = ExportedLibrary(result, so)
    for step, ok in ((0.999 * bound, True), (1.001 * bound, False)):
        lib.reset(psi0, theta0, np.zeros(3))
        st, _ = lib.step(0.0, theta0 + [step, 0.0, 0.0])
        assert bool(st & IMPLAUSIBLE) != ok, (step, st)
    # a real step of 0.1 rad: rejected while 0.1 > bound(n), accepted at the first n where it fits
    lib.reset(psi0, theta0, np.zeros(3))
    target = theta0 + [0.1, 0.0, 0.0]
    per_tick = SPEED_MARGIN * float(act.max_speed[0]) * dt
    n_needed = int(np.ceil((0.1 - (bound - per_tick)) / per_tick - 1e-12))
    sts = [lib.step(k * dt, target)[0] for k in range(n_needed + 1)]
    assert all(s & IMPLAUSIBLE for s in sts[:n_needed - 1]) and not sts[n_needed - 1] & FAULT_MASK
    assert lib.state()["latched"] == IMPLAUSIBLE
    lib.reset(psi0, None, None)
    assert lib.state()["latched"] == 0 and lib.step(0.0, theta0)[0] == 0


@needs_cc
def test_fault_hold_keeps_the_last_torque_and_latches(tmp_path):
    sc = load_scenario(ROOT / "sims" / "paper_encoders_4096.toml")
    result = export_controller(sc, tmp_path, fault="hold")
    lib = ExportedLibrary(result, build_shared_library(result))
    psi0, theta0, readings = _motion(sc, result, 6)
    lib.reset(psi0, theta0 - W * result.dt, W)
    for k in range(3):
        st, last = lib.step(k * result.dt, readings[k])
        assert st & FAULT_MASK == 0
    st, tau = lib.step(3 * result.dt, readings[3] + [0.0, 0.0, 0.3])
    assert st & IMPLAUSIBLE and np.array_equal(tau, last) and np.any(tau != 0)
    st, tau = lib.step(4 * result.dt, readings[4])
    assert st & FAULT_MASK == 0 and st & LATCHED and lib.state()["latched"] == IMPLAUSIBLE


def _readme_example(folder: Path) -> str:
    text = (folder / "README.md").read_text()
    return re.search(r"```c\n(.*?)```", text, re.S).group(1)


@needs_cc
@pytest.mark.skipif(shutil.which("make") is None, reason="no make on PATH")
@pytest.mark.parametrize("scenario", ["paper_encoders_4096", "paper_qp_computed_torque"])
def test_export_builds_clean_with_werror_and_the_readme_example_compiles(scenario, tmp_path):
    result = export_controller(ROOT / "sims" / f"{scenario}.toml", tmp_path)
    header = (tmp_path / "shc.h").read_text() + (tmp_path / "README.md").read_text()
    assert "np.float64" not in header and "np." not in header
    proc = subprocess.run(["make", "strict", "CC=gcc"], cwd=tmp_path, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    assert "warning" not in proc.stderr, proc.stderr[-2000:]
    assert (tmp_path / "libshc.so").is_file() and (tmp_path / "libshc.a").is_file()
    # our own sources: clean with every warning on, no per-file silencing
    flags = ["-std=c99", "-Wall", "-Wextra", "-pedantic", "-Werror", "-O2", *[f"-I{d}" for d in result.include_dirs]]
    proc = subprocess.run(["gcc", *flags, "-c", "shc.c", "-o", "own.o"], cwd=tmp_path, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr[-2000:]
    # the README's example and docs/export.md's, as written
    docs = (ROOT / "docs" / "export.md").read_text()
    docs_example = re.search(r"## Calling it from a 1 kHz loop\n\n```c\n(.*?)```", docs, re.S).group(1)
    for name, code in (("readme.c", _readme_example(tmp_path)), ("docs.c", docs_example)):
        (tmp_path / name).write_text(code)
        proc = subprocess.run(["gcc", *flags, "-c", name, "-o", name + ".o"], cwd=tmp_path, capture_output=True,
                              text=True)
        assert proc.returncode == 0, name + ": " + proc.stderr[-2000:]
