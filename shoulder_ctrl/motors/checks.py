"""The sizing checks of every candidate on one joint load, vectorised over (candidates x samples).

Physics (all SI; temperatures in degC)
--------------------------------------
Load at joint j, from the model of the mechanism without rotor inertia: joint torque
``tau_L(t)`` (inverse dynamics, with the problem's joint friction), rate ``dtheta(t)`` and
acceleration ``ddtheta(t)``. For a candidate with ratio N, gear efficiency eta, rotor inertia
J_m and gearhead (input-side) inertia J_g:

* motor speed ``omega_m = N dtheta``;
* motor torque ``tau_m = (J_m + J_g) N ddtheta + tau_L / (N eta)`` while the gear drives the
  load (``tau_L dtheta >= 0``, power flows to the load; holding a static load counts as
  driving) and ``tau_m = (J_m + J_g) N ddtheta + tau_L eta / N`` while the load back-drives the
  gear. The rotor inertia is on the motor side, so its torque does not pass through the gear.
  Direct drive: N = 1, eta = 1, J_g = 0.
* temperature dependence (T the winding temperature): ``R(T) = R_25 (1 + alpha_Cu (T - 25))``
  with alpha_Cu = 0.0039 1/K (copper) and ``k_t(T) = k_t25 (1 + kappa (T - 25))`` with kappa the
  magnet coefficient (default -0.0012 1/K, NdFeB remanence; the catalogue does not state magnet
  materials; ``magnet_coefficient = 0`` keeps the datasheet k_t). Current
  ``I = tau_m / k_t(T)``, copper loss ``P = I^2 R(T)`` (R phase to phase, as the datasheets
  give it with k_t per ampere of line current). Iron and friction losses of the motor and the
  gear's no-load losses are not modelled.
* ratings are currents: a torque rating (nominal, peak) at the winding temperature is
  ``rating * k_t(T) / k_t25``; the stall torque at T is ``tau_stall k_t(T)/k_t25 R_25/R(T)``.
* voltage: ``U_req = k_t(T) omega_m + R(T) I`` (signed, four quadrants), so with the
  datasheet's no-load speed omega_0 = U_N / k_t25 and stall torque tau_stall = k_t25 U_N / R_25
  ``U_req / U = (U_N / U) |omega_m/omega_0 k_t(T)/k_t25 + tau_m/tau_stall R(T)/R_25 k_t25/k_t(T)|``
  must stay <= 1 (U the supply voltage, default each motor's nominal voltage).
* thermal model: the datasheet's two-node network (see :mod:`.thermal`).

Checks per joint and candidate: ``peak_torque`` (motor, vs the peak rating, else the stall
torque), ``rms_torque`` (motor RMS current vs the nominal current, as torques), ``voltage``
(speed-torque line), ``motor_speed`` (vs the maximum permissible speed), ``winding_temperature``,
``inertia_ratio`` (load inertia reflected to the motor / rotor inertia), ``gear_peak_torque``,
``gear_rms_torque`` (output torque vs the intermittent and continuous ratings) and
``gear_input_speed``. Each has a value, a limit and a margin (the fraction of the limit left;
negative when it fails). A key the row lists as ``unpublished`` enters with the assumption the row
states (:data:`~.catalog.ASSUMPTION_RULES`: e.g. the peak torque checked against the stall torque,
the continuous torque from the thermal data, a value with its reason); :func:`assumptions` names
the ones a check rests on and :func:`assumption_notes` summarises them for the study. A check
whose input is missing without such a statement (a user catalogue that is not ``complete``) is
skipped with a note naming the key (nothing is estimated); a candidate with a skipped check is
"unverified" and is never recommended ahead of a fully checked one.
"""

from __future__ import annotations

import math

import numpy as np

from .catalog import _PARAMS, ASSUMPTION_RULES, CandidateSet, Catalog
from .loads import JointLoad
from .options import REFERENCE_TEMPERATURE_C, SizingOptions
from .thermal import periodic_thermal

#: check name -> (what is compared, unit of value and limit)
CHECKS: dict[str, tuple[str, str]] = {
    "peak_torque": ("peak motor torque vs the peak rating (else the stall torque) at the winding temperature", "N*m"),
    "rms_torque": ("RMS motor torque vs the nominal (continuous) torque at the winding temperature", "N*m"),
    "voltage": ("operating points vs the voltage-limited speed-torque line (U_req / U)", "-"),
    "motor_speed": ("peak motor speed vs the maximum permissible speed", "rad/s"),
    "winding_temperature": ("hottest winding temperature of the repeated cycle vs the maximum", "degC"),
    "inertia_ratio": ("load inertia reflected to the motor / rotor inertia", "-"),
    "gear_peak_torque": ("peak output torque vs the gearhead's intermittent rating", "N*m"),
    "gear_rms_torque": ("RMS output torque vs the gearhead's continuous rating", "N*m"),
    "gear_input_speed": ("peak input speed vs the gearhead's maximum input speed", "rad/s"),
}
#: inputs each check needs (a tuple: any one of them)
_NEEDS: dict[str, list] = {
    "peak_torque": ["J_m", "J_g", "eta", ("tau_peak", "tau_stall")],
    "rms_torque": ["J_m", "J_g", "eta", "tau_N"],
    "voltage": ["J_m", "J_g", "eta", "omega_0", "tau_stall"],
    "motor_speed": [("omega_max", "omega_rec")],
    "winding_temperature": ["J_m", "J_g", "eta", "k_t", "R", "R_th1", "R_th2", "T_max"],
    "inertia_ratio": ["J_m"],
    "gear_peak_torque": ["tau_int_g"],
    "gear_rms_torque": ["tau_cont_g"],
    "gear_input_speed": ["omega_in_g"],
}
_GEAR_CHECKS = ("gear_peak_torque", "gear_rms_torque", "gear_input_speed")
PASS, FAIL, SKIP, NA = 0, 1, 2, 3
STATUS_NAMES = ("pass", "FAIL", "skipped", "n/a")
FEASIBLE, UNVERIFIED, REJECTED = 0, 1, 2
VERDICTS = ("feasible", "unverified", "rejected")


def _load_features(load: JointLoad, options: SizingOptions) -> dict:
    """Candidate-independent moments of the load (one pass over the samples).

    The motor torque of every candidate is linear in the per-sample features
    ``X = (dtheta, ddtheta, tau_drive, tau_back)`` (tau_drive = tau_L where the gear drives the
    load, else 0; tau_back the rest), so RMS values and binned losses are quadratic forms of
    the moment matrices and peaks are one matrix product.
    """
    cyc = load.cycle
    drive = load.tau * load.dtheta >= 0.0
    X = np.stack([load.dtheta, load.ddtheta, np.where(drive, load.tau, 0.0),
                  np.where(drive, 0.0, load.tau)], axis=-1)             # (N, 3, 4)
    w = cyc.weight
    W = float(w.sum())
    S = np.einsum("k,kjp,kjq->jpq", w, X, X)                             # (3, 4, 4)
    M = options.thermal_bins
    h = cyc.period / M
    # split each sample's interval over the bins it covers (the dwell spans many)
    start, length = cyc.start, w
    frac = np.zeros((len(w), M))
    first = np.clip((start / h).astype(int), 0, M - 1)
    last = np.clip(np.ceil((start + length) / h - 1e-12).astype(int) - 1, 0, M - 1)
    short = first == last
    frac[np.nonzero(short)[0], first[short]] = 1.0
    for k in np.nonzero(~short)[0]:
        edges = np.arange(first[k], last[k] + 2) * h
        over = np.clip(np.minimum(edges[1:], start[k] + length[k]) - np.maximum(edges[:-1], start[k]), 0, None)
        frac[k, first[k]:last[k] + 1] = over / over.sum()
    outer = (w[:, None, None, None] * X[..., :, None] * X[..., None, :]).reshape(len(w), -1)
    Sb = (frac.T @ outer).reshape(M, 3, 4, 4).transpose(1, 0, 2, 3)       # (3, M, 4, 4)
    # per joint, the driving and the back-driven samples apart (one of tau_drive, tau_back is 0):
    # columns (dtheta, ddtheta, tau_L)
    split = []
    for j in range(3):
        d = drive[:, j]
        cols = np.stack([load.dtheta[:, j], load.ddtheta[:, j], load.tau[:, j]], axis=-1)
        split.append((np.ascontiguousarray(cols[d]), np.ascontiguousarray(cols[~d])))
    return {"X": split, "S": S, "Sb": Sb, "W": W,
            "period": cyc.period, "bin": h, "inertia": np.asarray(load.inertia, float),
            "max_rate": np.abs(load.dtheta).max(axis=0), "tau_L_peak": np.abs(load.tau).max(axis=0),
            "tau_L_rms": np.sqrt(S[:, 2, 2] + S[:, 3, 3] + 2 * S[:, 2, 3]) / math.sqrt(W)}


def _available(params: dict, check: str) -> np.ndarray:
    ok = np.ones(len(params["N"]), bool)
    for need in _NEEDS[check]:
        names = need if isinstance(need, tuple) else (need,)
        ok &= np.any([np.isfinite(params[n]) for n in names], axis=0)
    return ok


def missing_keys(params: dict, c: int, check: str) -> list[str]:
    """Catalogue keys whose absence skips ``check`` for candidate ``c``."""
    out = []
    for need in _NEEDS[check]:
        names = need if isinstance(need, tuple) else (need,)
        if not any(np.isfinite(params[n][c]) for n in names):
            out.append(" or ".join(("gearhead." if _PARAMS[n][0] == "g" else "motor.") + _PARAMS[n][1] for n in names))
    return out


def _row_of(catalog: Catalog, cand: CandidateSet, c: int, src: str):
    if src == "m":
        return catalog.motors[cand.motor_index[c]]
    g = cand.gear_index[c]
    return None if g < 0 else catalog.gearheads[g]


def _describe(key: str, a: dict) -> str:
    if "value" in a:
        return f"{key} = {a['value']:g} assumed ({a['why']})"
    return f"{key}: {ASSUMPTION_RULES[key][a['rule']][1]} ({a['why']})"


def assumptions(catalog: Catalog, cand: CandidateSet, c: int, check: str) -> list[str]:
    """The stated assumptions ``check`` of candidate ``c`` rests on, one line each.

    Each line is ``"motor.<key>: <what the check does> (<the row's reason>)"`` or
    ``"gearhead.<key> = <value> assumed (<reason>)"``; empty when every input is published.
    """
    out = []
    for need in _NEEDS[check]:
        names = need if isinstance(need, tuple) else (need,)
        for n in names:
            src, key = _PARAMS[n]
            row = _row_of(catalog, cand, c, src)
            if row is not None and key in row.assumed:
                out.append(("gearhead." if src == "g" else "motor.") + _describe(key, row.assumed[key]))
            if row is not None and key in row.values:
                break                      # the first published alternative is used (e.g. tau_peak, tau_stall)
    return list(dict.fromkeys(out))


def pick_assumptions(catalog: Catalog, cand: CandidateSet, picks: dict) -> list[str]:
    """One line per picked candidate whose checks rest on stated assumptions.

    Parameters
    ----------
    picks : dict
        Candidate index -> the 1-based joints it is picked for.

    Returns
    -------
    list of str
        E.g. ``"the pick of joints 1, 2, 3 (m + g) rests on stated assumptions: motor.nominal_torque_Nm
        (rule thermal_limit), gearhead.efficiency = 0.6"``; empty when every input is published.
    """
    out = []
    for c, joints in picks.items():
        said = []
        for src in ("m", "g"):
            row = _row_of(catalog, cand, c, src)
            if row is None:
                continue
            for key, a in row.assumed.items():
                if key in ("mass_kg", "cost"):
                    continue               # no check uses them (the objective does: said in its own note)
                label = ("motor." if src == "m" else "gearhead.") + key
                said.append(f"{label} = {a['value']:g}" if "value" in a else f"{label} (rule {a['rule']})")
        if said:
            js = ", ".join(str(j) for j in joints)
            out.append(f"the pick of joint{'s' if len(joints) > 1 else ''} {js} ({cand.motor_ids[c]} + "
                       f"{cand.gear_ids[c]}) rests on stated assumptions: " + ", ".join(said))
    return out


def assumption_notes(catalog: Catalog) -> list[str]:
    """One line per unpublished key and assumption of the catalogue: how many rows state it and what
    the checks do with it (e.g. ``"8 motors list peak_torque_Nm as unpublished (...): the peak torque
    is checked against the stall torque ..."``)."""
    groups: dict[tuple, list[str]] = {}
    for kind, rows in (("motor", catalog.motors), ("gearhead", catalog.gearheads)):
        for r in rows:
            for key, a in r.assumed.items():
                what = f"{key} = {a['value']:g} is assumed" if "value" in a else ASSUMPTION_RULES[key][a["rule"]][1]
                groups.setdefault((kind, key, what), []).append(r.id)
    notes = []
    for (kind, key, what), ids in groups.items():
        n = len(ids)
        notes.append(f"{n} {kind}{'s' if n != 1 else ''} list {key} as unpublished (no public source read gives "
                     f"it; each row says why): {what}")
    return notes


def evaluate_chunk(features: dict, params: dict, options: SizingOptions) -> dict:
    """Every check for a block of candidates on one duty cycle (all joints), vectorised.

    Parameters
    ----------
    features : dict
        From :func:`_load_features`.
    params : dict of ndarray, shape (C,)
        Candidate parameters (a :attr:`CandidateSet.params`).
    options : SizingOptions

    Returns
    -------
    dict
        For each check in :data:`CHECKS`: ``"<check>.value"``, ``"<check>.limit"``,
        ``"<check>.margin"`` (float, shape (C, 3)) and ``"<check>.status"`` (int8, shape (C, 3),
        :data:`PASS`, :data:`FAIL`, :data:`SKIP`, :data:`NA`); and ``winding_max_C``,
        ``winding_mean_C``, ``rating_temperature_C``, ``loss_mean_W``, ``motor_peak_speed``
        (shape (C, 3)).
    """
    p = params
    C = len(p["N"])
    N, eta = p["N"], p["eta"]
    a = (p["J_m"] + p["J_g"]) * N
    u = np.stack([np.zeros(C), a, 1.0 / (N * eta), eta / N], axis=-1)          # (C, 4)
    W = features["W"]
    tau_rms = np.sqrt(np.maximum(np.einsum("cp,jpq,cq->cj", u, features["S"], u), 0.0) / W)
    # thermal model on the binned copper losses at 25 degC
    with np.errstate(invalid="ignore", divide="ignore"):
        loss25 = (p["R"] / p["k_t"] ** 2)[:, None, None] * np.einsum(
            "cp,jbpq,cq->cjb", u, features["Sb"], u) / features["bin"]
    thermal_ok = np.isfinite(loss25).all(axis=(1, 2)) & np.isfinite(p["R_th1"]) & np.isfinite(p["R_th2"])
    Ta = options.ambient_temperature_C
    w_max = np.full((C, 3), np.nan)
    w_mean = np.full((C, 3), np.nan)
    loss_mean = np.full((C, 3), np.nan)
    if thermal_ok.any():
        i = np.nonzero(thermal_ok)[0]
        th = periodic_thermal(loss25[i], features["period"], p["R_th1"][i, None], p["R_th2"][i, None],
                              p["tau_w"][i, None], p["tau_th_m"][i, None], options)
        w_max[i], w_mean[i], loss_mean[i] = th.winding_max_C, th.winding_mean_C, th.loss_mean_W
    # temperature at which the ratings and the speed-torque line are taken
    T_max = p["T_max"][:, None]
    T_r = np.where(np.isfinite(w_max), w_max, np.where(np.isfinite(T_max), T_max, REFERENCE_TEMPERATURE_C))
    T_r = np.where(np.isfinite(T_max), np.minimum(T_r, T_max), T_r)
    T_r = np.maximum(T_r, min(Ta, REFERENCE_TEMPERATURE_C)) if np.isfinite(Ta) else T_r
    kf = options.torque_constant_factor(T_r)
    rf = options.resistance_factor(T_r)
    out: dict[str, np.ndarray] = {}
    value, limit = {}, {}
    # peaks over the samples: one product per joint
    X = features["X"]                 # per joint: (driving samples, back-driven samples), each (n, 3)
    U_ratio = 1.0 if options.supply_voltage_V is None else p["U_N"] / options.supply_voltage_V
    tau_peak = np.empty((C, 3))
    v_peak = np.empty((C, 3))
    for j in range(3):
        s_tau = (rf[:, j] / kf[:, j]) / p["tau_stall"]
        v = np.stack([N * kf[:, j] / p["omega_0"], a * s_tau, u[:, 2] * s_tau, u[:, 3] * s_tau], axis=-1)
        xd, xb = X[j]
        # torque: a ddtheta + (b | d) tau_L; voltage: v0 dtheta + v1 ddtheta + (v2 | v3) tau_L
        td, vd = _peak_abs(xd[:, 1:], (u[:, [1, 2]],)) + _peak_abs(xd, (v[:, [0, 1, 2]],)) if len(xd) else (
            np.full(C, -np.inf), np.full(C, -np.inf))
        tb, vb = _peak_abs(xb[:, 1:], (u[:, [1, 3]],)) + _peak_abs(xb, (v[:, [0, 1, 3]],)) if len(xb) else (
            np.full(C, -np.inf), np.full(C, -np.inf))
        tau_peak[:, j] = np.fmax(td, tb)
        v_peak[:, j] = np.fmax(vd, vb) * U_ratio
        nan = np.isnan(u).any(axis=1)
        tau_peak[nan, j] = np.nan
        v_peak[nan | np.isnan(v).any(axis=1), j] = np.nan
    speed = N[:, None] * features["max_rate"][None, :]
    value["peak_torque"] = tau_peak
    limit["peak_torque"] = np.where(np.isfinite(p["tau_peak"])[:, None], p["tau_peak"][:, None] * kf,
                                    p["tau_stall"][:, None] * kf / rf)
    value["rms_torque"], limit["rms_torque"] = tau_rms, p["tau_N"][:, None] * kf
    value["voltage"], limit["voltage"] = v_peak, np.ones((C, 3))
    value["motor_speed"] = speed
    limit["motor_speed"] = np.broadcast_to(np.where(np.isfinite(p["omega_max"]), p["omega_max"], p["omega_rec"])[:, None], (C, 3))
    value["winding_temperature"], limit["winding_temperature"] = w_max, np.broadcast_to(T_max, (C, 3))
    with np.errstate(divide="ignore", invalid="ignore"):
        value["inertia_ratio"] = features["inertia"][None, :] / (N**2 * p["J_m"])[:, None]
    limit["inertia_ratio"] = np.full((C, 3), options.max_inertia_ratio)
    value["gear_peak_torque"] = np.broadcast_to(features["tau_L_peak"], (C, 3))
    limit["gear_peak_torque"] = np.broadcast_to(p["tau_int_g"][:, None], (C, 3))
    value["gear_rms_torque"] = np.broadcast_to(features["tau_L_rms"], (C, 3))
    limit["gear_rms_torque"] = np.broadcast_to(p["tau_cont_g"][:, None], (C, 3))
    value["gear_input_speed"], limit["gear_input_speed"] = speed, np.broadcast_to(p["omega_in_g"][:, None], (C, 3))
    direct = ~np.isfinite(p["tau_int_g"]) & (p["tau_int_g"] > 0)      # +inf marks a direct drive
    for name in CHECKS:
        val, lim = np.asarray(value[name], float), np.asarray(limit[name], float)
        with np.errstate(divide="ignore", invalid="ignore"):
            if name == "winding_temperature":
                margin = (lim - val) / np.maximum(lim - Ta, 1e-9)
            else:
                margin = 1.0 - val / lim
        ok = _available(p, name)[:, None] & ~np.isnan(val) & ~np.isnan(lim)   # inf (runaway) fails
        status = np.where(val <= lim, PASS, FAIL).astype(np.int8)
        status = np.where(ok, status, SKIP).astype(np.int8)
        if name in _GEAR_CHECKS:
            status[direct] = NA
        if name == "inertia_ratio" and not math.isfinite(options.max_inertia_ratio):
            status[:] = NA
        margin = np.where(status >= SKIP, np.nan, margin)
        out[f"{name}.value"] = np.ascontiguousarray(val)
        out[f"{name}.limit"] = np.ascontiguousarray(lim)
        out[f"{name}.margin"] = margin
        out[f"{name}.status"] = status
    out["winding_max_C"] = w_max
    out["winding_mean_C"] = w_mean
    out["rating_temperature_C"] = T_r
    out["loss_mean_W"] = loss_mean
    return out


def _peak_abs(X: np.ndarray, coefficients: tuple, block: int = 512) -> list[np.ndarray]:
    """``max_k |X[k] . c|`` for every row c of each coefficient array, blocked over the samples.

    Parameters
    ----------
    X : ndarray, shape (N, k)
    coefficients : tuple of ndarray, each shape (C, k)

    Returns
    -------
    list of ndarray, shape (C,)
        NaN where a coefficient row has a NaN.
    """
    out = [np.full(len(c), -np.inf) for c in coefficients]
    cts = [np.ascontiguousarray(c.T) for c in coefficients]
    y = np.empty((block, max((len(c) for c in coefficients), default=0)))
    tmp = np.empty_like(y)
    # elementwise multiply-adds, not BLAS: the inner dimension is 4, so this is memory-bound work
    # that a BLAS thread pool only slows down on a busy machine (and results stay bit-identical
    # whatever the block and thread counts)
    for start in range(0, len(X), block):
        xb = X[start:start + block]
        nb = len(xb)
        for o, ct in zip(out, cts):
            yb, tb = y[:nb, :ct.shape[1]], tmp[:nb, :ct.shape[1]]
            np.multiply(xb[:, 0:1], ct[0], out=yb)
            for i in range(1, X.shape[1]):
                np.multiply(xb[:, i:i + 1], ct[i], out=tb)
                yb += tb
            np.maximum(o, yb.max(axis=0), out=o)
            np.maximum(o, -yb.min(axis=0), out=o)
    for o, c in zip(out, coefficients):
        o[np.isnan(c).any(axis=1)] = np.nan
    return out


def operating_points(load: JointLoad, cand: CandidateSet, c: int) -> tuple[np.ndarray, np.ndarray]:
    """Motor speed and torque of candidate ``c`` along the cycle, each of shape (N, 3).

    ``omega_m = N dtheta``; ``tau_m = (J_m + J_g) N ddtheta + tau_L / (N eta)`` where
    ``tau_L dtheta >= 0``, else ``+ tau_L eta / N`` (rad/s, N*m).
    """
    p = {k: float(v[c]) for k, v in cand.params.items()}
    N, eta = p["N"], p["eta"]
    gear = np.where(load.tau * load.dtheta >= 0.0, load.tau / (N * eta), load.tau * eta / N)
    return N * load.dtheta, (p["J_m"] + p["J_g"]) * N * load.ddtheta + gear


def candidate_losses(load: JointLoad, cand: CandidateSet, c: int, options: SizingOptions) -> np.ndarray:
    """Binned copper loss at 25 degC of candidate ``c`` on ``load``, shape (3, thermal_bins), W."""
    feats = _load_features(load, options)
    p = {k: v[c] for k, v in cand.params.items()}
    u = np.array([0.0, (p["J_m"] + p["J_g"]) * p["N"], 1.0 / (p["N"] * p["eta"]), p["eta"] / p["N"]])
    return p["R"] / p["k_t"] ** 2 * np.einsum("p,jbpq,q->jb", u, feats["Sb"], u) / feats["bin"]
