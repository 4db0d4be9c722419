"""The planner's methods, the defaults of its options and the problem file's ``[timing]`` table.

Drive limits in ``[timing]`` (imposed by ``method = "smooth"``, :mod:`.smooth`):

* ``torque_headroom``: fraction of max_torque the feed-forward may use, in (0, 1] (default 1);
* ``max_torque_rate``: |dtau/dt| per joint, N*m/s, > 0, a number or a 3-list (default none);
* ``max_jerk``: |dddtheta| per joint, rad/s^3, > 0, a number or a 3-list (default none);
* ``zero_end_acceleration`` (alias ``rest_to_rest_acceleration``): bool, zero path
  acceleration at both ends (default false).

Options of ``method = "ruckig"`` (:mod:`.ruckig_chain`): ``waypoints`` (int >= 2, samples of an
expression path, default 7), ``via_speed`` (in [0, 1], the fraction of the TOPP profile's velocity
at the waypoints, default 1), ``via_acceleration`` and ``segment_timing`` (bool, default true: the
profile's accelerations and times between waypoints).
"""

from __future__ import annotations

from ..config import MAX_GRID_POINTS
from ..errors import ProblemFileError

METHODS = ("topp", "casadi", "collocation", "ruckig", "smooth")

#: the ``[timing]`` keys of the drive limits; when any is set, :func:`plan` defaults to "smooth"
SMOOTH_KEYS = ("torque_headroom", "max_torque_rate", "max_jerk", "zero_end_acceleration")

#: defaults of the options of :func:`plan` (also the keys of a problem's ``[timing]`` table)
DEFAULTS = {
    "grid_points": 400,          # toppra grid (chosen by path curvature)
    "check_rate": 1000.0,        # Hz, fine re-check
    "tolerance": 1e-3,           # relative limit violation allowed by the fine re-check
    "max_retime": 8,             # re-timing passes before giving up
    "casadi_grid_points": 1500,  # grid of the convex transcription (uniform in s)
    "collocation_intervals": 100,
    "torque_rate_weight": 0.0,   # collocation regularisation, (N*m/s)^-2 s
    "ruckig_jerk_factor": 20.0,  # max jerk = factor * max acceleration, 1/s
    # ruckig chain (timing.ruckig_chain): waypoints of an expression path, via states from the TOPP profile
    "waypoints": 7,
    "via_speed": 1.0,            # via velocities = via_speed x the profile's
    "via_acceleration": True,    # via accelerations = the profile's (capped so ruckig can reach them)
    "segment_timing": True,      # each segment lasts at least the profile's time between its waypoints
}


def default_method(problem, options=()) -> str:
    """The method :func:`~shoulder_ctrl.timing.plan` uses when none is given: the ``[timing]`` table's
    ``method``, else ``"smooth"`` when a drive limit (:data:`SMOOTH_KEYS`) is set there or in
    ``options``, else ``"topp"``."""
    opts = timing_options(problem)
    drive = any(k in opts or k in options for k in SMOOTH_KEYS)
    return opts.get("method", "smooth" if drive else "topp")


#: every key of a problem's ``[timing]`` table (its one definition; messages list them all)
TIMING_KEYS = ("method", *DEFAULTS, *SMOOTH_KEYS, "rest_to_rest_acceleration")

#: the longest ramp a drive-limit key may impose, s: ``max_torque_rate`` must take the feed-forward's
#: torque budget (torque_headroom x max_torque) from zero to full within this, and ``max_jerk`` must
#: bring a joint from rest to max_speed within it (2 sqrt(max_speed / max_jerk)); a slower ramp
#: stretches the smooth plan over tens of seconds and its NLP runs for minutes to fail
MAX_RAMP_S = 10.0
#: the largest torque_rate_weight, (N*m/s)^-2 s, and ruckig_jerk_factor, 1/s (ruckig refuses more; its
#: least is 1 / MAX_RAMP_S: the jerk then takes MAX_RAMP_S to build the acceleration)
MAX_TORQUE_RATE_WEIGHT, MAX_RUCKIG_JERK_FACTOR = 1e3, 1e6


def timing_options(problem) -> dict:
    """Options of the problem's ``[timing]`` table (validated; unknown keys rejected).

    Raises
    ------
    ProblemFileError
        An unknown key (listing :data:`TIMING_KEYS`), a value out of its bounds, both
        ``zero_end_acceleration`` and ``rest_to_rest_acceleration``, or a drive limit whose ramp is
        longer than :data:`MAX_RAMP_S`.
    """
    from ..config import Node
    raw = problem.raw.get("timing")
    if raw is None:
        return {}
    if not isinstance(raw, dict):
        raise ProblemFileError(f"{problem.path}: timing = {_shown(raw)}: must be a table")
    node = Node(raw, str(problem.path), "timing")
    node.allow(*TIMING_KEYS)
    out = {}
    if node.has("method"):
        out["method"] = node.str("method", choices=METHODS)
    for key in ("grid_points", "max_retime", "casadi_grid_points", "collocation_intervals"):
        if node.has(key):
            out[key] = node.int(key, ge=0 if key == "max_retime" else 3, le=100 if key == "max_retime" else MAX_GRID_POINTS)
    if node.has("waypoints"):
        out["waypoints"] = node.int("waypoints", ge=2, le=1000)
    for key in ("via_acceleration", "segment_timing"):
        if node.has(key):
            out[key] = node.bool(key)
    for key, kw in (("check_rate", {"gt": 0, "le": 1e5}), ("tolerance", {"gt": 0, "lt": 0.1}),
                    ("torque_rate_weight", {"ge": 0, "le": MAX_TORQUE_RATE_WEIGHT}),
                    ("ruckig_jerk_factor", {"ge": 1.0 / MAX_RAMP_S, "le": MAX_RUCKIG_JERK_FACTOR}),
                    ("via_speed", {"ge": 0, "le": 1})):
        if node.has(key):
            out[key] = node.float(key, **kw)
    if node.has("torque_headroom"):
        out["torque_headroom"] = node.float("torque_headroom", gt=0, le=1)
    act = problem.mechanism.actuators
    budget = [out.get("torque_headroom", 1.0) * float(t) for t in act.max_torque]
    for key in ("max_torque_rate", "max_jerk"):
        if node.has(key):
            value = node.vector(key, 3, gt=0, le=1e9, broadcast=True)
            for j in range(3):
                ramp = (budget[j] / value[j] if key == "max_torque_rate" else
                        2.0 * (float(act.max_speed[j]) / value[j]) ** 0.5)
                if not ramp <= MAX_RAMP_S:
                    least = budget[j] / MAX_RAMP_S if key == "max_torque_rate" else 4 * float(act.max_speed[j]) / MAX_RAMP_S ** 2
                    what = (f"takes joint {j + 1}'s torque budget {budget[j]:.4g} N*m from zero to full"
                            if key == "max_torque_rate" else f"takes joint {j + 1} from rest to max_speed")
                    unit = "N*m/s" if key == "max_torque_rate" else "rad/s^3"
                    raise node.error(key, node.data[key], f"{what} in {ramp:.3g} s: must be >= "
                                     f"{least:.4g} {unit} (a ramp of at most {MAX_RAMP_S:g} s keeps the plan bounded)")
            out[key] = [float(v) for v in value]
    if node.has("zero_end_acceleration") and node.has("rest_to_rest_acceleration"):
        raise node.error("rest_to_rest_acceleration", node.data["rest_to_rest_acceleration"],
                         "is another name of zero_end_acceleration, which is also given: give one of them")
    for key in ("zero_end_acceleration", "rest_to_rest_acceleration"):
        if node.has(key):
            out["zero_end_acceleration"] = node.bool(key)
    node.finish(TIMING_KEYS)
    return out


def _shown(value) -> str:
    from ..config import _fmt
    return _fmt(value)
