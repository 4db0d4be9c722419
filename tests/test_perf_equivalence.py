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
from shoulder_ctrl.simulation.tick import TickShape, compiled_chunk

from conftest import HANG_S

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


def test_single_sample_odd_inputs_take_the_general_path(model):
    """Lists, ints, float32, strided views, scalars, (1, 3) rows: the path they took before."""
    p, v, a = np.array([0.1, -0.2, 0.3]), np.array([1.0, 0.5, -2.0]), np.array([3.0, -4.0, 5.0])
    ad = model.np
    ref = ad.inverse_dynamics(p, v, a)
    assert np.array_equal(ad.inverse_dynamics(p, v, a), ref)           # the fast path, bit for bit
    wide = np.zeros(6)
    wide[::2] = v
    cases = [(list(p), v, a), (p.astype(np.float32).astype(float), v, a), (wide[::2], p, a),
             (np.array([1, 0, 2]), v, a), (p.astype(">f8"), v, a), (p[None, :], v, a)]
    for args in cases:
        got = ad.inverse_dynamics(*args)
        want = ad.call("inverse_dynamics", *[np.asarray(x, float) for x in args])
        assert np.array_equal(got, want)
    assert np.array_equal(ad.inverse_dynamics(list(p), list(v), list(a)), ref)
    assert np.array_equal(ad.kinetic_energy(0.1, v), ad.kinetic_energy(np.full(3, 0.1), v))  # broadcast
    with pytest.raises(ValueError):
        ad.inverse_dynamics(np.array(["a", "b", "c"]), v, a)          # not castable to float
    assert np.array_equal(ad.inverse_dynamics(p, v, a), ref)           # the buffers still right


def test_fast_call_copies_like_numpy(model):
    from shoulder_ctrl.batch import FastCall

    fun = model.np._fun("inverse_dynamics")
    fast = FastCall(fun)
    p, v, a = np.array([0.1, -0.2, 0.3]), np.array([1.0, 0.5, -2.0]), np.array([3.0, -4.0, 5.0])
    ref = fast(p, v, a)[0].copy()
    assert np.array_equal(fast([0.1, -0.2, 0.3], v.astype(np.float32), a)[0], ref)   # numpy casts
    assert np.array_equal(fast(p, v, a)[0], ref)
    _close(ref, np.asarray(fun.call([ca.DM(x) for x in (p, v, a)])[0]).reshape(-1))


@pytest.mark.parametrize("n", [512 * 16, 512 * 16 + 1, 512 * 33 + 7, 100_000])
def test_block_map_groups_equal_single_blocks(model, n):
    rng = np.random.default_rng(n)
    args = [np.ascontiguousarray(rng.uniform(-0.5, 0.5, (n, 3))) for _ in range(3)]
    blk = model.np._block("inverse_dynamics")
    (got,) = blk(*args)
    assert blk._group is not None
    want = np.concatenate([blk.__class__(blk.fun, blk.block)(*[x[s:s + 512] for x in args])[0]
                           for s in range(0, n, 512)])       # block by block (the group map unused)
    assert np.array_equal(got, want)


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
    fun = compiled_chunk(model, model, ct, TickShape.of(settings, model.mechanism.actuators.max_torque), 500)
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


class _ConstantGainPD:
    """A PD law whose law_p ignores p and runs the law with its gains as constants (the build
    before the gains became inputs): the reference of the parametric chunk."""

    @staticmethod
    def make(model, kp, kd):
        from shoulder_ctrl.controllers import PDFeedforward

        class ConstantPD(PDFeedforward):
            @property
            def law_p(self):
                if self._law_p is None:
                    s = [ca.SX.sym(k, 3) for k in ("psi", "dpsi", "theta", "dtheta", "psi_ref", "dpsi_ref", "ddpsi_ref")]
                    p = ca.SX.sym("p", 6)
                    self._law_p = ca.Function("law_p_const", s + [p], [self.law(*s)])
                return self._law_p
        return ConstantPD(model, kp, kd)


def test_law_p_with_params_is_the_law_bit_for_bit(model):
    from shoulder_ctrl.codegen import compiled
    from shoulder_ctrl.controllers import ComputedTorque, PDFeedforward, ZeroTorque
    rng = np.random.default_rng(7)
    args = [rng.uniform(-0.6, 0.6, (3, 64)) for _ in range(7)]
    for ctrl in (PDFeedforward(model, [3.0, 1.0, 0.5], [0.1, 0.2, 1.0]), PDFeedforward(model, 0.0, 1.0),
                 ComputedTorque(model, 900.0, 60.0), ComputedTorque(model, [1.0, 0.0, 2.5], [60.0, 1.0, 0.0]),
                 ZeroTorque(model)):
        p = np.tile(ctrl.params[:, None], (1, 64))
        for law, law_p in ((ctrl.law, ctrl.law_p), (compiled(ctrl.law), compiled(ctrl.law_p))):
            want = np.asarray(law.map(64)(*args))
            got = np.asarray(law_p.map(64)(*args, p))
            np.testing.assert_array_equal(got, want)


def test_quantiser_with_the_resolution_as_input_is_exact():
    """``_quantised``: res * floor(raw / res + 0.5) where res > 0, raw itself where res = 0, bit for bit
    (signed zeros, infinities), compiled and in CasADi's virtual machine."""
    from shoulder_ctrl.codegen import compiled
    from shoulder_ctrl.simulation.sensors import _quantised
    raw_s, res_s = ca.MX.sym("raw", 3), ca.MX.sym("res", 3)
    fun = ca.Function("quantise_probe", [raw_s, res_s], [_quantised(raw_s, res_s)])
    raws = np.array([0.0, -0.0, 1e-300, -1e-300, 0.3, -0.3, 2.5e-4, -7.77e-4, 3.0, -3.1, np.inf, -np.inf])
    for res in (0.0, 1.5e-4, 2 * np.pi / (4096 * 100.0), 0.25):
        want = res * np.floor(raws / res + 0.5) if res > 0 else raws
        for f in (fun, compiled(fun)):
            got = np.concatenate([np.asarray(f(raws[i:i + 3], np.full(3, res))).ravel()
                                  for i in range(0, len(raws), 3)])
            np.testing.assert_array_equal(got, want)
            np.testing.assert_array_equal(np.signbit(got), np.signbit(want))


def test_encoder_chunk_is_shared_by_gains_and_encoders_and_equals_the_constant_build(model, paper_problem):
    """One compiled encoder chunk serves two PD controllers of different gains and two encoders
    (quantised or not, filtered or not): the same cache entry, and every run equals, bit for bit, the
    same run through a chunk built with the gains as constants."""
    from shoulder_ctrl.controllers import PDFeedforward, default_gains
    from shoulder_ctrl.simulation import SensorSettings
    kp, kd = default_gains(model, "pd_feedforward")
    gains = ((kp, kd), (0.5 * kp, 1.7 * kd))
    encoders = (SensorSettings("encoders", counts_per_rev=4096, noise_std=2e-5, delay_ticks=1, velocity_cutoff=150.0,
                               seed=5),
                SensorSettings("encoders", counts_per_rev=0, delay_ticks=1))
    tau_max = model.mechanism.actuators.max_torque
    chunks = set()
    for sensors in encoders:
        s = SimulationSettings(duration=0.6, sensors=sensors, initial_offset=(0.05, -0.02, 0.03), method="compiled")
        for g in gains:
            pd, ref = PDFeedforward(model, *g), _ConstantGainPD.make(model, *g)
            a = simulate(model, pd, paper_problem.motion, s)
            b = simulate(model, ref, paper_problem.motion, s)
            assert a.success and b.success and a.method == "compiled"
            for name in ("psi", "dpsi", "psi_est", "dpsi_est", "tau_cmd", "tau"):
                np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
            chunks.add(id(compiled_chunk(model, model, pd, TickShape.of(s, tau_max), 500)))
    assert len(chunks) == 1


def test_laws_prepared_together_share_one_library_and_equal_their_own_chunks(paper_problem):
    """``prepare`` compiles the encoder chunks of PD and computed torque on one plant as one library (a
    switch over the laws); each run through it equals, bit for bit, the run through its own chunk."""
    from shoulder_ctrl.controllers import PDFeedforward, default_gains
    from shoulder_ctrl.simulation import SensorSettings
    from shoulder_ctrl.simulation.loop import prepare
    from shoulder_ctrl.simulation.cache import SwitchCase
    s = SimulationSettings(duration=0.6, initial_offset=(0.05, -0.02, 0.03),
                           sensors=SensorSettings("encoders", counts_per_rev=4096, delay_ticks=1, velocity_cutoff=150.0))
    results = []
    for together in (True, False):
        m = build_model(paper_problem.mechanism).compile()      # a fresh model: nothing cached for it yet
        pd, ct = PDFeedforward(m, *default_gains(m, "pd_feedforward")), ComputedTorque(m, 900.0, 60.0)
        if together:
            prepare(m, [(pd, s, None), (ct, s, None)])
        tau_max = m.mechanism.actuators.max_torque
        entries = [compiled_chunk(m, m, c, TickShape.of(s, tau_max), 500) for c in (pd, ct)]
        if together:
            assert all(isinstance(e, SwitchCase) for e in entries) and entries[0].fun is entries[1].fun
            assert [e.case for e in entries] == [0, 1]
        results.append([simulate(m, c, paper_problem.motion, s) for c in (pd, ct)])
        if not together:
            assert not any(isinstance(e, SwitchCase) for e in entries)
    for a, b in zip(*results):
        assert a.success and b.success
        for name in ("psi", "dpsi", "psi_est", "dpsi_est", "tau_cmd", "tau"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


def test_cache_index_finds_the_library_code_generation_would(tmp_path, monkeypatch):
    """The serialization index names the same library as hashing the generated code; a garbled
    index is ignored (the code is generated and hashed, as without an index)."""
    from shoulder_ctrl import codegen

    monkeypatch.setenv("SHOULDER_CTRL_CACHE", str(tmp_path))
    x = ca.SX.sym("x", 3)
    fun = ca.Function("index_probe", [x], [ca.sin(x) * 2.0])
    _, lib, _ = codegen._entry(fun)                  # no index yet: from the generated code
    first = codegen.compiled(fun)
    (index,) = tmp_path.glob("index_probe_*.key")
    assert index.read_text() == lib.name[len("index_probe_"):-3]
    assert codegen._entry(fun)[1] == lib               # from the index
    index.write_text("not a key")
    assert codegen._entry(fun)[1] == lib               # garbled: from the generated code again
    np.testing.assert_array_equal(np.asarray(first(np.ones(3))), np.asarray(fun(np.ones(3))))


def test_toppra_without_pyplot_at_import_still_plots():
    # toppra imported with matplotlib.pyplot deferred: the planner works, pyplot is not loaded by it,
    # and a later `import matplotlib.pyplot` (the report's figures) is the real module
    import subprocess
    import sys
    code = ("import sys\n"
            "from shoulder_ctrl.timing.reachability import _toppra\n"
            "t = _toppra()\n"
            "from toppra.algorithm import TOPPRA\n"
            "assert 'matplotlib.pyplot' not in sys.modules, 'pyplot loaded'\n"
            "import matplotlib\nmatplotlib.use('Agg')\n"
            "import matplotlib.pyplot as plt\n"
            "assert hasattr(plt, 'subplots') and plt.__file__.endswith('pyplot.py')\n"
            "fig, ax = plt.subplots(); ax.plot([0, 1]); fig.canvas.draw()\n"
            "print('ok')\n")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=HANG_S)
    assert res.returncode == 0 and res.stdout.strip() == "ok", res.stderr[-2000:]


def test_control_without_scipy_stats_at_import_still_works():
    # python-control imported with scipy.stats deferred: its functions work, scipy.stats is not
    # loaded by the import, and SciPy's peak finder (which keeps a deferred scipy.stats function)
    # gives the real module's answer when called
    import subprocess
    import sys
    code = ("import sys\n"
            "import numpy as np\n"
            "from shoulder_ctrl.imports import python_control\n"
            "control = python_control()\n"
            "assert 'scipy.stats' not in sys.modules, 'scipy.stats loaded'\n"
            "P = control.c2d(control.tf([1.0], [1e-3, 0.1, 0.0]), 1e-3, method='zoh')\n"
            "gm, pm, wg, wp = control.margin(10.0 * P)\n"
            "assert np.isfinite(pm)\n"
            "import scipy.signal as sg\n"
            "x = np.sin(np.linspace(0, 20, 200))\n"
            "peaks = sg.find_peaks_cwt(x, [5])\n"
            "import scipy.stats\n"
            "assert scipy.stats.scoreatpercentile([1, 2, 3, 4], 50) == 2.5\n"
            "print(list(peaks))\n")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=HANG_S)
    assert res.returncode == 0, res.stderr[-2000:]
    plain = subprocess.run([sys.executable, "-c", "import numpy as np, scipy.signal as sg\n"
                            "print(list(sg.find_peaks_cwt(np.sin(np.linspace(0, 20, 200)), [5])))"],
                           capture_output=True, text=True, timeout=HANG_S)
    assert res.stdout.strip().splitlines()[-1] == plain.stdout.strip()


def test_a_dependency_needing_more_of_a_stand_in_is_imported_plainly(tmp_path):
    import subprocess
    import sys
    (tmp_path / "needs_stats_now.py").write_text("import scipy.stats as st\nPDF0 = st.norm.pdf(0.0)\n")
    code = ("import sys\n"
            f"sys.path.insert(0, {str(tmp_path)!r})\n"
            "from shoulder_ctrl.imports import LazyFunctions, import_deferring\n"
            "assert 'scipy.stats' not in sys.modules\n"
            "mod = import_deferring('needs_stats_now', {'scipy.stats': LazyFunctions})\n"
            "assert abs(mod.PDF0 - 0.3989422804014327) < 1e-15, mod.PDF0\n"
            "assert not isinstance(sys.modules['scipy.stats'], LazyFunctions)\n"
            "print('ok')\n")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=HANG_S)
    assert res.returncode == 0 and res.stdout.strip() == "ok", res.stderr[-2000:]


def test_import_deferring_waits_for_a_module_another_thread_is_importing(tmp_path, monkeypatch):
    # a module still being executed by another thread is in sys.modules half-initialised: a deferring
    # import of it must wait for it (the preload thread of the main job imports beside the sizing)
    import importlib
    import sys
    import threading

    import shoulder_ctrl.imports as imp
    started, go = threading.Event(), threading.Event()
    (tmp_path / "half_done_probe.py").write_text(
        "import builtins\nev = builtins._shoulder_ctrl_probe_events\nev[0].set()\nev[1].wait(30)\nVALUE = 42\n")
    monkeypatch.setattr("builtins._shoulder_ctrl_probe_events", (started, go), raising=False)
    monkeypatch.syspath_prepend(str(tmp_path))
    real = importlib.import_module

    class Importlib:                    # the module lock is taken inside import_module: let the importer go on
        @staticmethod
        def import_module(name, *a):
            go.set()
            return real(name, *a)

    monkeypatch.setattr(imp, "importlib", Importlib)
    other = threading.Thread(target=real, args=("half_done_probe",), daemon=True)
    other.start()
    try:
        assert started.wait(30)
        assert "half_done_probe" in sys.modules
        mod = imp.import_deferring("half_done_probe", {})
        assert mod.VALUE == 42
    finally:
        go.set()
        other.join(30)
        sys.modules.pop("half_done_probe", None)


def test_preload_beside_the_sizing_leaves_no_thread_and_the_real_modules():
    # preload.start (the main job's select-motors) imports python-control and the job's modules in a
    # thread; preload.finish (the closed loop's, before the fork) joins it: no thread of it left, the
    # switch interval back, the modules loaded once and real (no stand-in left in sys.modules)
    import subprocess
    import sys
    code = ("import sys, threading\n"
            "before = sys.getswitchinterval()\n"
            "from shoulder_ctrl import preload\n"
            "from shoulder_ctrl.imports import LazyFunctions, OnUse\n"
            "preload.start()\n"
            "t = preload._THREAD\n"
            "assert t is not None and t.name == 'shoulder_ctrl-preload'\n"
            "assert 'toppra' in sys.modules\n"
            "preload.start()\n"
            "assert preload._THREAD is t\n"
            "preload.finish()\n"
            "assert preload._THREAD is None and not t.is_alive()\n"
            "assert not [x for x in threading.enumerate() if x.name == 'shoulder_ctrl-preload']\n"
            "assert sys.getswitchinterval() == before, sys.getswitchinterval()\n"
            "import control, shoulder_ctrl.tuning\n"
            "assert not [m for m, v in sys.modules.items() if isinstance(v, (LazyFunctions, OnUse))]\n"
            "assert control.poles(control.tf([1.0], [1.0, 3.0, 2.0])).real.max() < 0\n"
            "preload.start()\n"
            "assert preload._THREAD is None\n"
            "print('ok')\n")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=HANG_S)
    assert res.returncode == 0 and res.stdout.strip() == "ok", res.stderr[-2000:]
