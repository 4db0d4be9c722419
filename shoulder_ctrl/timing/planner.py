"""The one front of the timing methods: :func:`plan` reads the ``[timing]`` table and dispatches."""

from __future__ import annotations

from ..errors import InputError
from .convex import convex_topp
from .free_path import collocation
from .options import DEFAULTS, METHODS, SMOOTH_KEYS, default_method, timing_options
from .reachability import topp
from .result import TimingResult
from .ruckig_chain import ruckig_plan
from .smooth import smooth_topp


def plan(problem, method: str | None = None, **options) -> TimingResult:
    """Time the problem's motion under its actuators' limits.

    Parameters
    ----------
    problem : Problem
        With a ``[path]`` table (and optionally ``[timing]`` with defaults for the options).
        Problems differing only in actuator limits share one compiled model (fast co-design).
    method : {"topp", "casadi", "collocation", "ruckig", "smooth"}
        Default: the ``[timing]`` table's ``method``, else "smooth" when any drive limit
        (torque_headroom, max_torque_rate, max_jerk, zero_end_acceleration) is set there or in
        ``options``, else "topp". The drive-limit options only apply to "smooth".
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
    method = default_method(problem, options) if method is None else method   # "" is refused below
    opts.pop("method", None)
    unknown = set(options) - set(DEFAULTS) - set(SMOOTH_KEYS) - {"path", "limits", "sd_start", "sd_end",
                                                                  "ipopt_options", "warm_start"}
    if unknown:
        raise InputError(f"plan: unknown option(s) {', '.join(sorted(unknown))} "
                         f"(known: {', '.join(sorted(DEFAULTS))})")
    opts.update(options)
    rate = float(opts.get("check_rate", DEFAULTS["check_rate"]))
    if method == "smooth":
        return with_interpolation(problem, smooth_topp(problem, **opts), rate)
    for key in SMOOTH_KEYS:      # the drive limits apply to "smooth" only
        opts.pop(key, None)
    planners = {"topp": topp, "casadi": convex_topp, "collocation": collocation, "ruckig": ruckig_plan}
    if method in planners:
        return with_interpolation(problem, planners[method](problem, **opts), rate)
    raise InputError(f"method = {method!r}: must be one of {', '.join(METHODS)}")


def with_interpolation(problem, result: TimingResult, rate: float) -> TimingResult:
    """``result`` with its ``interpolation`` field: :func:`~.check.interpolation_check` of its
    trajectory sampled at ``rate`` Hz (the export rate), against its limits (unchanged without a
    trajectory)."""
    import dataclasses

    from .check import interpolation_check
    from .path_dynamics import model_for
    if result.trajectory is None or result.limits is None:
        return result
    return dataclasses.replace(result, interpolation=interpolation_check(model_for(problem), result.trajectory,
                                                                          result.limits, rate=rate))
