"""``[design.variables]`` of the free-axes family (``[design] family = "free"``, :mod:`.free_family`).

Per-limb keys (``alpha1``, ``alpha2``, ``u_tilt``, ``u_turn``, ``v_tilt``, ``v_turn``, rad): a number (fixed,
every limb), ``[lower, upper]`` (optimised, the same bounds for every limb: three variables) or a list of
three entries, limb 1 to 3, each a number or ``[lower, upper]``. The reference's ``base_cone``,
``platform_cone``, ``twist`` (rad): a number (fixed). ``frame_radius``, ``connecting_radius`` (m),
``linear_density`` (kg/m): a number or ``[lower, upper]``, one value for every limb. Defaults: the problem's
link angles per limb, tilts and turns 0, the reference the problem's symmetric geometry, the arcs' defaults.
"""

from __future__ import annotations

import math

from .free_family import MAX_TILT, PER_LIMB, REFERENCE, SHARED

FREE_KEYS = PER_LIMB + REFERENCE + SHARED
_UNIT = {k: ("m" if "radius" in k else "kg/m" if k == "linear_density" else "rad") for k in FREE_KEYS}


def _bounds(name: str):
    from .settings import VARIABLE_BOUNDS
    if name in ("u_tilt", "u_turn", "v_tilt", "v_turn"):
        return -MAX_TILT, MAX_TILT
    return VARIABLE_BOUNDS[name]


def _entry(node, name, key, v, *, free_ok: bool):
    """A number or (lo, hi) ``v`` of variable ``name`` (``key``: its key path in a message)."""
    lo, hi = _bounds(name)
    unit = _UNIT[name]
    shown = v
    rule = (f"must be a number ({unit}, fixed)" + (f" or [lower, upper] ({unit}, optimised)" if free_ok else "")
            + (", or three of them (limb 1 to 3)" if key in PER_LIMB else ""))
    vals = v if isinstance(v, list) else [v]
    if (isinstance(v, list) and (len(v) != 2 or not free_ok)) or any(
            isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x) for x in vals):
        raise node.error(key, shown, rule)
    for x in vals:
        if not lo <= x <= hi:
            raise node.error(key, shown, f"must lie in [{lo:.6g}, {hi:.6g}] {unit}")
    if len(vals) == 2:
        if not vals[0] < vals[1]:
            raise node.error(key, shown, "the lower bound must be below the upper bound")
        return float(vals[0]), float(vals[1])
    return float(vals[0])


def free_variables(node, problem, defaults: dict) -> dict:
    """The free family's variables (every one of ``free_family.FREE_VARIABLES``: a float, fixed, or a
    (lower, upper) pair) from the table ``node`` (module docstring); ``defaults``: the symmetric family's
    (``settings.design_defaults``)."""
    node.allow(*FREE_KEYS, what="variable of the free family")
    pairs = problem.mechanism.link_angle_pairs
    out = {}
    for key in PER_LIMB:
        if not node.has(key):
            col = {"alpha1": 0, "alpha2": 1}.get(key)
            vals = [0.0] * 3 if col is None else [float(pairs[i, col]) for i in range(3)]
        else:
            v = node.data[key]
            if isinstance(v, list) and len(v) == 3:
                vals = [_entry(node, key, f"{key}[{i}]", x, free_ok=True) for i, x in enumerate(v)]
            else:
                vals = [_entry(node, key, key, v, free_ok=True)] * 3
            node.ignore(key)
        out |= {f"{key}_{i + 1}": vals[i] for i in range(3)}
    for key in REFERENCE + SHARED:
        if node.has(key):
            out[key] = _entry(node, key, key, node.data[key], free_ok=key in SHARED)
            node.ignore(key)
        elif defaults.get(key) is None:
            raise node.missing(key, "the reference of the free family: the problem's mechanism is not a symmetric "
                                    "design, give its value")
        else:
            out[key] = float(defaults[key])
    node.finish(FREE_KEYS)
    return out
