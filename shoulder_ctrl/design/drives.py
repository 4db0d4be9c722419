"""Drive mass and cost of a design by the full sizing (issue 23 item 1): the motor selection
(:func:`shoulder_ctrl.motors.selection.select`, every catalogue motor and gearhead, every check: the
ratings at the winding temperature, the thermal model, the voltage line, the inertia ratio) on the
design's task at the study's ``duration``, the lightest feasible drive per joint (the selection's own
ranking). It takes about 0.1-0.2 s per design, about 100 x one design's batched evaluation: the study's
objectives ``drive_mass`` and ``drive_cost`` use the batched quick sizing of :mod:`.quick_drives`
instead, and this one sizes the re-checked front's designs and the problem's own design (the check of
the quick picks with everything; docs/design.md).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np


def task_cycle(smp) -> object:
    """The design task as a :class:`~shoulder_ctrl.motors.loads.DutyCycle`: the samples' task (sigma in
    [0, 1], psi and its sigma-derivatives) at ``smp.duration``, trapezoid weights, no dwell.

    Parameters
    ----------
    smp : Samples
        :func:`~shoulder_ctrl.design.evaluate.samples` (the re-check's: the torques the front reports).
    """
    from ..motors.loads import DutyCycle
    from .quick_drives import task_weights
    D = float(smp.duration)
    sigma = np.asarray(smp.task_sigma, float)
    return DutyCycle("design task", sigma * D, task_weights(sigma, D), np.asarray(smp.task_psi, float), np.asarray(smp.task_d1) / D,
                     np.asarray(smp.task_d2) / (D * D), D)


def drive_sizing(problem, mechanism, cycle, catalog=None, cand=None, options=None) -> dict:
    """The lightest feasible drive per joint of ``mechanism`` (the problem's other tables) on ``cycle``
    (``options``: the sizing's :class:`~shoulder_ctrl.motors.options.SizingOptions`, default its defaults).

    Returns
    -------
    dict
        ``drive_mass_kg`` (the three drives, kg; None when a joint has no feasible drive), ``drive_cost``
        (None unless the catalogue prices every pick) and ``cost_currency``, ``drives`` (per joint motor,
        gearhead, ratio, mass_kg), ``load_peak_torque_Nm`` (the largest |tau| of the sizing's own inverse
        dynamics over the cycle: equals the design's ``peak_torque`` on the same samples), ``message``.
    """
    from ..motors.selection import select
    from ..parametric import bind, parameter_vector
    from .evaluate import _LOCK
    own = replace(problem, mechanism=mechanism)
    with _LOCK:
        # its model bound from the parametric one (no CasADi graph built per design: that was 3/4 of the time)
        own.__dict__["model"] = bind(parameter_vector(mechanism), mechanism)
        res = select(own, catalog, cycles=[cycle], options=options, cand=cand, workers=1)
    dec = res.decision()
    masses = [d.get("mass_kg") for d in dec]
    costs = [d.get("cost") for d in dec]
    currency = {d.get("cost_currency") for d in dec}
    ok = res.success and all(m is not None for m in masses)
    priced = ok and all(c is not None for c in costs) and len(currency) == 1
    return {"drive_mass_kg": float(sum(masses)) if ok else None,
            "drive_cost": float(sum(costs)) if priced else None,
            "cost_currency": currency.pop() if priced else None,
            "drives": [{"motor": d.get("motor_name"), "gearhead": d.get("gearhead_name"), "ratio": d.get("ratio"),
                        "mass_kg": d.get("mass_kg")} for d in dec],
            "load_peak_torque_Nm": float(np.abs(res.evaluations[0].load.tau).max()),
            "message": res.message}
