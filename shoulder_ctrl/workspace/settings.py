"""Settings of the workspace analysis: the problem's ``[workspace]`` table and the command line's options,
validated by one rule per setting."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError

#: [workspace] keys of a problem file (their one definition: the unknown-key message lists them)
WORKSPACE_KEYS = ("max_tilt", "torsion", "torsions", "resolution", "min_link_angle", "torsion_axis")
#: defaults: largest tilt, rad; torsion range, rad; tilt-angle cells of the grid
DEFAULT_MAX_TILT = math.pi / 6
DEFAULT_TORSION = (-math.pi / 6, math.pi / 6)
DEFAULT_RESOLUTION = 24
#: bounds of the resolution (tilt-angle cells; 2x as many tilt directions, as many torsions: 100 is 2e6 orientations)
MIN_RESOLUTION, MAX_RESOLUTION = 2, 100
#: the most torsion slices drawn as maps
MAX_SLICES = 6


@dataclass(frozen=True)
class WorkspaceSettings:
    """The orientation set and the clearance asked for.

    Attributes
    ----------
    max_tilt : float
        Largest tilt angle of the cone, rad, in (0, pi).
    torsion : (float, float)
        Torsion range (min, max), rad, within [-pi, pi]; min = max is one slice.
    torsions : tuple of float
        Torsions of the maps drawn (default: the range's ends and middle), rad.
    resolution : int
        Tilt-angle cells of the grid; 2 x as many tilt directions and as many torsions.
    min_link_angle : float
        Least angle allowed between links of different limbs, rad (0: no requirement).
    torsion_axis : ndarray, shape (3,)
        Unit torsion axis k (fixed frame, the platform's axis at home).
    """

    max_tilt: float = DEFAULT_MAX_TILT
    torsion: tuple = DEFAULT_TORSION
    torsions: tuple = ()
    resolution: int = DEFAULT_RESOLUTION
    min_link_angle: float = 0.0
    torsion_axis: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 1.0]))

    def summary(self) -> dict:
        """The settings as plain JSON values (rad)."""
        return {"max_tilt": self.max_tilt, "torsion": list(self.torsion), "torsions": list(self.torsions),
                "resolution": self.resolution, "min_link_angle": self.min_link_angle,
                "torsion_axis": [float(v) for v in self.torsion_axis]}


class _Bad(Exception):
    """A setting's broken rule (the message is built by the caller: a table key or an option)."""

    def __init__(self, rule: str, shown=None):
        super().__init__(rule)
        self.rule, self.shown = rule, shown


def _bounded(value, lo, hi, *, lo_open=False, hi_open=False, unit="rad") -> float:
    """``value`` as a float within its bounds, else :class:`_Bad`."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise _Bad("must be a finite number")
    ok_lo = value > lo if lo_open else value >= lo
    ok_hi = value < hi if hi_open else value <= hi
    if not (ok_lo and ok_hi):
        raise _Bad(f"must lie in {'(' if lo_open else '['}{lo:.6g}, {hi:.6g}{')' if hi_open else ']'}"
                   + (f" {unit}" if unit else ""), f"{value:g}" + (f" {unit}" if unit else ""))
    return float(value)


def _check(name: str, value):
    """Validate one setting (the same rule for a [workspace] key and for its command-line option); :class:`_Bad`."""
    pi = math.pi
    if name == "max_tilt":
        return _bounded(value, 0.0, pi, lo_open=True, hi_open=True)
    if name == "min_link_angle":
        return _bounded(value, 0.0, pi, hi_open=True)
    if name == "resolution":
        if isinstance(value, bool) or not isinstance(value, int) or not MIN_RESOLUTION <= value <= MAX_RESOLUTION:
            raise _Bad(f"must be an integer in [{MIN_RESOLUTION}, {MAX_RESOLUTION}]")
        return int(value)
    if name in ("torsion", "torsions", "torsion_axis"):
        if not isinstance(value, (list, tuple, np.ndarray)):
            raise _Bad("must be a list of numbers")
        vals = list(value)
        n = {"torsion": 2, "torsion_axis": 3}.get(name)
        if n is not None and len(vals) != n:
            raise _Bad(f"must hold {n} numbers, found {len(vals)}")
        if name == "torsions" and not 1 <= len(vals) <= MAX_SLICES:
            raise _Bad(f"must hold 1 to {MAX_SLICES} numbers, found {len(vals)}")
        lo, hi, unit = (-1e3, 1e3, "") if name == "torsion_axis" else (-pi, pi, "rad")
        out = []
        for i, v in enumerate(vals):
            try:
                out.append(_bounded(v, lo, hi, unit=unit))
            except _Bad as exc:
                raise _Bad(f"entry {i} {exc.rule}") from None
        if name == "torsion_axis":
            axis = np.array(out)
            if not np.linalg.norm(axis) > 1e-9:
                raise _Bad("must not be the zero vector")
            return axis / np.linalg.norm(axis)
        out = tuple(out)
        if name == "torsion" and not out[0] <= out[1]:
            raise _Bad("the minimum must not exceed the maximum", f"[{out[0]:g}, {out[1]:g}] rad")
        return out
    raise KeyError(name)


def check_setting(name: str, value):
    """Validate the setting ``name`` given directly (e.g. a command-line option): its value, else an
    InputError ``name = value: rule`` (one line)."""
    from ..config import _fmt
    try:
        return _check(name, value)
    except _Bad as exc:
        shown = exc.shown if exc.shown is not None else _fmt(list(value) if isinstance(value, (tuple, np.ndarray))
                                                            else value)
        raise InputError(f"{name} = {shown}: {exc.rule}") from None


def parse_angle_list(text: str, name: str = "torsions") -> list:
    """A comma-separated list of angles (rad), e.g. ``"-0.5,0,0.5"``; an InputError naming ``name`` else."""
    try:
        return [float(v) for v in str(text).split(",")]
    except ValueError:
        raise InputError(f"{name} = {str(text)[:80]!r}: must be numbers separated by commas (rad)") from None


def default_torsion_axis(mech) -> np.ndarray:
    """unit(sum_i V_i0), the platform's axis of symmetry at home (z if the sum vanishes), shape (3,)."""
    s = np.sum(np.asarray(mech.platform_axes, float), axis=0)
    return s / np.linalg.norm(s) if np.linalg.norm(s) > 1e-9 else np.array([0.0, 0.0, 1.0])


def workspace_settings(problem, **overrides) -> WorkspaceSettings:
    """The problem's ``[workspace]`` table (validated; unknown keys refused), then ``overrides`` (not None).

    Parameters
    ----------
    problem : Problem
    **overrides
        Any of :data:`WORKSPACE_KEYS` (e.g. from the command line); ``None`` keeps the table's value.

    Raises
    ------
    ProblemFileError
        A bad key or value in the table (file, key path, value and rule).
    InputError
        A bad override (named by its key, e.g. ``max_tilt = ...``).
    """
    from ..config import Node
    from ..errors import ProblemFileError
    values = {}
    raw = problem.raw.get("workspace")
    if raw is not None:
        if not isinstance(raw, dict):
            from ..config import _fmt
            raise ProblemFileError(f"{problem.path}: workspace = {_fmt(raw)}: must be a table")
        node = Node(raw, str(problem.path), "workspace")
        node.allow(*WORKSPACE_KEYS)
        for key in WORKSPACE_KEYS:
            if node.has(key):
                try:
                    values[key] = _check(key, node.data[key])
                except _Bad as exc:
                    raise node.error(key, node.data[key], exc.rule) from None
        node.ignore(*WORKSPACE_KEYS)
        node.finish(WORKSPACE_KEYS)
    for key, value in overrides.items():
        if key not in WORKSPACE_KEYS:
            raise TypeError(f"workspace_settings: unknown setting {key!r}")
        if value is not None:
            values[key] = check_setting(key, value)
    torsion = values.get("torsion", DEFAULT_TORSION)
    torsions = values.get("torsions") or tuple(dict.fromkeys((torsion[0], 0.5 * (torsion[0] + torsion[1]), torsion[1])))
    axis = values.get("torsion_axis")
    return WorkspaceSettings(values.get("max_tilt", DEFAULT_MAX_TILT), tuple(torsion), tuple(torsions),
                             values.get("resolution", DEFAULT_RESOLUTION), values.get("min_link_angle", 0.0),
                             default_torsion_axis(problem.mechanism) if axis is None else axis)
