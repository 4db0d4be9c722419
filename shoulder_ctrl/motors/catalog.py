"""The motor and gearhead catalogue: validated rows, and every motor x gearhead candidate.

:func:`load_catalog` reads a TOML catalogue (``[[motor]]`` and ``[[gearhead]]`` rows with the
datasheet numbers in SI units, each naming its source) and validates every key, bound and
relation; :func:`candidates` pairs every motor with every gearhead (and with none, a direct
drive) as parameter arrays of shape (C,): the datasheet value, else the row's stated assumption for
an unpublished key, else NaN.
"""

from __future__ import annotations

import difflib
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

from ..config import Node, read_toml
from ..errors import InputError, ProblemFileError
from .options import COPPER_COEFFICIENT, REFERENCE_TEMPERATURE_C

#: the catalogue shipped with the package
DEFAULT_CATALOG = Path(__file__).resolve().parents[1] / "data" / "catalog.toml"

# ---------------------------------------------------------------------------------------------
# catalogue schema
# ---------------------------------------------------------------------------------------------
_POS = {"gt": 0.0}
#: numeric motor keys: key -> bounds
MOTOR_NUMBERS: dict[str, dict] = {
    "nominal_voltage_V": _POS, "nominal_power_W": _POS, "max_output_power_W": _POS,
    "no_load_speed_rad_s": _POS, "nominal_speed_rad_s": _POS, "max_speed_rad_s": _POS,
    "max_recommended_speed_rad_s": _POS,
    "nominal_torque_Nm": _POS, "nominal_current_A": _POS, "stall_torque_Nm": _POS,
    "peak_torque_Nm": _POS, "max_continuous_torque_Rth2_reduced_Nm": _POS,
    "max_continuous_current_Rth2_reduced_A": _POS,
    "terminal_resistance_ohm": _POS, "terminal_inductance_H": _POS, "torque_constant_Nm_A": _POS,
    "speed_constant_rad_s_V": _POS, "no_load_current_A": _POS, "rotor_inertia_kgm2": _POS,
    "thermal_resistance_winding_housing_K_W": _POS, "thermal_resistance_housing_ambient_K_W": _POS,
    "thermal_time_constant_winding_s": _POS, "thermal_time_constant_motor_s": _POS,
    "max_winding_temperature_C": {"gt": 25.0, "le": 400.0},   # above room temperature, below any insulation class
    "mass_kg": _POS, "cost": {"ge": 0.0},
}
#: numeric gearhead keys: key -> bounds
GEAR_NUMBERS: dict[str, dict] = {
    "ratio": {"ge": 1.0}, "efficiency": {"gt": 0.0, "le": 1.0},
    "max_continuous_torque_Nm": _POS, "max_intermittent_torque_Nm": _POS,
    "momentary_peak_torque_Nm": _POS, "nominal_input_speed_rad_s": _POS,
    "max_input_speed_rad_s": _POS, "inertia_kgm2": _POS, "mass_kg": _POS,
    "backlash_rad": {"ge": 0.0}, "stages": {"gt": 0.0}, "cost": {"ge": 0.0},
    "starting_torque_input_Nm": _POS,
}
#: what a complete row must give (or list in ``unpublished`` with an assumption): the inputs of the
#: sizing checks and of the drive model, mass and cost
MOTOR_REQUIRED = ("nominal_voltage_V", "no_load_speed_rad_s", "nominal_torque_Nm", "stall_torque_Nm",
                  "peak_torque_Nm", "max_speed_rad_s", "terminal_resistance_ohm", "torque_constant_Nm_A",
                  "speed_constant_rad_s_V", "rotor_inertia_kgm2", "thermal_resistance_winding_housing_K_W",
                  "thermal_resistance_housing_ambient_K_W", "thermal_time_constant_winding_s",
                  "thermal_time_constant_motor_s", "max_winding_temperature_C", "mass_kg", "cost")
GEAR_REQUIRED = ("ratio", "efficiency", "max_continuous_torque_Nm", "max_intermittent_torque_Nm",
                 "max_input_speed_rad_s", "inertia_kgm2", "backlash_rad", "mass_kg", "cost")
#: assumption rules a row may state for an unpublished key: key -> {rule: (keys it needs, what it does)};
#: any numeric key may instead state ``value = <number>`` (checked against the key's bounds)
ASSUMPTION_RULES: dict[str, dict[str, tuple[tuple[str, ...], str]]] = {
    "peak_torque_Nm": {"stall_torque": (("stall_torque_Nm",),
                                        "the peak torque is checked against the stall torque at the winding temperature "
                                        "(the end of the speed-torque line); how long an overload may last is left to "
                                        "the thermal model")},
    "nominal_torque_Nm": {"thermal_limit": (
        ("torque_constant_Nm_A", "terminal_resistance_ohm", "thermal_resistance_winding_housing_K_W",
         "thermal_resistance_housing_ambient_K_W", "max_winding_temperature_C"),
        "the continuous torque is k_t sqrt((T_max - 25 degC) / ((R_th1 + R_th2) R(T_max))), the copper-loss current "
        "that holds the winding at its limit at 25 degC ambient (iron and friction losses neglected)")},
    "max_speed_rad_s": {
        "max_recommended_speed": (("max_recommended_speed_rad_s",),
                                  "the motor speed is checked against the recommended maximum speed"),
        "no_load_speed": (("no_load_speed_rad_s",),
                          "the motor speed is checked against the no-load speed at the nominal voltage")},
    "mass_kg": {"unknown": ((), "the mass is unknown: ranked after candidates of known mass, reported as unknown")},
    "cost": {"unknown": ((), "the cost is unknown: ranked after candidates of known cost, reported as unknown")},
}
_REQUIRED_TEXT = ("id", "manufacturer", "source")
_OPTIONAL_TEXT = ("series", "order_number", "type", "source_values", "notes", "cost_currency")
_GEAR_BOOLS = ("backlash_is_upper_bound",)


@dataclass(frozen=True)
class CatalogRow:
    """One catalogue row: text fields and datasheet numbers (a missing key is absent).

    Attributes
    ----------
    id, manufacturer, series, order_number, source, type : str
    values : dict
        Datasheet numbers by key (SI units, names as in :data:`MOTOR_NUMBERS` or
        :data:`GEAR_NUMBERS`).
    notes : str
    cost_currency : str
        Currency of the ``cost`` value (e.g. ``"EUR"``), '' when not given.
    unpublished : tuple of str
        Keys no public source gives a value for (see ``assumed``).
    assumed : dict
        For each unpublished key, the assumption the checks make: ``{"value": x, "why": ...}`` or
        ``{"rule": name, "why": ...}`` (rules in :data:`ASSUMPTION_RULES`).
    """

    id: str
    manufacturer: str
    source: str
    values: dict
    series: str = ""
    order_number: str = ""
    type: str = ""
    notes: str = ""
    cost_currency: str = ""
    unpublished: tuple = ()
    assumed: dict = field(default_factory=dict)

    def get(self, key: str) -> float:
        """The value of ``key``, or NaN when the datasheet gives none."""
        return float(self.values.get(key, math.nan))

    def value_or_assumed(self, key: str) -> float:
        """The datasheet value of ``key``, else the assumed value (a rule: derived), else NaN."""
        if key in self.values:
            return float(self.values[key])
        a = self.assumed.get(key)
        if a is None:
            return math.nan
        if "value" in a:
            return float(a["value"])
        return _apply_rule(self, key, a["rule"])


class MotorSpec(CatalogRow):
    """One ``[[motor]]`` row (keys as in :data:`MOTOR_NUMBERS`)."""


class GearheadSpec(CatalogRow):
    """One ``[[gearhead]]`` row (keys as in :data:`GEAR_NUMBERS`)."""


@dataclass(frozen=True)
class Catalog:
    """A validated catalogue of motors and gearheads.

    Attributes
    ----------
    motors : tuple of MotorSpec
    gearheads : tuple of GearheadSpec
    path : str
        The file it was read from.
    name : str
    complete : bool
        The catalogue declares ``complete = true``: every row gives each value of
        :data:`MOTOR_REQUIRED` / :data:`GEAR_REQUIRED` or lists it in ``unpublished`` with an
        assumption (validated at load).
    """

    motors: tuple
    gearheads: tuple
    path: str = ""
    name: str = ""
    complete: bool = False

    def motor(self, motor_id: str) -> MotorSpec:
        for m in self.motors:
            if m.id == motor_id:
                return m
        raise InputError(f"motor {motor_id!r}: not in the catalogue {self.path}")

    def gearhead(self, gear_id: str) -> GearheadSpec:
        for g in self.gearheads:
            if g.id == gear_id:
                return g
        raise InputError(f"gearhead {gear_id!r}: not in the catalogue {self.path}")


def _check_known(node: Node, allowed: Sequence[str], what: str) -> None:
    """Refuse a key not in ``allowed`` (listing them all, with the nearest; ``what`` is the row's kind)."""
    node.allow(*allowed, what=what)


def _apply_rule(row: "CatalogRow", key: str, rule: str) -> float:
    """The value an assumption rule gives ``key`` of ``row`` (NaN: the check's own fallback applies)."""
    v = {**{k: a["value"] for k, a in row.assumed.items() if "value" in a}, **row.values}
    if rule == "thermal_limit":
        T = v["max_winding_temperature_C"]
        R_T = v["terminal_resistance_ohm"] * (1.0 + COPPER_COEFFICIENT * (T - REFERENCE_TEMPERATURE_C))
        R_th = v["thermal_resistance_winding_housing_K_W"] + v["thermal_resistance_housing_ambient_K_W"]
        return v["torque_constant_Nm_A"] * math.sqrt((T - REFERENCE_TEMPERATURE_C) / (R_th * R_T))
    if rule == "max_recommended_speed":
        return float(v["max_recommended_speed_rad_s"])
    if rule == "no_load_speed":
        return float(v["no_load_speed_rad_s"])
    return math.nan          # "stall_torque" (the check falls back to the stall torque), "unknown"


def _assumptions(node: Node, numbers: dict[str, dict], required: Sequence[str], values: dict,
                 complete: bool) -> tuple[tuple, dict]:
    """``unpublished`` and ``assumed`` of a row, validated; with ``complete``, every required key is
    either given or unpublished with an assumption."""
    unpublished = node.strings("unpublished", default=[])
    assumed_node = node.table("assumed", None)
    for i, key in enumerate(unpublished):
        where = f"unpublished[{i}]"
        if key not in numbers:
            close = difflib.get_close_matches(key, list(numbers), n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise node.error(where, key, f"must name a numeric key of the row{hint}")
        if key in values:
            raise node.error(where, key, f"is given a value in the same row ({key} = {values[key]:g}): "
                                         "a key is either published or unpublished")
        if unpublished.count(key) > 1:
            raise node.error(where, key, "is listed twice")
    assumed: dict = {}
    if assumed_node is not None:
        for key in assumed_node.keys():
            if key not in unpublished:
                raise assumed_node.error(key, assumed_node.data[key],
                                         f"an assumption is only for a key listed in unpublished {unpublished}")
            a = assumed_node.table(key)
            a.allow("value", "rule", "why")
            why = a.str("why")
            if not why.strip():
                raise a.error("why", why, "must say why the value is assumed and where it comes from")
            if a.has("value") and a.has("rule"):
                raise a.error("rule", a.data["rule"], "give either value = <number> or rule = <name>, not both")
            if not a.has("value") and not a.has("rule"):
                raise a.missing("value", "give value = <number> or rule = <name>")
            if a.has("value"):
                assumed[key] = {"value": a.float("value", **numbers[key]), "why": why}
            else:
                rules = ASSUMPTION_RULES.get(key, {})
                if not rules:
                    raise a.error("rule", a.data["rule"], f"{key} has no assumption rules: give value = <number>")
                rule = a.str("rule", choices=tuple(rules))
                for need in rules[rule][0]:
                    given = assumed_node.data.get(need)
                    if need not in values and not (isinstance(given, dict) and "value" in given):
                        raise a.error("rule", rule, f"needs {need} in the row (a value or an assumed value)")
                assumed[key] = {"rule": rule, "why": why}
            a.finish()
        assumed_node.finish()
    for i, key in enumerate(unpublished):
        if key not in assumed:
            raise node.error(f"unpublished[{i}]", key, f"needs an assumption: assumed.{key} = "
                             "{ value = <number>, why = \"...\" } or { rule = <name>, why = \"...\" }")
    if complete:
        for key in required:
            if key not in values and key not in unpublished:
                raise node.missing(key, "a complete catalogue row gives every value the checks and the drive model "
                                   "need, or lists it in unpublished with an assumption")
    return tuple(unpublished), assumed


def _row(node: Node, numbers: dict[str, dict], kind: str, cls, complete: bool = False):
    allowed = [*_REQUIRED_TEXT, *_OPTIONAL_TEXT, *numbers, *(_GEAR_BOOLS if kind == "gearhead" else ()),
               "unpublished", "assumed"]
    _check_known(node, allowed, kind)
    text = {}
    for key in _REQUIRED_TEXT:
        value = node.str(key)
        if not value.strip():
            raise node.error(key, value, "must not be empty")
        text[key] = value
    for key in _OPTIONAL_TEXT:
        text[key] = node.str(key, "", allow_empty=True)
    for key, value in text.items():      # shown in tables on the terminal and in the report
        if len(value) > 2000 or any(not ch.isprintable() for ch in value):
            raise node.error(key, value, "must be at most 2000 printable characters (no control characters)")
    values = {}
    for key, bounds in numbers.items():
        v = node.float(key, None, **bounds)
        if v is not None:
            values[key] = v
    if kind == "gearhead":
        for key in _GEAR_BOOLS:
            node.bool(key, False)
    unpublished, assumed = _assumptions(node, numbers, MOTOR_REQUIRED if kind == "motor" else GEAR_REQUIRED,
                                        values, complete)
    node.finish()
    _consistency(node, {**{k: a["value"] for k, a in assumed.items() if "value" in a}, **values}, kind)
    return cls(id=text["id"], manufacturer=text["manufacturer"], source=text["source"], values=values,
               series=text["series"], order_number=text["order_number"], type=text["type"],
               notes=text["notes"], cost_currency=text["cost_currency"], unpublished=unpublished, assumed=assumed)


def _consistency(node: Node, v: dict, kind: str) -> None:
    """Relations every real datasheet satisfies (a typo in a unit usually breaks one)."""
    pairs = [("nominal_torque_Nm", "stall_torque_Nm", "nominal (continuous) torque must be below the stall torque"),
             ("nominal_speed_rad_s", "no_load_speed_rad_s", "nominal speed must be below the no-load speed"),
             ("nominal_torque_Nm", "peak_torque_Nm", "nominal torque must not exceed the peak torque")]
    if kind == "gearhead":
        pairs = [("max_continuous_torque_Nm", "max_intermittent_torque_Nm",
                  "continuous torque rating must not exceed the intermittent rating")]
    for low, high, rule in pairs:
        if low in v and high in v and v[low] > v[high]:
            raise node.error(low, v[low], f"{rule} ({high} = {v[high]:g})")


def load_catalog(path: str | Path | None = None) -> Catalog:
    """Read and validate a motor and gearhead catalogue (TOML).

    Parameters
    ----------
    path : str or Path, optional
        A catalogue file; default :data:`DEFAULT_CATALOG` (the shipped one).

    Returns
    -------
    Catalog

    Raises
    ------
    ProblemFileError
        On an unknown key, a wrong type, a missing id/manufacturer/source, a non-positive
        quantity, an efficiency outside (0, 1], a duplicate id or an inconsistent row; the
        message names the file, the key path, the value and the rule.

    Notes
    -----
    Schema: optional top-level ``name``, ``description`` and ``complete``; ``[[motor]]`` rows (at
    least one) with the keys of :data:`MOTOR_NUMBERS` and ``[[gearhead]]`` rows with those of
    :data:`GEAR_NUMBERS`, each with ``id``, ``manufacturer`` and ``source`` (required) and
    ``series``, ``order_number``, ``type``, ``source_values``, ``notes`` (optional text).
    A key no public source gives is listed in ``unpublished = ["key", ...]`` with its assumption
    ``assumed.key = { value = <number>, why = "..." }`` or ``{ rule = "<name>", why = "..." }``
    (:data:`ASSUMPTION_RULES`); the checks use the assumption and say so. With ``complete = true``
    every key of :data:`MOTOR_REQUIRED` / :data:`GEAR_REQUIRED` must be given or unpublished;
    otherwise a missing number skips the checks that need it (the candidate is "unverified").
    """
    path = Path(path) if path is not None else DEFAULT_CATALOG
    root = read_toml(path)
    _check_known(root, ["name", "description", "complete", "motor", "gearhead"], "catalogue")
    name = root.str("name", "", allow_empty=True)
    root.str("description", "", allow_empty=True)
    complete = root.bool("complete", False)
    motor_nodes = root.tables("motor", [])
    gear_nodes = root.tables("gearhead", [])
    root.finish()
    if not motor_nodes:
        raise ProblemFileError(f"{path}: motor: at least one [[motor]] row is required")
    motors = tuple(_row(n, MOTOR_NUMBERS, "motor", MotorSpec, complete) for n in motor_nodes)
    gears = tuple(_row(n, GEAR_NUMBERS, "gearhead", GearheadSpec, complete) for n in gear_nodes)
    for rows, nodes, kind in ((motors, motor_nodes, "motor"), (gears, gear_nodes, "gearhead")):
        seen: dict[str, int] = {}
        for i, r in enumerate(rows):
            if r.id in seen:
                raise nodes[i].error("id", r.id, f"must be unique among the {kind}s (also {kind}[{seen[r.id]}])")
            seen[r.id] = i
    return Catalog(motors, gears, str(path), name, complete)


# ---------------------------------------------------------------------------------------------
# candidates
# ---------------------------------------------------------------------------------------------
#: candidate parameter arrays: name -> (source, catalogue key); "m" motor, "g" gearhead
_PARAMS = {
    "J_m": ("m", "rotor_inertia_kgm2"), "k_t": ("m", "torque_constant_Nm_A"),
    "R": ("m", "terminal_resistance_ohm"), "U_N": ("m", "nominal_voltage_V"),
    "omega_0": ("m", "no_load_speed_rad_s"), "tau_stall": ("m", "stall_torque_Nm"),
    "tau_N": ("m", "nominal_torque_Nm"), "tau_peak": ("m", "peak_torque_Nm"),
    "omega_max": ("m", "max_speed_rad_s"), "omega_rec": ("m", "max_recommended_speed_rad_s"),
    "R_th1": ("m", "thermal_resistance_winding_housing_K_W"),
    "R_th2": ("m", "thermal_resistance_housing_ambient_K_W"),
    "tau_w": ("m", "thermal_time_constant_winding_s"), "tau_th_m": ("m", "thermal_time_constant_motor_s"),
    "T_max": ("m", "max_winding_temperature_C"), "mass_m": ("m", "mass_kg"), "cost_m": ("m", "cost"),
    "N": ("g", "ratio"), "eta": ("g", "efficiency"), "tau_cont_g": ("g", "max_continuous_torque_Nm"),
    "tau_int_g": ("g", "max_intermittent_torque_Nm"), "omega_in_g": ("g", "max_input_speed_rad_s"),
    "J_g": ("g", "inertia_kgm2"), "mass_g": ("g", "mass_kg"), "cost_g": ("g", "cost"),
}
#: what a direct drive (no gearhead) contributes
_DIRECT = {"N": 1.0, "eta": 1.0, "J_g": 0.0, "mass_g": 0.0, "cost_g": 0.0,
           "tau_cont_g": math.inf, "tau_int_g": math.inf, "omega_in_g": math.inf}
DIRECT_DRIVE = "direct"


@dataclass(frozen=True)
class CandidateSet:
    """Motor x gearhead combinations as parameter arrays (a row's assumed value where it states one
    for an unpublished key, NaN where the catalogue has no value).

    Attributes
    ----------
    motor_index : ndarray of int, shape (C,)
    gear_index : ndarray of int, shape (C,)
        Index into the catalogue's gearheads, -1 for a direct drive.
    params : dict of ndarray, shape (C,)
        See :data:`_PARAMS` (``N`` the ratio, ``eta`` the efficiency, ...).
    motor_ids, gear_ids : tuple of str, length C
    """

    motor_index: np.ndarray
    gear_index: np.ndarray
    params: dict
    motor_ids: tuple
    gear_ids: tuple

    def __len__(self) -> int:
        return len(self.motor_index)

    @property
    def ratio(self) -> np.ndarray:
        return self.params["N"]

    @property
    def mass(self) -> np.ndarray:
        """Motor + gearhead mass, kg (NaN when either is unknown)."""
        return self.params["mass_m"] + self.params["mass_g"]

    @property
    def cost(self) -> np.ndarray:
        return self.params["cost_m"] + self.params["cost_g"]

    def take(self, index) -> "CandidateSet":
        """The candidates at ``index`` (array of int or slice)."""
        idx = np.arange(len(self))[index]
        return CandidateSet(self.motor_index[idx], self.gear_index[idx],
                            {k: v[idx] for k, v in self.params.items()},
                            tuple(self.motor_ids[i] for i in idx), tuple(self.gear_ids[i] for i in idx))

    def label(self, c: int) -> str:
        return f"{self.motor_ids[c]} + {self.gear_ids[c]} (N = {self.ratio[c]:g})"


def candidates(catalog: Catalog, *, direct_drive: bool = True) -> CandidateSet:
    """Every motor with every gearhead (and, with ``direct_drive``, without one).

    Returns
    -------
    CandidateSet
        C = n_motors * (n_gearheads + direct_drive) candidates, motor-major.
    """
    m_idx, g_idx = [], []
    gear_choices = ([-1] if direct_drive else []) + list(range(len(catalog.gearheads)))
    for i in range(len(catalog.motors)):
        for g in gear_choices:
            m_idx.append(i)
            g_idx.append(g)
    if not m_idx:
        raise InputError("no candidates: the catalogue has no gearheads and direct_drive is off")
    m_idx, g_idx = np.array(m_idx, int), np.array(g_idx, int)
    params = {}
    for name, (src, key) in _PARAMS.items():
        if src == "m":
            params[name] = np.array([catalog.motors[i].value_or_assumed(key) for i in m_idx])
        else:
            params[name] = np.array([_DIRECT[name] if g < 0 and name in _DIRECT else
                                     (math.nan if g < 0 else catalog.gearheads[g].value_or_assumed(key))
                                     for g in g_idx])
    motor_ids = tuple(catalog.motors[i].id for i in m_idx)
    gear_ids = tuple(DIRECT_DRIVE if g < 0 else catalog.gearheads[g].id for g in g_idx)
    return CandidateSet(m_idx, g_idx, params, motor_ids, gear_ids)
