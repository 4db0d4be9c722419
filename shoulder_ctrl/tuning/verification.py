"""Verification of tuned gains in the simulator, against the predictions.

:func:`verify` runs the tuned gains through :func:`shoulder_ctrl.simulation.simulate` (offset
recoveries, a rest-to-rest move, the time-optimal cycle; nominal, a heavier plant, quantised
encoders; computed torque) and compares each figure with the per-joint loop and the linearised
coupled prediction (:mod:`.predict`). :func:`tune_and_verify` is the main job's tuning.
"""

from __future__ import annotations

import math

import numpy as np

from ..trajectory import HoldReference, quintic_move
from .loop import pole_frequency
from .predict import LoopSettings, bandwidth_from_step, linearisation_pending, predict_response, step_metrics
from .result import TuningResult, tune
from .target import _CASES, DesignTarget
from .verdicts import judged


def mismatched_plant(problem, scale: float = 1.2):
    """The plant model with the payload ``scale`` times heavier (mass and inertia, same mass centre).

    A problem without a payload gets one equal to ``scale - 1`` times its platform (so the
    platform as a whole is ``scale`` times heavier). Returns (model, description).
    """
    from ..mechanism import RigidBody
    from ..model import build_model
    mech = problem.mechanism
    if mech.payload is not None:
        base = mech.payload
        body = RigidBody(base.name, base.mass * scale, base.com, base.inertia * scale)
        what = f"payload x {scale:g} ({body.mass:.3g} kg)"
    else:
        base = mech.platform
        body = RigidBody("extra", base.mass * (scale - 1), base.com, base.inertia * (scale - 1))
        what = f"no payload in the problem: platform x {scale:g} (+{body.mass:.3g} kg)"
    model = build_model(mech.with_payload(body))
    model.compile(PLANT_FUNCTIONS)
    return model, what


#: the Functions a plant model evaluates through its numpy adapters in :func:`verify` (the
#: simulator builds its compiled loop from the symbolic Functions); compiling only these spares
#: the cache the mass-dependent rest (six libraries), which the mismatched plant never calls
PLANT_FUNCTIONS = ("ik", "inverse_dynamics", "joint_rates", "velocity_map")


def _sim_loop(target: DesignTarget, counts=0.0) -> tuple:
    """(SensorSettings, LoopSettings) of the simulator that match the design's loop (``counts``: counts
    per motor revolution, one number or 3; 0 = unquantised)."""
    from ..simulation import SensorSettings
    t = target
    counts = tuple(float(c) for c in np.broadcast_to(np.asarray(counts, float), (3,)))
    if t.velocity == "exact" and t.delay_ticks == 0 and not any(counts):
        return SensorSettings("exact"), LoopSettings(t.rate_hz, 0, True, (0.0, 0.0, 0.0), None, t.actuator_lag)
    sens = SensorSettings("encoders", counts_per_rev=counts, delay_ticks=int(t.delay_ticks),
                          velocity_cutoff=t.velocity_filter_hz)
    return sens, None


def _error_metrics(t, e, psi, psi_ref) -> dict:
    from ..simulation import geodesic_angle
    ang = np.degrees(geodesic_angle(psi_ref, psi))
    return {"rms_joint_error_mrad": 1e3 * np.sqrt(np.mean(e**2, axis=0)),
            "max_joint_error_mrad": 1e3 * np.abs(e).max(axis=0),
            "rms_error_deg": float(np.sqrt(np.mean(ang**2))), "max_error_deg": float(ang.max())}


def verify(result: TuningResult, problem, *, offset_deg: float = 1.0, counts_per_rev=None,
           mismatch: float = 1.2, cycle=None, progress=None) -> TuningResult:
    """Run the tuned gains through the simulator and compare with the predictions.

    Cases (PD + feedforward with the tuned gains, the simulator's sensors set to the design's
    loop: encoders without quantisation, ``delay_ticks`` ticks late, velocities from differences):

    * recovery from an initial offset of ``offset_deg`` on every joint at the home posture, and
      on the heaviest joint at the posture of its largest inertia (a set-point step): overshoot
      and 2 % settling per joint, predicted by the per-joint loop (the robustness table) and by
      the linearised coupled loop (:func:`predict_response`);
    * a rest-to-rest minimum-jerk move (:func:`quintic_move`) and the time-optimal cycle
      (``timing.plan(problem, "topp")`` when the problem has a ``[path]``, else its motion):
      RMS / max joint and orientation tracking error, predicted by the linearised loop;
    * each nominal, with the plant ``mismatch`` times heavier (:func:`mismatched_plant`), and with
      ``counts_per_rev`` encoders (quantisation; counts per motor revolution, one number or 3, default
      the problem's ``[sensors]``, :attr:`~shoulder_ctrl.problem.Problem.sensing`);
    * computed torque (task space, the tuned Kp = w_n^2, Kd = 2 zeta w_n) recovering from the offset.

    progress : callable(str), optional
        Called with the name of each simulated case as it starts (and "verdicts" at the end).

    Returns
    -------
    TuningResult
        A copy with ``verification = {"rows": [...], "cases": {...}, "note": str}`` and the verdicts
        recomputed (the bandwidth agreement joins them).
    """
    from dataclasses import replace

    from ..controllers import make_controller
    from ..simulation import SimulationSettings, simulate
    from ..simulation.loop import prepare
    t = result.target
    model = problem.model
    tmax = np.asarray(problem.actuators.max_torque, float)
    sens0, _ = _sim_loop(t)
    loop0 = LoopSettings(t.rate_hz, t.delay_ticks, sens0.is_exact, (0.0, 0.0, 0.0), t.velocity_filter_hz,
                         t.actuator_lag)
    gear = problem.actuators.encoder_ratio          # encoder revolutions per joint revolution
    counts = np.broadcast_to(np.asarray(problem.sensing.counts_per_rev if counts_per_rev is None else counts_per_rev,
                                        float), (3,))
    plant_mm, mm_what = mismatched_plant(problem, mismatch)
    conditions = {"nominal": (model, sens0, loop0), f"+{(mismatch - 1) * 100:.0f} % mass": (plant_mm, sens0, loop0)}
    if np.all(counts > 0):        # an unquantised encoder is the nominal case
        res_q = tuple(2 * np.pi / (counts * gear))
        sens_q, _ = _sim_loop(t, counts)
        conditions[f"{_counts_text(counts)} counts/rev"] = (model, sens_q, replace(loop0, exact=False,
                                                                                  resolution=res_q))
    pd = make_controller("pd_feedforward", model, result.kp, result.kd)
    ct_design = result.computed_torque
    ct = make_controller("computed_torque", model, np.full(3, ct_design.kp), np.full(3, ct_design.kd))

    delta = math.radians(offset_deg)
    J = result.survey
    j_heavy = int(np.argmax(J.effective("max") / J.effective("nominal")))
    psi_heavy = J.psi[J.argcase("max")[j_heavy]]
    K_heavy = model.np.velocity_map(psi_heavy)
    e_heavy = np.zeros(3)
    e_heavy[j_heavy] = delta
    K_home = model.np.velocity_map(np.zeros(3))
    steps = {"offset at home": (np.zeros(3), np.linalg.solve(K_home, np.full(3, delta)), [0, 1, 2], "nominal"),
             f"offset of joint {j_heavy + 1} at its heaviest posture": (psi_heavy, np.linalg.solve(K_heavy, e_heavy),
                                                                      [j_heavy], "max")}
    horizon = max(0.3, 8 * max(f.settling_time for c in _CASES for f in result.robustness[c]))
    rows, cases, traces = [], {}, []

    def sim_settings(sens, duration=None, offset=(0.0, 0.0, 0.0)):
        return SimulationSettings(duration=duration, control_rate=t.rate_hz, sensors=sens,
                                  actuator_lag=t.actuator_lag, initial_offset=tuple(offset))

    def run(name, plant, sens, ctrl, ref, duration, offset):
        if progress:
            progress(name)
        return simulate(model, ctrl, ref, sim_settings(sens, duration, offset), plant_model=plant, name=name)

    # every compiled loop and linearisation the cases below use, compiled at once (concurrently)
    prepare(model, [(pd, sim_settings(sens), plant) for plant, sens, _ in conditions.values()]
            + [(ct, sim_settings(sens0), model)],
            also=[entry for m in (model, plant_mm) for entry in linearisation_pending(m)])

    for sname, (psi0, off, joints, case) in steps.items():
        ref = HoldReference(tuple(psi0), horizon)
        for cname, (plant, sens, loop) in conditions.items():
            if case == "max" and cname != "nominal":
                continue
            sim = run(f"{sname}, {cname}", plant, sens, pd, ref, horizon, off)
            pred = predict_response(plant, model, ref, result.kp, result.kd, loop, horizon, off, tmax)
            e_sim = -sim.joint_error
            for j in joints:
                ms = step_metrics(sim.t, e_sim[:, j], e_sim[0, j])
                mp = step_metrics(pred["t"], pred["e"][:, j], pred["e"][0, j])
                f = result.robustness[case][j]
                if "counts" not in cname:
                    rows.append({"case": sname, "condition": cname, "joint": j + 1,
                                 "quantity": "bandwidth (Hz)", "predicted, per-joint loop": f.bandwidth_hz,
                                 "predicted, linearised coupled": bandwidth_from_step(pred["t"], 1 - pred["e"][:, j] / pred["e"][0, j]),
                                 "simulated": bandwidth_from_step(sim.t, 1 - e_sim[:, j] / e_sim[0, j])})
                rows.append({"case": sname, "condition": cname, "joint": j + 1,
                             "quantity": "overshoot (%)", "predicted, per-joint loop": f.overshoot_pct,
                             "predicted, linearised coupled": mp["overshoot_pct"], "simulated": ms["overshoot_pct"]})
                rows.append({"case": sname, "condition": cname, "joint": j + 1,
                             "quantity": "settling 2 % (ms)", "predicted, per-joint loop": 1e3 * f.settling_time,
                             "predicted, linearised coupled": 1e3 * mp["settling_time"],
                             "simulated": 1e3 * ms["settling_time"]})
            cases[f"{sname}, {cname}"] = {"success": sim.success, "message": sim.message,
                                          "saturated_fraction": float(np.mean(np.abs(sim.tau_cmd) > tmax)),
                                          "predicted_saturated_fraction": float(np.mean(pred["saturated"]))}
            traces.append((f"{sname}, {cname}", sim.t, e_sim, pred["e"], joints))

    # the posture where the coupled loop is least damped, offset along its heaviest inertia direction
    idx = np.argsort(-np.abs(result.coupled_poles), axis=1)[:, :6]
    zeta_slow = pole_frequency(np.take_along_axis(result.coupled_poles, idx, axis=1), t.sample_time)[1].min(axis=1)
    k_w = int(np.argmin(zeta_slow))
    psi_w = J.psi[k_w]
    lam, V = np.linalg.eigh(J.M_theta[k_w])
    v = V[:, -1]
    sname = "offset along the heaviest direction at the least-damped posture"
    ref = HoldReference(tuple(psi_w), horizon)
    off = np.linalg.solve(model.np.velocity_map(psi_w), delta * v)
    sim = run(sname, model, sens0, pd, ref, horizon, off)
    pred = predict_response(model, model, ref, result.kp, result.kd, loop0, horizon, off, tmax)
    s_sim, s_pred = -sim.joint_error @ v, pred["e"] @ v
    ms, mp = step_metrics(sim.t, s_sim, s_sim[0]), step_metrics(pred["t"], s_pred, s_pred[0])
    for q, pv, sv in (("bandwidth (Hz)", bandwidth_from_step(pred["t"], 1 - s_pred / s_pred[0]),
                       bandwidth_from_step(sim.t, 1 - s_sim / s_sim[0])),
                      ("overshoot (%)", mp["overshoot_pct"], ms["overshoot_pct"]),
                      ("settling 2 % (ms)", 1e3 * mp["settling_time"], 1e3 * ms["settling_time"])):
        rows.append({"case": sname, "condition": "nominal", "joint": "v", "quantity": q,
                     "predicted, per-joint loop": float("nan"), "predicted, linearised coupled": pv, "simulated": sv})
    cases[f"{sname}, nominal"] = {"success": sim.success, "message": sim.message, "psi": psi_w,
                                  "direction": v, "M_theta_eigenvalue": float(lam[-1]),
                                  "coupled_dominant_zeta": float(zeta_slow[k_w]),
                                  "saturated_fraction": float(np.mean(np.abs(sim.tau_cmd) > tmax)),
                                  "predicted_saturated_fraction": float(np.mean(pred["saturated"]))}
    traces.append(("least-damped posture, heaviest direction", sim.t, -sim.joint_error, pred["e"], [0, 1, 2]))

    # trajectories
    trajs = {}
    start = np.array([-0.3, 0.2, -0.2])
    goal = np.array([0.3, -0.2, 0.25])
    path = problem.raw.get("path", {})
    if path.get("kind") == "point_to_point" and "start" in path and "goal" in path:
        start, goal = np.asarray(path["start"], float), np.asarray(path["goal"], float)
    trajs["rest-to-rest move"] = quintic_move(model, start, goal, tmax)
    cycle_name = "time-optimal cycle"
    if cycle is None:
        try:
            if "path" in problem.raw and path.get("kind") != "point_to_point":
                from .. import timing
                plan = timing.plan(problem, method="topp")
                cycle = plan.trajectory if plan.success else None
        except Exception as exc:     # the timing stage reports its own failures
            cycle = None
            cases["time-optimal cycle"] = {"success": False, "message": f"timing.plan failed: {exc}"}
        if cycle is None and problem.motion is not None:
            cycle, cycle_name = problem.motion, "problem motion"
    if cycle is not None:
        trajs[cycle_name] = cycle
    for tname, ref in trajs.items():
        duration = float(ref.duration)
        for cname, (plant, sens, loop) in conditions.items():
            sim = run(f"{tname}, {cname}", plant, sens, pd, ref, duration, np.zeros(3))
            pred = predict_response(plant, model, ref, result.kp, result.kd, loop, duration, np.zeros(3), tmax)
            e_sim = -sim.joint_error
            ms = _error_metrics(sim.t, e_sim, sim.psi, sim.psi_ref)
            mp = _error_metrics(pred["t"], pred["e"], pred["psi"], pred["psi_ref"])
            for q, unit in (("rms_joint_error_mrad", "rms joint error (mrad)"),
                            ("max_joint_error_mrad", "max joint error (mrad)")):
                for j in range(3):
                    rows.append({"case": tname, "condition": cname, "joint": j + 1, "quantity": unit,
                                 "predicted, per-joint loop": float("nan"),
                                 "predicted, linearised coupled": mp[q][j], "simulated": ms[q][j]})
            for q, unit in (("rms_error_deg", "rms orientation error (deg)"),
                            ("max_error_deg", "max orientation error (deg)")):
                rows.append({"case": tname, "condition": cname, "joint": "-", "quantity": unit,
                             "predicted, per-joint loop": float("nan"),
                             "predicted, linearised coupled": mp[q], "simulated": ms[q]})
            cases[f"{tname}, {cname}"] = {"success": sim.success, "message": sim.message, "duration_s": duration,
                                          "saturated_fraction": float(np.mean(np.abs(sim.tau_cmd) > tmax)),
                                          "predicted_saturated_fraction": float(np.mean(pred["saturated"]))}
            traces.append((f"{tname}, {cname}", sim.t, e_sim, pred["e"], [0, 1, 2]))

    # computed torque: the task-space error recovers as the unit double-integrator loop predicts
    ref = HoldReference((0.0, 0.0, 0.0), horizon)
    off = np.full(3, delta)
    sim = run("computed torque, offset at home", model, sens0, ct, ref, horizon, off)
    err = sim.psi - sim.psi_ref
    f = ct_design.figures
    traces.append(("computed torque, offset at home (task-space error)", sim.t, err, None, [0, 1, 2]))
    for a in range(3):
        ms = step_metrics(sim.t, err[:, a], err[0, a])
        rows.append({"case": "computed torque, offset at home", "condition": "nominal", "joint": ("alpha", "beta", "gamma")[a],
                     "quantity": "bandwidth (Hz)", "predicted, per-joint loop": f.bandwidth_hz,
                     "predicted, linearised coupled": float("nan"),
                     "simulated": bandwidth_from_step(sim.t, 1 - err[:, a] / err[0, a])})
        rows.append({"case": "computed torque, offset at home", "condition": "nominal", "joint": ("alpha", "beta", "gamma")[a],
                     "quantity": "overshoot (%)", "predicted, per-joint loop": f.overshoot_pct,
                     "predicted, linearised coupled": float("nan"), "simulated": ms["overshoot_pct"]})
        rows.append({"case": "computed torque, offset at home", "condition": "nominal", "joint": ("alpha", "beta", "gamma")[a],
                     "quantity": "settling 2 % (ms)", "predicted, per-joint loop": 1e3 * f.settling_time,
                     "predicted, linearised coupled": float("nan"), "simulated": 1e3 * ms["settling_time"]})
    cases["computed torque, offset at home"] = {"success": sim.success, "message": sim.message}

    note = _verification_note(rows, cases, mm_what, counts * gear, t)
    note += (f" The least-damped posture of the coupled loop is psi = {np.round(psi_w, 3).tolist()} rad (dominant "
             f"zeta {zeta_slow[k_w]:.3g}); its heaviest direction v = {np.round(v, 3).tolist()} carries "
             f"{lam[-1]:.4g} kg*m^2, {lam[-1] / J.effective('nominal').mean():.2f} times the home inertia: a "
             "fixed-gain PD designed at home overshoots most there (rows 'v').")
    ver = {"rows": rows, "cases": cases, "note": note, "mismatch": mm_what, "offset_deg": offset_deg,
           "counts_per_rev": counts.tolist(), "sensors": {"kind": sens0.kind, "delay_ticks": sens0.delay_ticks,
                                                          "velocity_cutoff": sens0.velocity_cutoff}}
    if progress:
        progress("verdicts")
    return judged(replace(result, verification=ver, traces=tuple(traces)))


def _counts_text(counts) -> str:
    """``"4096"`` when every joint has the same encoder, else ``"4096/4096/16384"``."""
    c = np.asarray(counts, float)
    return f"{c[0]:g}" if np.all(c == c[0]) else "/".join(f"{x:g}" for x in c)


def _verification_note(rows, cases, mm_what, counts, target) -> str:
    """Where prediction and simulation differ by more than 10 %, what the prediction leaves out
    (``counts``: encoder counts per joint revolution, shape (3,))."""
    lines = [f"Simulator sensors matched to the design ({target.delay_ticks} tick(s) of measurement delay, "
             + ("exact state" if target.velocity == "exact" and target.delay_ticks == 0 else "velocities from differences")
             + f"); mass mismatch: {mm_what}. Bandwidths measured from the simulated recovery itself "
             "(the DTFT of its increments). The per-joint loop leaves out gravity stiffness and coupling; the "
             "linearised coupled prediction (the plant's inverse dynamics linearised along the reference, the "
             "controller, encoders, delay and saturation as the simulator runs them) leaves out only the "
             "nonlinearity about the reference."]
    bad = []
    for r in rows:
        s = r["simulated"]
        p = r["predicted, linearised coupled"]
        src = "linearised coupled"
        if np.isnan(p):
            p, src = r["predicted, per-joint loop"], "per-joint loop"
        if p == s or (np.isinf(p) and np.isinf(s)):
            continue
        if not (np.isfinite(s) and np.isfinite(p)) or (abs(p - s) > 0.1 * max(abs(s), abs(p)) and abs(p - s) > 1e-3):
            bad.append((r, p, src))
    if not bad:
        lines.append("Every simulated figure is within 10 % of its prediction.")
        return " ".join(lines)
    lines.append("Differences over 10 %:")
    for r, p, src in bad:
        c = cases.get(f"{r['case']}, {r['condition']}", {})
        why = []
        if "counts" in r["condition"] and r["quantity"].startswith("settling"):
            why.append(f"one encoder count ({2e3 * math.pi / np.min(counts):.3g} mrad at the joint) is wider than the "
                       "2 % band, so the error dithers between counts in and out of the band: the settling time "
                       "is the last exit within the simulated horizon (inf: still outside at its end), which "
                       "depends on the exact count sequence")
        elif "counts" in r["condition"]:
            why.append("encoder quantisation (error in whole counts)")
        if c.get("saturated_fraction", 0) > 0:
            pred_sat = c.get("predicted_saturated_fraction")
            why.append(f"the motors saturate on {100 * c['saturated_fraction']:.2g} % of the ticks"
                       + (f" (predicted {100 * pred_sat:.2g} %)" if pred_sat is not None and np.isfinite(pred_sat)
                          else ""))
        if src == "per-joint loop":
            why.append("the per-joint loop has no coupling and no gravity stiffness")
        if not why:
            why.append("nonlinearity the linearisation about the reference leaves out")
        lines.append(f"{r['case']}, {r['condition']}, joint {r['joint']}, {r['quantity']}: predicted ({src}) "
                     f"{p:.4g}, simulated {r['simulated']:.4g}: {'; '.join(why)}.")
    return " ".join(lines)


def tune_and_verify(problem, target: DesignTarget | None = None, *, trajectory=None,
                    simulate: bool = True, on_designed=None) -> TuningResult:
    """The main job's tuning: :func:`tune`, then :func:`verify` in simulation.

    Parameters
    ----------
    problem : Problem
    target : DesignTarget, optional
        Defaults to ``DesignTarget()``.
    trajectory : object with ``duration`` and ``sample(t)``, optional
        The planned trajectory: its postures join the workspace survey and it is the verified cycle.
    simulate : bool
        Verify in simulation.
    on_designed : callable(TuningResult), optional
        Called with the designed, not yet verified result (the main job hands its design figures to
        the figure worker there, while the verification runs).

    Returns
    -------
    TuningResult
        With ``verification`` filled; a failed verification run is recorded there
        (``{"rows": [], "note": "verification in simulation failed: ..."}``), it does not fail the design.
    """
    from dataclasses import replace
    result = tune(problem, target, trajectory=trajectory)
    if on_designed is not None:
        on_designed(result)
    if simulate:
        try:
            result = verify(result, problem, cycle=trajectory)
        except (ImportError, RuntimeError, ValueError) as exc:
            result = judged(replace(result, verification={"rows": [],
                                                          "note": f"verification in simulation failed: {exc}"}))
    return result
