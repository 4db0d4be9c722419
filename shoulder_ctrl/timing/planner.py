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
    if method == "smooth":
        return smooth_topp(problem, **opts)
    for key in SMOOTH_KEYS:      # the drive limits apply to "smooth" only
        opts.pop(key, None)
    if method == "topp":
        return topp(problem, **opts)
    if method == "casadi":
        return convex_topp(problem, **opts)
    if method == "collocation":
        return collocation(problem, **opts)
    if method == "ruckig":
        return ruckig_plan(problem, **opts)
    raise InputError(f"method = {method!r}: must be one of {', '.join(METHODS)}")
