"""The tuning stage's verdicts: each criterion of :mod:`shoulder_ctrl.criteria` judged on the tuning's own numbers.

:func:`tuning_verdicts` turns a :class:`~shoulder_ctrl.tuning.TuningResult` into a tuple of
:class:`~shoulder_ctrl.criteria.Verdict`:

* ``gain_margin_db``, ``phase_margin_deg``: the worst over the joints at the min / nominal / max
  effective inertia (dB, deg);
* ``least_damping``: the least damping ratio of the six slowest coupled closed-loop poles over
  every surveyed posture (dimensionless);
* ``max_pole_modulus``: the largest coupled closed-loop pole modulus over the postures;
* ``lqr_max_pole_modulus``: the same for the LQR's PD part run as PD + feedforward, when the
  LQR was designed (judged against ``max_pole_modulus``);
* ``bandwidth_agreement``: the worst relative gap ``|predicted - simulated| / simulated`` of the
  bandwidth rows of the nominal verification cases, when verified.

A figure that could not be computed (NaN) fails with the reason in ``detail``.
"""

from __future__ import annotations

import math

import numpy as np

from ..criteria import DEFAULT_CRITERIA, Verdict, judge
from .survey import dominant_pole_stats
from .target import _CASES


def _modulus_band(threshold: float) -> float:
    """Warn band for a pole modulus: 10 % of its margin ``1 - threshold`` to the unit circle, relative to the threshold."""
    return 0.1 * max(1.0 - threshold, 0.0) / max(threshold, 1e-12)


def _margin_verdict(result, name: str, attr: str, threshold: float, unit: str) -> Verdict:
    """Worst gain or phase margin over joints and inertia cases, with where it occurs."""
    figs = [(c, j, getattr(f, attr)) for c in _CASES for j, f in enumerate(result.robustness[c])]
    finite = [x for x in figs if math.isfinite(x[2])]
    rule = f">= {threshold:g} {unit} (worst over min/nominal/max inertia)"
    if len(finite) < len(figs):
        c, j, _ = next(x for x in figs if not math.isfinite(x[2]))
        return judge(name, math.nan, threshold, rule=rule,
                     detail=f"could not be computed: joint {j + 1} at {c} inertia has no crossover (unstable loop)")
    c, j, v = min(finite, key=lambda x: x[2])
    return judge(name, v, threshold, rule=rule, detail=f"joint {j + 1} at {c} inertia")


def _bandwidth_verdict(verification: dict, threshold: float) -> Verdict:
    """Worst |predicted - simulated| / simulated bandwidth over the nominal verification rows."""
    rule = f"<= {threshold:g} (|predicted - simulated| / simulated bandwidth, nominal cases)"
    rows = [r for r in verification.get("rows", [])
            if r["quantity"] == "bandwidth (Hz)" and r["condition"] == "nominal"]
    if not rows:
        why = verification.get("note") or "no bandwidth rows in the verification"
        return judge("bandwidth_agreement", math.nan, threshold, rule=rule, detail=f"could not be computed: {why}")
    worst, nan_rows = None, []
    for r in rows:
        p, src = r["predicted, linearised coupled"], "linearised coupled"
        if p is None or not np.isfinite(p):
            p, src = r["predicted, per-joint loop"], "per-joint loop"
        s = r["simulated"]
        if p is None or s is None or not (np.isfinite(p) and np.isfinite(s) and s > 0):
            nan_rows.append(f"{r['case']}, joint {r['joint']}")
            continue
        gap = abs(p - s) / s
        if worst is None or gap > worst[0]:
            worst = (gap, r, p, src)
    if worst is None:
        return judge("bandwidth_agreement", math.nan, threshold, rule=rule,
                     detail="could not be computed: no finite predicted and simulated bandwidth ("
                            + "; ".join(nan_rows) + ")")
    gap, r, p, src = worst
    detail = (f"{r['case']}, joint {r['joint']}: predicted ({src}) {p:.3g} Hz, simulated {r['simulated']:.3g} Hz")
    if nan_rows:
        detail += f"; not computable: {'; '.join(nan_rows)}"
    return judge("bandwidth_agreement", gap, threshold, rule=rule, detail=detail)


def tuning_verdicts(result, criteria: dict | None = None) -> tuple:
    """The tuning's verdicts (see the module docstring) against ``criteria``.

    Parameters
    ----------
    result : TuningResult
    criteria : dict, optional
        Thresholds by name (:func:`shoulder_ctrl.criteria.criteria_for`); default :data:`DEFAULT_CRITERIA`.

    Returns
    -------
    tuple of Verdict
    """
    c = dict(DEFAULT_CRITERIA)
    c.update(criteria or {})
    out = [_margin_verdict(result, "gain_margin_db", "gain_margin_db", c["gain_margin_db"], "dB"),
           _margin_verdict(result, "phase_margin_deg", "phase_margin_deg", c["phase_margin_deg"], "deg")]
    poles = np.asarray(result.coupled_poles)
    n = len(poles)
    if not n or not np.all(np.isfinite(poles)):
        why = "could not be computed: " + ("no surveyed posture" if not n else "non-finite coupled poles")
        out += [judge("least_damping", math.nan, c["least_damping"], detail=why),
                judge("max_pole_modulus", math.nan, c["max_pole_modulus"], detail=why)]
    else:
        ts = result.target.sample_time
        dom = dominant_pole_stats(poles, ts)
        idx = np.argsort(-np.abs(poles), axis=1)[:, :6]
        from .loop import pole_frequency
        zeta = pole_frequency(np.take_along_axis(poles, idx, axis=1), ts)[1].min(axis=1)
        k = int(np.argmin(zeta))
        rho = np.abs(poles).max(axis=1)
        kr = int(np.argmax(rho))
        out.append(judge("least_damping", dom["zeta_min"], c["least_damping"],
                         rule=f">= {c['least_damping']:g} (six slowest coupled poles, worst of {n} postures)",
                         detail=f"at psi = {np.round(result.survey.psi[k], 3).tolist()} rad"))
        out.append(judge("max_pole_modulus", dom["max_modulus"], c["max_pole_modulus"],
                         warn_band=_modulus_band(c["max_pole_modulus"]),
                         rule=f"<= {c['max_pole_modulus']:g} (coupled loop, worst of {n} postures)",
                         detail=f"at psi = {np.round(result.survey.psi[kr], 3).tolist()} rad"))
    if result.lqr is not None:
        figs = result.lqr.figures
        v = float(figs.get("lqr_pd", {}).get("max_pole_modulus", math.nan))
        full = float(figs.get("lqr_state", {}).get("max_pole_modulus", math.nan))
        detail = f"full-state LQR (not runnable as PD + ff) {full:.4g}" if math.isfinite(full) else ""
        if not math.isfinite(v):
            detail = "could not be computed: the LQR comparison has no pole modulus for its PD part"
        out.append(judge("lqr_max_pole_modulus", v, c["max_pole_modulus"], higher_is_better=False,
                         warn_band=_modulus_band(c["max_pole_modulus"]),
                         rule=f"<= {c['max_pole_modulus']:g} (LQR's Kp, Kd run as PD + feedforward, worst posture)",
                         detail=detail))
    if result.verification is not None:
        out.append(_bandwidth_verdict(result.verification, c["bandwidth_agreement"]))
    return tuple(out)


def judged(result, criteria: dict | None = None):
    """A copy of ``result`` with its verdicts recomputed and ``success`` / ``message`` following them.

    ``success`` is the design's own check (stable loops, positive margins) and no failing verdict;
    the message names every failing criterion with its value and threshold.
    """
    from dataclasses import replace
    criteria = result.criteria if criteria is None else criteria
    verdicts = tuning_verdicts(result, criteria)
    failed = [v for v in verdicts if v.status == "fail"]
    success = result.design_success and not failed
    message = result.design_message
    if failed:
        message = ("criteria failed: " + "; ".join(
            f"{v.name} = {'n/a' if not math.isfinite(v.value) else f'{v.value:.4g}'} ({v.rule})" for v in failed)
            + f". Design: {message}")
    return replace(result, verdicts=verdicts, success=success, message=message, criteria=dict(criteria))
