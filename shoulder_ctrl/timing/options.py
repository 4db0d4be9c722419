"""The planner's methods, the defaults of its options and the problem file's ``[timing]`` table."""

from __future__ import annotations

from ..errors import ProblemFileError

METHODS = ("topp", "casadi", "collocation", "ruckig")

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
}


def timing_options(problem) -> dict:
    """Options of the problem's ``[timing]`` table (validated; unknown keys rejected)."""
    from ..config import Node
    raw = problem.raw.get("timing")
    if raw is None:
        return {}
    if not isinstance(raw, dict):
        raise ProblemFileError(f"{problem.path}: timing = {raw!r}: must be a table")
    node = Node(raw, str(problem.path), "timing")
    out = {}
    if node.has("method"):
        out["method"] = node.str("method", choices=METHODS)
    for key in ("grid_points", "max_retime", "casadi_grid_points", "collocation_intervals"):
        if node.has(key):
            out[key] = node.int(key, ge=0 if key == "max_retime" else 3)
    for key, kw in (("check_rate", {"gt": 0}), ("tolerance", {"gt": 0, "lt": 0.1}),
                    ("torque_rate_weight", {"ge": 0}), ("ruckig_jerk_factor", {"gt": 0})):
        if node.has(key):
            out[key] = node.float(key, **kw)
    node.finish()
    return out

