"""The problem file of the drive the main job verified (``deploy/problem_selected.toml``).

When the motor selection picks a drive, the plan, tune and simulate stages run the problem with that
drive at its joints (``shoulder_ctrl.selection_loop.problem_with_drives``), which the problem's own file
does not hold. :func:`selected_problem_text` writes the problem's tables as they are, with the drives
as a ``[[drives]]`` table per joint **by their numbers** (the schema of ``[drives]`` in
:mod:`shoulder_ctrl.problem`: every :class:`~shoulder_ctrl.drives.Drive` field the parser reads, the
problem's own joint friction already added to the gear friction, as the selection adds it) and
``[actuators]`` holding only ``coulomb_smoothing`` and ``max_acceleration`` (what a problem with
``[drives]`` may give there). Files the problem names are made absolute (a CSV motion), and
``[selection]`` is left out (the drive is chosen; the header says so). The deploy stage loads the
written file back and uses it for the scenarios only when it gives the same mechanism, limits and
sensing (:func:`shoulder_ctrl.export.deploy.file_reproduces`).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..toml_writer import toml_text

#: the Drive fields a ``[drives]`` table gives by numbers (``shoulder_ctrl.drives.NUMBER_KEYS`` and the
#: common keys), written when set (an infinite rating or a missing value is the parser's default)
DRIVE_NUMBER_FIELDS = ("motor_peak_torque", "motor_max_speed", "ratio", "efficiency", "rotor_inertia", "gear_inertia",
                       "motor_continuous_torque", "gear_peak_torque", "gear_continuous_torque", "gear_max_input_speed",
                       "torque_constant", "resistance", "nominal_voltage", "backlash", "viscous_friction",
                       "coulomb_friction", "supply_voltage", "counts_per_rev")
#: the problem's tables not written (the drive is chosen)
_DROPPED = ("drives", "selection", "actuators")


def drive_table(drive) -> dict:
    """One ``[[drives]]`` table of ``drive`` by its numbers (SI, see :mod:`shoulder_ctrl.drives`)."""
    out = {}
    for name in DRIVE_NUMBER_FIELDS:
        v = getattr(drive, name)
        if v is None or (isinstance(v, float) and math.isinf(v)):
            continue
        out[name] = float(v)
    out["encoder"] = drive.encoder
    return out


def _absolute_files(table: dict, base: Path) -> dict:
    """``table`` with a relative ``csv`` file made absolute (from the problem file's folder)."""
    out = dict(table)
    if isinstance(out.get("csv"), str) and not Path(out["csv"]).is_absolute():
        out["csv"] = str((base / out["csv"]).resolve())
    return out


def selected_problem_text(problem) -> str:
    """The problem file (TOML) of ``problem`` with its drives (``problem.drives``, 3) as ``[[drives]]``.

    Parameters
    ----------
    problem : Problem
        With ``drives`` (3 Drive) and ``raw`` (its file's tables).

    Returns
    -------
    str
    """
    raw = problem.raw
    base = Path(problem.path).resolve().parent
    ids = ", ".join(f"{d.motor_id or 'motor by numbers'} + {d.gearhead_id or 'gear by numbers'}" for d in problem.drives)
    header = [f"# The problem {Path(problem.path).name} with the drive the motor selection picked (shoulder-ctrl run):",
              f"# {ids} (joints 1-3), given by their numbers; the problem's joint friction is added to the gear",
              "# friction as the selection adds it. [selection] is left out: the drive is chosen."]
    for j, d in enumerate(problem.drives):
        for note in d.notes:
            header.append(f"# joint {j + 1}: {' '.join(str(note).split())}")
    data: dict = {}
    for key, value in raw.items():
        if key in _DROPPED:
            continue
        data[key] = _absolute_files(value, base) if key == "motion" and isinstance(value, dict) else value
    if "name" in data:
        data["name"] = f"{data['name']}_selected"
    act = problem.mechanism.actuators
    a = {"coulomb_smoothing": float(act.coulomb_smoothing)}
    if act.max_acceleration is not None:
        a["max_acceleration"] = np.asarray(act.max_acceleration, float).tolist()
    data["actuators"] = a
    data["drives"] = [drive_table(d) for d in problem.drives]
    return "\n".join(header) + "\n" + toml_text(data)
