"""A configuration's sizing checks on its own cycle: what the closed-loop selection
(:mod:`shoulder_ctrl.selection_loop`) judges the margins of a drive by, on the cycle planned with that drive."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from ..criteria import Verdict, criteria_for, judge


def own_cycle_margins(problem, reference, catalog, cand, indices, sizing, *, dt: float = 1e-3,
                      dwell: float = 0.0) -> tuple:
    """The sizing checks of each joint's candidate on the cycle it was planned with.

    Returns
    -------
    margins : tuple of 3 dict
        See :attr:`shoulder_ctrl.selection_loop.ClosedLoopCandidate.margins`.
    verdicts : list of Verdict
        The four margins per joint against ``criteria.motor_margin`` and ``own_cycle_checks`` (fails
        naming every failing check).
    own : OwnCycleSizing
        The sizing on that cycle and each joint's candidate in it (what the report's figures show of
        the pick).
    """
    from .checks import CHECKS, FAIL, NA, SKIP
    from .decision import MARGIN_CHECKS, rating_ratio
    from .loads import cycle_from_motion
    from .selection import select
    threshold = criteria_for(problem)["motor_margin"]
    uniq = sorted(set(int(c) for c in indices))
    sub = cand.take(np.array(uniq))
    cycle = cycle_from_motion(reference, "own cycle", dt=dt, dwell=dwell)
    res = select(problem, catalog, [cycle], sizing, cand=sub, workers=1)
    margins, verdicts = [], []
    for j, c in enumerate(indices):
        k = uniq.index(int(c))
        m: dict = {}
        for name, (chk, what) in MARGIN_CHECKS.items():
            st = int(res.checks[f"{chk}.status"][k, j])
            ratio = None if st in (NA, SKIP) else rating_ratio(res.checks[f"{chk}.margin"][k, j])
            m[f"{name}_margin"] = ratio
            if ratio is not None:
                verdicts.append(judge(f"{name}_margin", ratio, threshold, higher_is_better=True,
                                      rule=f">= {threshold:g} ({what}, joint {j + 1}, own cycle)"))
        bind, worst_ratio = "", math.inf
        for chk in CHECKS:
            if int(res.checks[f"{chk}.status"][k, j]) in (NA, SKIP):
                continue
            ratio = rating_ratio(res.checks[f"{chk}.margin"][k, j])
            if ratio < worst_ratio or not bind:
                bind, worst_ratio = chk, ratio
        m["binding_check"] = bind or None
        m["binding_margin"] = worst_ratio if bind else None
        margins.append(m)
        fails = [chk for chk in CHECKS if int(res.checks[f"{chk}.status"][k, j]) == FAIL]
        if fails:
            verdicts.append(Verdict("own_cycle_checks", "fail", float(len(fails)), 0.0,
                                    f"<= 0 failing sizing checks on the configuration's own cycle (joint {j + 1})",
                                    res.reason(k, j)))
    # the catalogue stays behind (a forked child ships this back; the figures need the candidates only)
    own = OwnCycleSizing(dataclasses.replace(res, catalog=None), tuple(uniq.index(int(c)) for c in indices))
    return tuple(margins), verdicts, own


@dataclass(frozen=True)
class OwnCycleSizing:
    """A configuration's sizing on its own cycle: ``result`` (a SelectionResult of the configuration's
    distinct candidates, its ``catalog`` None) and ``columns``, each joint's candidate index in it."""

    result: object
    columns: tuple
