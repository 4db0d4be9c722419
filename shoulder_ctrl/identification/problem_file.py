"""The identified parameters as a problem file (TOML text) that every command accepts.

The problem's own tables are kept (mechanism, gravity, motion, path, timing, sensors, criteria,
workspace, selection) and its mass model replaced by rigid bodies, one per limb
(``[[mass_model.frame_link]]``, ``[[mass_model.connecting_link]]``, ``[mass_model.platform]``: mass,
mass centre and inertia about the mass centre in the body frames of docs/model.md), the payload folded
into the platform (the two move as one, only their sum is identifiable). The friction and the rotor
inertia go into ``[actuators]`` with the problem's limits; a ``[drives]`` table is replaced by the
``[actuators]`` it resolves to (its efficiency, backlash and voltage envelope are not carried over: the
header says so). Files the problem names are not copied: a CSV motion is written inline as a table, and
[selection]'s own catalogue and CSV duty cycles are left out (the header says so).
"""

from __future__ import annotations


import numpy as np

from ..parametric import INERTIAL
from ..toml_writer import toml_text

_ACTUATOR_FIELDS = ("max_torque", "max_speed", "rotor_inertia", "gear_ratio", "viscous_friction", "coulomb_friction")
#: the problem's tables written as they are
_KEPT = ("mechanism", "motion", "path", "timing", "sensors", "criteria", "workspace", "selection")


def _body(q) -> dict:
    """{mass, com, inertia about the mass centre} of one body's 10 parameters (m, h, I_O)."""
    q = np.asarray(q, float)
    m = float(q[0])
    c = q[1:4] / m
    I_O = np.array([[q[4], q[7], q[8]], [q[7], q[5], q[9]], [q[8], q[9], q[6]]])
    I_C = I_O - m * (c @ c * np.eye(3) - np.outer(c, c))
    I_C = 0.5 * (I_C + I_C.T)
    return {"mass": m, "com": c.tolist(), "inertia": I_C.tolist()}


def identified_problem(problem, pi, *, note: str = "") -> tuple[dict, list]:
    """The identified problem as a dict and the header's lines.

    Parameters
    ----------
    problem : Problem
        The nominal problem.
    pi : ndarray (89,)
        Physically consistent standard parameters (payload zeros).
    note : str
        A line for the header (where the parameters come from).
    """
    pi = np.asarray(pi, float).reshape(INERTIAL.stop - INERTIAL.start)
    raw = problem.raw
    header = [f"Identified from the problem {problem.path} by shoulder-ctrl identify." + (f" {note}" if note else ""),
              "Mass model: the physically consistent estimate, rigid bodies per limb (docs/identification.md)."]
    out = {"name": f"{problem.name}_identified",
           "description": f"{problem.description or problem.name}: identified parameters"}
    out["gravity"] = list(map(float, problem.mechanism.gravity))
    q = pi[:80].copy()
    q[60:70] += q[70:80]
    if problem.mechanism.payload is not None:
        header.append("The payload is folded into the platform (one rigid body: they move as one).")
    mass_model = {"kind": "rigid",
                  "frame_link": [_body(q[10 * k:10 * k + 10]) for k in range(3)],
                  "connecting_link": [_body(q[10 * k:10 * k + 10]) for k in range(3, 6)],
                  "platform": _body(q[60:70])}
    act = problem.mechanism.actuators
    a = {}
    for f in _ACTUATOR_FIELDS:
        a[f] = np.asarray(getattr(act, f), float).tolist()
    N = np.asarray(act.gear_ratio, float)
    a["rotor_inertia"] = (np.maximum(pi[80:83], 0.0) / N ** 2).tolist()
    a["viscous_friction"] = np.maximum(pi[83:86], 0.0).tolist()
    a["coulomb_friction"] = np.maximum(pi[86:89], 0.0).tolist()
    a["coulomb_smoothing"] = float(act.coulomb_smoothing)
    if act.max_acceleration is not None:
        a["max_acceleration"] = np.asarray(act.max_acceleration, float).tolist()
    if act.no_load_speed is not None:
        a["no_load_speed"] = np.asarray(act.no_load_speed, float).tolist()
    if getattr(problem, "drives_given", False):
        header.append("[drives] is replaced by the [actuators] it resolves to: its efficiency, backlash and "
                      "voltage envelope are not carried over.")
    for key in ("mechanism",):
        out[key] = raw[key]
    out["mass_model"] = mass_model
    out["actuators"] = a
    for key in _KEPT[1:]:
        if key not in raw:
            continue
        table = dict(raw[key])
        if key == "motion" and "csv" in table and problem.motion is not None and problem.motion.table is not None:
            tab = problem.motion.table
            table = {"kind": "table", "t": tab[:, 0].tolist(), "alpha": tab[:, 1].tolist(),
                     "beta": tab[:, 2].tolist(), "gamma": tab[:, 3].tolist()}
            if "duration" in raw[key]:
                table["duration"] = raw[key]["duration"]
            header.append(f"[motion] csv = {raw[key]['csv']!r} is written inline.")
        if key == "sensors" and getattr(problem, "drives_given", False):
            table["counts_per_rev"] = [float(c) for c in problem.sensing.counts_per_rev]
        if key == "selection":
            from ..motors.study import SHIPPED_CATALOG
            if "catalog" in table and table["catalog"] != SHIPPED_CATALOG:
                header.append(f"[selection] catalog = {table.pop('catalog')!r} is left out (not copied).")
            if isinstance(table.get("cycles"), list):
                kept = [c for c in table["cycles"] if not str(c).strip().lower().endswith(".csv")]
                if len(kept) != len(table["cycles"]):
                    header.append("[selection] CSV duty cycles are left out (not copied).")
                table["cycles"] = kept
                if not kept:
                    table.pop("cycles")
        out[key] = table
    if getattr(problem, "drives_given", False) and "sensors" not in raw:
        out["sensors"] = {"counts_per_rev": [float(c) for c in problem.sensing.counts_per_rev]}
    return out, header


def identified_problem_text(problem, pi, *, note: str = "") -> str:
    """:func:`identified_problem` as TOML text (comment header first)."""
    data, header = identified_problem(problem, pi, note=note)
    return "".join(f"# {line}\n" for line in header) + toml_text(data)
