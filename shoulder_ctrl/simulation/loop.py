"""The closed loop: :func:`simulate`, its compiled and Python paths, and reference sampling.

``simulate`` samples the reference, sets the initial state, runs one of

* ``_run_compiled``: chunks of ``CHUNK`` ticks through one compiled ``mapaccum`` of the composed
  tick (:func:`~shoulder_ctrl.simulation.tick.composed_tick`, exact state or encoders);
* ``_run_python``: the reference loop over ticks (the Python sensors, ``controller.torque``, the
  compiled RK4 substep of the same drive and plant);
* for the QP law with exact state and ``method = "auto"``: the whole loop in C with OSQP's
  generated solver (:func:`~shoulder_ctrl.simulation.qp_compiled.run_qp_compiled`),

as :func:`~shoulder_ctrl.simulation.tick.dispatch` chooses (:func:`prepare` asks it too), then
post-processes every tick in one pass of one compiled Function (:func:`post_function`:
joint angles, reference joint angles, energy, singularity measures for the posture check) and
packs the :class:`~shoulder_ctrl.simulation.result.SimulationResult`.

:func:`prepare` compiles, together, what a set of runs would compile one after another on first
use (the C compilers run concurrently).
"""

from __future__ import annotations

import time
from dataclasses import asdict
from typing import Callable

import casadi as ca
import numpy as np

from ..batch import BlockMap, FastCall
from ..codegen import compiled
from ..controllers import Controller, Estimate, ReferencePoint
from ..errors import ConvergenceError, InputError, SingularPostureError
from ..model import check_measures
from .cache import SwitchCase, _cached, _pending, compile_pending
from .plant import _substep_compiled, _substep_pending, _zoh_tick
from .qp_compiled import run_qp_compiled
from .result import SimulationResult
from .sensors import _EncoderSensor, _ExactSensor, _sensor_pending, _state_functions
from .settings import SimulationSettings
from .backlash import backlash_of, motor_start
from .tick import TickShape, chunks_pending, compiled_chunk, dispatch, run_substeps

#: ticks per compiled mapaccum call
CHUNK = 500


def sample_reference(reference, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """psi, dpsi, ddpsi of ``reference`` at times t (N,); each (N, 3). See the module docstring."""
    t = np.asarray(t, float)
    duration = float(reference.duration)
    if getattr(reference, "kind", None) == "expression" or t.size == 0 or t[-1] <= duration:
        psi, dpsi, ddpsi = reference.sample(t)
    else:
        psi, dpsi, ddpsi = reference.sample(np.minimum(t, duration))
        after = t > duration
        dpsi, ddpsi = np.array(dpsi, float), np.array(ddpsi, float)
        dpsi[after] = 0.0
        ddpsi[after] = 0.0
    out = tuple(np.asarray(a, float).reshape(len(t), 3) for a in (psi, dpsi, ddpsi))
    for name, a in zip(("psi", "dpsi", "ddpsi"), out):
        if not np.all(np.isfinite(a)):
            k = int(np.argwhere(~np.isfinite(a))[0, 0])
            raise InputError(f"reference {name} is not finite at t = {t[k]:g} s")
    return out


def _tick_times(n: int, dt: float) -> np.ndarray:
    return np.arange(n) * dt


def simulate(model, controller: Controller, reference, settings: SimulationSettings | None = None,
             plant_model=None, *, progress: Callable[[int, int], None] | None = None,
             name: str = "simulation") -> SimulationResult:
    """Simulate the closed loop (see the module docstring).

    Parameters
    ----------
    model : ShoulderModel
        The controller's (and estimator's) model.
    controller : Controller
        Built on ``model`` (see :mod:`shoulder_ctrl.controllers`).
    reference : object with ``duration`` and ``sample(t)``
    settings : SimulationSettings
    plant_model : ShoulderModel, optional
        The simulated mechanism (default: ``model``), e.g. with a different payload; its
        actuators' max_torque saturates the commands.
    progress : callable(done_ticks, total_ticks), optional
    name : str
        Carried into the result and its summary.

    Returns
    -------
    SimulationResult
        ``success`` is False (with the reason in ``message``) if the state became non-finite,
        reached a singular posture, the forward kinematics failed, or a QP failed.

    Raises
    ------
    InputError
        On inconsistent settings (e.g. ``method="compiled"`` with encoders).
    """
    settings = settings or SimulationSettings()
    plant = plant_model or model
    t_setup = time.perf_counter()
    dt = settings.dt
    duration = float(reference.duration if settings.duration is None else settings.duration)
    # refused before anything is allocated, with the substeps the run will take
    settings.integration_steps(duration, substeps=run_substeps(plant, settings))
    n = int(round(duration / dt))
    if n < 1:
        raise InputError(f"duration = {duration:g} s: shorter than one control tick ({dt:g} s)")
    tau_max = np.asarray(plant.mechanism.actuators.max_torque, float)
    path = dispatch(plant, controller, settings, tau_max)
    method, settings = path.method, path.settings

    t = _tick_times(n, dt)
    psi_ref, dpsi_ref, ddpsi_ref = sample_reference(reference, np.append(t, n * dt))
    dist = np.zeros((n, 3))
    if settings.disturbance is not None and settings.disturbance.duration > 0:
        db = settings.disturbance
        on = (t >= db.start - 1e-12 * dt) & (t < db.start + db.duration - 1e-9 * dt)
        dist[on] = np.asarray(db.torque, float)

    psi0 = psi_ref[0] + np.asarray(settings.initial_offset, float)
    dpsi0 = dpsi_ref[0] + np.asarray(settings.initial_rate_offset, float)
    model.check_posture(psi0)
    controller.reset()
    x0 = np.concatenate([psi0, dpsi0, np.zeros(3)])
    bl = backlash_of(plant)
    if settings.actuator_lag > 0 or bl is not None:
        tau0 = _first_command(plant, controller, psi0, dpsi0, psi_ref[0], dpsi_ref[0], ddpsi_ref[0], tau_max,
                              settings.saturate)
        if settings.actuator_lag > 0:     # the torque loop starts at the command of the first tick
            x0[6:9] = tau0
        if bl is not None:                # the motor side in contact, transmitting that command
            x0 = np.concatenate([x0, motor_start(bl, *FastCall(_state_functions(plant))(psi0, dpsi0), tau0)])
    controller.reset()

    R = _reference_inputs(reference, n, dt, settings, psi_ref, dpsi_ref, ddpsi_ref)
    if method == "compiled":
        out = _run_compiled(plant, model, controller, settings, n, dt, x0, R, dist, tau_max, progress, t_setup)
    elif method == "compiled_qp":     # the QP law's exact-state loop in C (qp_compiled)
        out = run_qp_compiled(plant, controller, settings, n, dt, x0, R, dist, tau_max, progress, t_setup)
    else:
        out = _run_python(plant, model, controller, settings, n, dt, x0, R, dist, tau_max, progress, t_setup)
    X, est_psi, est_dpsi, tau_cmd, tau_sat, failure, wall, setup = out
    m = len(tau_cmd)                   # ticks completed
    psi, dpsi = X[:m, 0:3], X[:m, 3:6]
    # delivered torque at the tick's start, once the tick's command is applied: without lag the
    # saturated command itself (held over the tick), with lag the torque loop's state
    tau = tau_sat if settings.actuator_lag == 0 else X[:m, 6:9]
    final = X[m]
    success, message = True, f"simulated {m * dt:g} s in {m} ticks of {dt:g} s ({method})"
    if failure:
        success, message = False, failure
    qp = None
    if hasattr(controller, "stats"):
        qp = controller.stats.summary()
        if qp["failures"] and success:
            success, message = False, f"OSQP failed on {qp['failures']} of {qp['ticks']} ticks"
    # every tick's joint angles, reference joint angles, energy and singularity measures in one
    # pass of one compiled Function (the states of ticks 0..m: m + 1 rows)
    theta, theta_ref, energy, serial, A, euler = _post_block(plant)(
        np.ascontiguousarray(X[:m + 1, 0:3]), np.ascontiguousarray(X[:m + 1, 3:6]),
        np.ascontiguousarray(psi_ref[:m + 1]))
    A = A.reshape(-1, 3, 3).transpose(0, 2, 1)   # column-major nonzeros of each 3 x 3
    energy, euler = energy[:, 0], euler[:, 0]
    if success:
        try:
            check_measures(X[:m + 1, 0:3], serial, A, euler)
        except SingularPostureError as exc:
            success, message = False, f"the platform reached a singular posture: {exc}"
    theta, theta_ref = theta[:m], theta_ref[:m]
    if not (m and np.all(np.isfinite(psi)) and np.all(np.isfinite(dpsi))):
        energy = None
    return SimulationResult(
        success=success, message=message, t=t[:m], psi=psi, dpsi=dpsi, psi_est=est_psi, dpsi_est=est_dpsi,
        psi_ref=psi_ref[:m], dpsi_ref=dpsi_ref[:m], ddpsi_ref=ddpsi_ref[:m], theta=np.atleast_2d(theta).reshape(m, 3),
        theta_ref=np.atleast_2d(theta_ref).reshape(m, 3), tau_cmd=tau_cmd, tau=tau, tau_max=tau_max,
        final_psi=final[0:3].copy(), final_dpsi=final[3:6].copy(), dt=dt, controller=controller.describe(),
        settings=_settings_dict(settings, duration), method=method, wall_time=wall, setup_time=setup, qp=qp,
        energy=None if energy is None else energy[:m].copy(), name=name,
        motor=X[:m, 9:15].copy() if X.shape[1] > 9 else None)


#: samples per block of the compiled post-processing Function
POST_BLOCK = 512


def post_function(plant) -> ca.Function:
    """The per-tick post-processing of a run as one Function.

    ``post(psi, dpsi, psi_ref) -> (theta, theta_ref, energy, serial, A, euler)``: ik(psi),
    ik(psi_ref) (rad), kinetic + potential energy (J) and the outputs of the plant's
    ``singularity`` Function, the same expressions as the model's Functions (one sample;
    mapped over ticks by ``_post_block``).
    """
    psi, dpsi, pr = ca.SX.sym("psi", 3), ca.SX.sym("dpsi", 3), ca.SX.sym("psi_ref", 3)
    serial, A, euler = plant.singularity(psi)
    outs = [plant.ik(psi), plant.ik(pr), plant.kinetic_energy(psi, dpsi) + plant.potential_energy(psi),
            serial, ca.densify(A), euler]
    return ca.Function("sim_post", [psi, dpsi, pr], outs, ["psi", "dpsi", "psi_ref"],
                       ["theta", "theta_ref", "energy", "serial", "A", "euler"], {"cse": True})


def _post_mapped(plant) -> ca.Function:
    return post_function(plant).map(f"sim_post_block{POST_BLOCK}", "serial", POST_BLOCK, [], [])


def _post_block(plant) -> BlockMap:
    return _cached(plant, ("post_block", POST_BLOCK), lambda: BlockMap(compiled(_post_mapped(plant)), POST_BLOCK))


def prepare(model, runs, also=()) -> None:
    """Compile, together, the Functions the runs ``simulate(model, controller, ..., settings, plant_model)``
    compile on first use (the chunks first: the C compilers run concurrently, longest first).

    Parameters
    ----------
    model : ShoulderModel
        The controllers' (and estimators') model.
    runs : iterable of (Controller, SimulationSettings or None, ShoulderModel or None)
        Each run's controller, settings and plant (None: ``model``). Entries already compiled in this
        process are skipped; the QP law's own loop (:mod:`.qp_compiled`) is left to its first run.
    also : iterable of (ident, build, install)
        More pending compilations (see :func:`~shoulder_ctrl.simulation.cache.compile_pending`),
        compiled in the same batch after the chunks.
    """
    chunks, rest, encoder_laws = [], [], {}
    for controller, settings, plant in runs:
        settings = settings or SimulationSettings()
        plant = plant or model
        tau_max = np.asarray(plant.mechanism.actuators.max_torque, float)
        encoders = not settings.sensors.is_exact
        path = dispatch(plant, controller, settings, tau_max)      # what simulate() will run
        method, settings, shape = path.method, path.settings, path.shape
        if method == "compiled":
            if encoders:     # the laws on one plant and shape: one library (see tick.chunks_pending)
                encoder_laws.setdefault((id(plant), shape), (plant, shape, []))[2].append(controller)
            else:
                chunks += chunks_pending(plant, model, [controller], shape, CHUNK)
        elif method == "python":
            chunks += _substep_pending(plant)
            if settings.sampling == "continuous":
                chunks += chunks_pending(plant, model, [controller], shape, 1)
            else:                         # the law through controller.torque
                rest += controller.pending_compilations()
        if settings.actuator_lag > 0 or backlash_of(plant) is not None:     # the first command (torque)
            rest += controller.pending_compilations()
        rest += _sensor_pending(plant, model, encoders)
        rest += _pending(plant, ("post_block", POST_BLOCK), lambda plant=plant: _post_mapped(plant),
                         lambda fun: BlockMap(fun, POST_BLOCK))
    first = [entry for plant, shape, controllers in encoder_laws.values()
             for entry in chunks_pending(plant, model, controllers, shape, CHUNK)]
    compile_pending(first + chunks + list(also) + rest)


def _settings_dict(settings: SimulationSettings, duration: float) -> dict:
    d = asdict(settings)
    d["duration"] = duration
    return d


def _first_command(plant, controller, psi, dpsi, pr, vr, ar, tau_max, saturate):
    theta, dtheta = (a.copy() for a in FastCall(_state_functions(plant))(psi, dpsi))
    tau = controller.torque(0.0, Estimate(psi, dpsi, theta, dtheta), ReferencePoint(pr, vr, ar))
    return np.clip(tau, -tau_max, tau_max) if saturate else tau


def _run_python(plant, model, controller, settings, n, dt, x0, R, dist, tau_max, progress, t_setup):
    sub = FastCall(_substep_compiled(plant))
    lag, S = settings.actuator_lag, settings.substeps

    def step(x, tau_c, d):
        ts = np.clip(tau_c, -tau_max, tau_max) if settings.saturate else tau_c.copy()
        return _zoh_tick(lambda *a: sub(*a)[0].copy(), x, ts, d, dt, S, lag), ts
    if settings.sampling == "continuous":      # the law at every RK4 stage: the composed tick itself
        step_c = FastCall(compiled_chunk(plant, model, controller, TickShape.of(settings, tau_max), 1))
    sensor = (_ExactSensor(plant) if settings.sensors.is_exact
              else _EncoderSensor(plant, model, settings.sensors, dt, n))
    X = np.empty((n + 1, len(x0)))
    X[0] = x0
    est_psi, est_dpsi, tau_cmd = np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 3))
    tau_sat = np.empty((n, 3))
    sensor.reset(x0)
    failure = ""
    setup = time.perf_counter() - t_setup
    t0 = time.perf_counter()
    x = x0.copy()
    m = n
    every = max(1, n // 100)
    for k in range(n):
        try:
            est = sensor.measure(k, x)
        except ConvergenceError as exc:
            failure, m = f"t = {k * dt:g} s: {exc}", k
            break
        ref = ReferencePoint(R[0:3, k], R[3:6, k], R[6:9, k])
        if settings.sampling == "continuous":
            xn, y = step_c(x, R[:, k], dist[k])
            tau_cmd[k], tau_sat[k] = y[0:3], y[3:6]
        else:
            tau_cmd[k] = controller.torque(k * dt, est, ref)
            xn, tau_sat[k] = step(x, tau_cmd[k], dist[k])
        x = xn.copy()
        X[k + 1] = x
        est_psi[k], est_dpsi[k] = est.psi, est.dpsi
        if not np.all(np.isfinite(x)):
            failure, m = f"t = {(k + 1) * dt:g} s: the state became non-finite (the loop diverged)", k + 1
            break
        if progress and (k + 1) % every == 0:
            progress(k + 1, n)
    wall = time.perf_counter() - t0
    if progress:
        progress(n, n)
    return X[:m + 1], est_psi[:m], est_dpsi[:m], tau_cmd[:m], tau_sat[:m], failure, wall, setup


def _reference_inputs(reference, n, dt, settings, psi_ref, dpsi_ref, ddpsi_ref) -> np.ndarray:
    """The per-tick reference input of the tick Function: (9, n), or (9 (2S + 1), n) continuous."""
    if settings.sampling != "continuous":
        return np.hstack([psi_ref[:n], dpsi_ref[:n], ddpsi_ref[:n]]).T
    S = settings.substeps
    ts = (np.arange(n)[:, None] * dt + np.arange(2 * S + 1)[None, :] * (dt / (2 * S))).reshape(-1)
    p, v, a = sample_reference(reference, ts)
    return np.concatenate([p, v, a], axis=1).reshape(n, (2 * S + 1) * 9).T


#: largest forward-kinematics residual accepted, rad (as ShoulderModel.forward_kinematics)
FK_TOL = 1e-9


def _padded_rows(a: np.ndarray, pad: int, fill: float | None = None) -> np.ndarray:
    """``a`` (n, k) as a C-ordered array with ``pad`` more rows: ``fill``, or the last row repeated."""
    a = np.asarray(a, float)
    if not pad:
        return np.ascontiguousarray(a)
    tail = np.repeat(a[-1:], pad, axis=0) if fill is None else np.full((pad, a.shape[1]), fill)
    return np.vstack([a, tail])


def _run_compiled(plant, model, controller, settings, n, dt, x0, R, dist, tau_max, progress, t_setup):
    chunk = CHUNK          # one compiled size for every run (short runs are padded)
    n_chunks = -(-n // chunk)
    pad = n_chunks * chunk - n
    encoders = not settings.sensors.is_exact
    if encoders:
        sensor = _EncoderSensor(plant, model, settings.sensors, dt, n)
        sensor.reset(x0)
        z0 = np.concatenate([x0, sensor.estimator_state()])
        # the parameters, the same every tick: one (chunk, n_p + 4) array for every chunk
        P = np.tile(np.concatenate([controller.params, sensor.parameters()]), (chunk, 1))
    else:
        z0 = x0
    fun = compiled_chunk(plant, model, controller, TickShape.of(settings, tau_max), chunk)
    # every tick's data is one row of a C-ordered (ticks, k) array, which is exactly CasADi's
    # column-major k x ticks matrix: the chunks are read from and written to these arrays in
    # place through the Function's buffer (no conversion through DM)
    R = _padded_rows(R.T, pad)
    D = _padded_rows(dist, pad, 0.0)
    W = _padded_rows(sensor.noise[:n], pad, 0.0) if encoders else None
    setup = time.perf_counter() - t_setup
    nz, ny = len(z0), (13 if encoders else 6)
    Z = np.empty((n_chunks * chunk + 1, nz))
    Y = np.empty((n_chunks * chunk, ny))
    Z[0] = z0
    case = None                   # a switch of several laws: its first input selects this run's
    if isinstance(fun, SwitchCase):
        fun, case = fun.fun, np.array([float(fun.case)])
    first = 0 if case is None else 1
    buf, evaluate = fun.buffer()
    failure = ""
    t0 = time.perf_counter()
    m = n
    for c in range(n_chunks):
        sl = slice(c * chunk, (c + 1) * chunk)
        Zc, Yc = Z[c * chunk + 1:(c + 1) * chunk + 1], Y[sl]
        if case is not None:
            buf.set_arg(0, memoryview(case))
        for i, a in enumerate((Z[c * chunk], R[sl], D[sl]) + ((W[sl], P) if encoders else ())):
            buf.set_arg(i + first, memoryview(a))
        buf.set_res(0, memoryview(Zc))
        buf.set_res(1, memoryview(Yc))
        evaluate()
        bad = ~np.all(np.isfinite(Zc), axis=1)
        fk_bad = (Yc[:, 12] > FK_TOL) | ~np.isfinite(Yc[:, 12]) if encoders else np.zeros(chunk, bool)
        fk_bad[min(chunk, n - c * chunk):] = False          # padding ticks do not count
        bad[min(chunk, n - c * chunk):] = False
        if fk_bad.any() and (not bad.any() or np.argmax(fk_bad) <= np.argmax(bad)):
            k = int(np.argmax(fk_bad)) + c * chunk
            failure, m = (f"t = {k * dt:g} s: forward kinematics did not converge from the previous estimate: "
                          f"residual {Y[k, 12]:.3g} rad > {FK_TOL:g}"), k
            break
        if bad.any():
            k = int(np.argmax(bad)) + c * chunk
            failure, m = f"t = {(k + 1) * dt:g} s: the state became non-finite (the loop diverged)", min(k + 1, n)
            break
        if progress:
            progress(min((c + 1) * chunk, n), n)
    wall = time.perf_counter() - t0
    X = Z[:m + 1, 0:len(x0)]
    if encoders:
        est_psi, est_dpsi = Y[:m, 6:9].copy(), Y[:m, 9:12].copy()
    else:
        est_psi, est_dpsi = X[:m, 0:3].copy(), X[:m, 3:6].copy()
    return X, est_psi, est_dpsi, Y[:m, 0:3].copy(), Y[:m, 3:6].copy(), failure, wall, setup
