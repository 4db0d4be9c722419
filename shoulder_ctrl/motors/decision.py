"""What a selection decides: voltage-variant groups, per-joint verdicts and the decision block.

A catalogue often lists one motor in several windings that differ only in nominal voltage
(maxon EC 45 flat 50 W at 18, 24, 36 and 48 V; Faulhaber 3274 G 012 ... 048 BP4). Those rows are
one *family*: same manufacturer and ``series``, each row a different ``nominal_voltage_V``.
:func:`variant_groups` gives each candidate its group (family x gearhead), so a ranking shows the
best variant once and lists the others beside it.

The verdicts judge the recommended drive of each joint against ``motor_margin`` of
:mod:`shoulder_ctrl.criteria`, on the ratio of rating to need of four checks:

========  ===========================  ================================================
name      check                        ratio
========  ===========================  ================================================
peak      ``peak_torque``              peak torque rating / peak motor torque
rms       ``rms_torque``               nominal (continuous) torque / RMS motor torque
thermal   ``winding_temperature``      allowed winding rise / computed rise over ambient
speed     ``motor_speed``              maximum motor speed / peak motor speed
========  ===========================  ================================================

Each ratio is ``1 / (1 - m)`` of the check's margin ``m`` (the fraction of the limit left), so a
ratio >= 1 is exactly a passing check. Nothing here draws or writes files.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..criteria import Verdict, judge, skipped
from .checks import NA, SKIP

#: verdict name -> (check, what the ratio compares)
MARGIN_CHECKS: dict[str, tuple[str, str]] = {
    "peak": ("peak_torque", "peak torque rating / peak motor torque"),
    "rms": ("rms_torque", "nominal torque / RMS motor torque"),
    "thermal": ("winding_temperature", "allowed winding rise / computed rise over ambient"),
    "speed": ("motor_speed", "maximum motor speed / peak motor speed"),
}


@dataclass(frozen=True)
class VariantGroups:
    """Voltage variants of one motor with one gearhead, grouped.

    Attributes
    ----------
    group : ndarray of int, shape (C,)
        Group index per candidate; candidates of one group differ only in the motor's nominal voltage.
    label : tuple of str, length C
        How a candidate is named as a variant, e.g. ``"24 V (651607)"``.
    """

    group: np.ndarray
    label: tuple


def _order_number(row) -> str:
    """The first order number of a catalogue row ('' when none)."""
    text = row.order_number.split(";")[0].split("(")[0].strip()
    return text


def variant_groups(catalog, cand) -> VariantGroups:
    """Group the candidates that differ only in the motor's nominal voltage.

    Parameters
    ----------
    catalog : Catalog
    cand : CandidateSet
        Candidates of ``catalog`` (``motor_index`` indexes ``catalog.motors``).

    Returns
    -------
    VariantGroups
        A motor without ``series``, or a family in which two rows share a voltage (not voltage
        variants), is a group of its own.
    """
    families: dict[tuple, list[int]] = {}
    for i, m in enumerate(catalog.motors):
        key = (m.manufacturer, m.series) if m.series.strip() else ("", m.id)
        families.setdefault(key, []).append(i)
    family_of = np.arange(len(catalog.motors))
    for members in families.values():
        volts = [catalog.motors[i].get("nominal_voltage_V") for i in members]
        if len(members) > 1 and all(math.isfinite(v) for v in volts) and len(set(volts)) == len(volts):
            family_of[members] = members[0]
    keys: dict[tuple, int] = {}
    group = np.array([keys.setdefault((int(family_of[m]), int(g)), len(keys))
                      for m, g in zip(cand.motor_index, cand.gear_index)], dtype=int)
    labels = []
    for c, m in enumerate(cand.motor_index):
        row = catalog.motors[int(m)]
        volts = row.get("nominal_voltage_V")
        name = _order_number(row) or row.id
        labels.append(f"{volts:g} V ({name})" if math.isfinite(volts) else name)
    return VariantGroups(group, tuple(labels))


def rating_ratio(margin: float) -> float:
    """Rating over need, ``1 / (1 - margin)``, from a check's margin (fraction of the limit left).

    ``inf`` when nothing is needed (margin 1), 0 for a runaway (margin ``-inf``), NaN when the
    check did not run.
    """
    m = float(margin)
    if math.isnan(m):
        return math.nan
    if m >= 1.0:
        return math.inf
    return 1.0 / (1.0 - m)


def rating_ratios(margin) -> np.ndarray:
    """:func:`rating_ratio` of every element of ``margin`` (array_like, shape (N,)): the same division, the
    same inf, 0 and NaN; shape (N,) float."""
    m = np.atleast_1d(np.asarray(margin, float))
    out = 1.0 / (1.0 - np.where(m >= 1.0, 0.0, m))
    out[m >= 1.0] = np.inf
    return out


def joint_verdicts(checks: dict, rankings, threshold: float) -> tuple:
    """The four margin verdicts of each joint's recommended drive.

    Parameters
    ----------
    checks : dict of ndarray, shape (C, 3)
        Worst case over the cycles (``<check>.margin`` and ``<check>.status``).
    rankings : sequence of 3 JointRanking
    threshold : float
        ``motor_margin``: the smallest acceptable rating / need ratio.

    Returns
    -------
    tuple of 3 tuples of Verdict
        Per joint, in the order of :data:`MARGIN_CHECKS` (named ``peak_margin``, ...). A joint
        without a feasible candidate fails every verdict, saying so.
    """
    out = []
    for j, r in enumerate(rankings):
        c = r.best
        verdicts = []
        for name, (chk, what) in MARGIN_CHECKS.items():
            rule = f">= {threshold:g} ({what}, joint {j + 1})"
            if c is None:
                verdicts.append(Verdict(f"{name}_margin", "fail", math.nan, threshold, rule,
                                        f"no feasible candidate at joint {j + 1} ({r.n_unverified} unverified, "
                                        f"{r.n_rejected} rejected)"))
                continue
            status = int(checks[f"{chk}.status"][c, j])
            if status in (NA, SKIP):
                verdicts.append(skipped(f"{name}_margin", f"{chk} check not applicable", threshold, rule))
                continue
            verdicts.append(judge(f"{name}_margin", rating_ratio(checks[f"{chk}.margin"][c, j]), threshold,
                                  higher_is_better=True, rule=rule))
        out.append(tuple(verdicts))
    return tuple(out)


def _finite(x) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None


def decision_entry(catalog, cand, checks: dict, c: int | None, j: int) -> dict:
    """The decision for joint ``j``: what to buy and how much room it leaves.

    Parameters
    ----------
    catalog : Catalog
    cand : CandidateSet
    checks : dict of ndarray, shape (C, 3)
    c : int or None
        The recommended candidate (None: no feasible one).
    j : int
        Joint, 0-based.

    Returns
    -------
    dict
        ``joint``, ``motor_id``, ``motor_name``, ``gearhead_id``, ``gearhead_name``, ``ratio``,
        ``mass_kg`` (None when unknown), ``cost`` and ``cost_currency`` (None when unknown),
        ``margins`` (``peak_margin``, ``rms_margin``, ``thermal_margin``, ``speed_margin``: rating /
        need, dimensionless; None when the check did not run); every value None without a candidate.
    """
    entry = {"joint": j + 1, "motor_id": None, "motor_name": None, "gearhead_id": None, "gearhead_name": None,
             "ratio": None, "mass_kg": None, "cost": None, "cost_currency": None,
             "margins": {f"{n}_margin": None for n in MARGIN_CHECKS}, "binding_check": None, "binding_margin": None}
    if c is None:
        return entry
    motor = catalog.motors[int(cand.motor_index[c])]
    g = int(cand.gear_index[c])
    gear = catalog.gearheads[g] if g >= 0 else None
    cost = _finite(cand.cost[c])
    currencies = {row.cost_currency for row in (motor, gear) if row is not None and math.isfinite(row.get("cost"))}
    entry.update({
        "motor_id": motor.id, "motor_name": " ".join(s for s in (motor.manufacturer, motor.series) if s) or motor.id,
        "gearhead_id": cand.gear_ids[c],
        "gearhead_name": ("direct drive" if gear is None else
                          " ".join(s for s in (gear.manufacturer, gear.series) if s) or gear.id),
        "ratio": float(cand.ratio[c]), "mass_kg": _finite(cand.mass[c]), "cost": cost,
        "cost_currency": (currencies.pop() or None) if cost is not None and len(currencies) == 1 else None,
        "margins": {f"{n}_margin": (None if int(checks[f"{chk}.status"][c, j]) in (NA, SKIP)
                                    else rating_ratio(checks[f"{chk}.margin"][c, j]))
                    for n, (chk, _) in MARGIN_CHECKS.items()},
    })
    entry["binding_check"], entry["binding_margin"] = binding(checks, c, j)
    return entry


def binding(checks: dict, c: int, j: int) -> tuple:
    """The check with the least rating / need of candidate ``c`` at joint ``j``, and that ratio
    (``(None, None)`` when no check ran)."""
    from .checks import CHECKS
    name, best = None, math.inf
    for chk in CHECKS:
        if int(checks[f"{chk}.status"][c, j]) in (NA, SKIP):
            continue
        r = rating_ratio(checks[f"{chk}.margin"][c, j])
        if name is None or r < best:
            name, best = chk, r
    return name, (None if name is None else best)


def objective_note(cand, objective: str) -> str:
    """One line when the objective needs a value some candidates lack ('' otherwise).

    E.g. ``"objective mass: mass unknown for 143 of 260 candidates; ranked by mass where known,
    then by margin"``.
    """
    if objective not in ("mass", "cost"):
        return ""
    values = cand.mass if objective == "mass" else cand.cost
    n = int((~np.isfinite(values)).sum())
    if not n:
        return ""
    return (f"objective {objective}: {objective} unknown for {n} of {len(cand)} candidates; "
            f"ranked by {objective} where known, then by margin")
