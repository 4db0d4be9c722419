"""The one front of the timing methods: :func:`plan` reads the ``[timing]`` table and dispatches."""

from __future__ import annotations

from ..errors import InputError
from .convex import convex_topp
from .free_path import collocation
from .options import DEFAULTS, METHODS, timing_options
from .reachability import topp
from .result import TimingResult
from .ruckig_chain import ruckig_plan


def plan(problem, method: str | None = None, **options) -> TimingResult:
    """Time the problem's motion under its actuators' limits.

    Parameters
    ----------
    problem : Problem
        With a ``[path]`` table (and optionally ``[timing]`` with defaults for the options).
        Problems differing only in actuator limits share one compiled model (fast co-design).
    method : {"topp", "casadi", "collocation", "ruckig"}
        Default: the ``[timing]`` table's ``method``, else "topp".
    **options
        See :data:`DEFAULTS` and the method functions (:func:`topp`, :func:`convex_topp`,
        :func:`collocation`, :func:`ruckig_plan`).

    Returns
    -------
    TimingResult
        ``success`` is True only when the fine re-check holds.

    Raises
    ------
    InfeasibleError
        When no feasible timing exists (names the joint, s, posture, need and limit).
    InputError
        For an unknown method or option.
    """
    opts = timing_options(problem)
    method = method or opts.pop("method", "topp")
    opts.pop("method", None)
    unknown = set(options) - set(DEFAULTS) - {"path", "limits", "sd_start", "sd_end", "ipopt_options",
                                              "warm_start", "max_jerk", "zero_end_acceleration"}
    if unknown:
        raise InputError(f"plan: unknown option(s) {', '.join(sorted(unknown))} "
                         f"(known: {', '.join(sorted(DEFAULTS))})")
    opts.update(options)
    if method == "topp":
        return topp(problem, **opts)
    if method == "casadi":
        return convex_topp(problem, **opts)
    if method == "collocation":
        return collocation(problem, **opts)
    if method == "ruckig":
        return ruckig_plan(problem, **opts)
    raise InputError(f"method = {method!r}: must be one of {', '.join(METHODS)}")
