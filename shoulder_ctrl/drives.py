"""The drive of each actuated joint: motor, gearhead and encoder, and what the plant sees of them.

A :class:`Drive` is one joint's motor + gearhead (or a direct drive) by its datasheet numbers, SI
units, motor-side quantities named ``motor_*`` and gear-output ratings ``gear_*``:

* **ratio** N (motor revolutions per joint revolution) and forward **efficiency** eta;
* **inertia**: the motor's rotor J_m and the gear's input J_g, on the motor side; the joint sees
  the reflected inertia ``N^2 (J_m + J_g)`` (:attr:`Drive.reflected_inertia`);
* **torque**: ``joint_peak_torque = min(N eta motor_peak_torque, gear_peak_torque)`` and the same
  for the continuous ratings;
* **speed**: ``joint_max_speed = min(motor_max_speed, gear_max_input_speed) / N``;
* **voltage** (when ``supply_voltage`` U is given, with k_t and R): the speed-torque line at the
  joint ``tau_max(dtheta) = N eta k_t (U - k_t N |dtheta|) / R`` (k_e = k_t in SI units), zero at
  the joint no-load speed ``U / (k_t N)``; its torque at rest is the stall torque ``N eta k_t U / R``;
* **gear friction** at the joint (viscous, N*m*s/rad; Coulomb, N*m) where the datasheet gives it;
* **backlash** at the output, rad: the simulated plant's gap between the motor side and the joint
  (:mod:`shoulder_ctrl.simulation.backlash`; the planner and the tuning see a rigid drive);
* **encoder**: on the ``"motor"`` or on the ``"joint"`` side, ``counts_per_rev`` counts per
  revolution there; counts per joint revolution = counts_per_rev x N on the motor, x 1 on the joint.

How the efficiency acts (one convention for the whole package; the sizing checks of
:mod:`shoulder_ctrl.motors.checks` use the same). Torques commanded to a drive are joint torques:
the amplifier sets the motor torque ``tau_m = u / (N eta)``, so a command at the joint limit is the
motor's peak and, while the motor drives the load (``u dtheta >= 0``: power flows to the load), the
gear delivers ``N eta tau_m = u`` exactly, as the planner and the feed-forward assume. While the
load back-drives the gear (power flows to the motor) the backdriving efficiency is eta too: the
motor absorbs ``eta`` of the power the load gives, so the gear holds the load with
``N tau_m / eta = u / eta^2``. The simulated plant applies that map (:func:`delivered_torque`),
switching smoothly through ``tanh(dtheta / coulomb_smoothing)``; the planner keeps the driving
case in both quadrants (conservative: back-driven, the motor needs less torque). The rotor's own
inertia torque is counted with the motor torque (the reflected inertia is part of the model's M),
so the map scales it too: a simplification, exact when eta = 1.

:meth:`Drive.direct` is today's direct drive (N = 1, no inertia, eta = 1, no backlash);
:func:`drive_from_catalog` builds a drive from catalogue ids; :func:`drives_actuators` turns three
drives into the :class:`~shoulder_ctrl.mechanism.Actuators` every model, planner and simulator reads;
:func:`parse_drives` reads a problem file's ``[drives]`` table (schema in :mod:`shoulder_ctrl.problem`).
"""

from __future__ import annotations

import difflib
import math
from dataclasses import dataclass, field

import numpy as np

from .errors import InputError
from .mechanism import Actuators

#: where the encoder sits
ENCODER_SIDES = ("motor", "joint")
#: with a voltage envelope, the joint speed limit is at most this fraction of the joint no-load speed
#: (the envelope leaves zero torque there; at 95 % it leaves 5 % of the stall torque)
ENVELOPE_SPEED_FRACTION = 0.95


@dataclass(frozen=True)
class Drive:
    """One joint's drive: motor, gearhead (or none) and encoder, SI units.

    Parameters
    ----------
    motor_peak_torque : float
        Motor peak torque (the datasheet's peak, else its stall torque), N*m, motor side.
    motor_max_speed : float
        Motor's maximum permissible speed, rad/s, motor side.
    ratio : float
        N, motor revolutions per joint revolution (1: direct drive).
    efficiency : float
        Forward gear efficiency eta in (0, 1]; backdriving uses eta too (see the module docstring).
    rotor_inertia, gear_inertia : float
        Motor rotor and gear input inertia, kg*m^2, motor side.
    motor_continuous_torque : float
        Nominal (continuous) motor torque, N*m (inf: not given).
    gear_peak_torque, gear_continuous_torque : float
        Gear output ratings (intermittent, continuous), N*m (inf: no gear, or not given).
    gear_max_input_speed : float
        rad/s, motor side (inf: no gear, or not given).
    torque_constant : float or None
        k_t, N*m/A (= the back-EMF constant in V*s/rad).
    resistance : float or None
        Terminal resistance R, ohm (phase to phase).
    nominal_voltage : float or None
        The motor's nominal voltage, V.
    supply_voltage : float or None
        U, V: the voltage envelope applies when set (needs ``torque_constant`` and ``resistance``).
    viscous_friction, coulomb_friction : float
        Gear friction at the joint: N*m*s/rad and N*m.
    backlash : float
        At the output, rad.
    encoder : str
        ``"motor"`` or ``"joint"``: where the encoder sits.
    counts_per_rev : float or None
        Encoder counts per revolution of its shaft (None: the problem's ``[sensors]`` counts).
    motor_id, gearhead_id : str
        Catalogue ids ('' when given by numbers; gearhead_id "direct" without a gearhead).
    notes : tuple of str
        Assumptions made where the catalogue gives no value.
    """

    motor_peak_torque: float
    motor_max_speed: float
    ratio: float = 1.0
    efficiency: float = 1.0
    rotor_inertia: float = 0.0
    gear_inertia: float = 0.0
    motor_continuous_torque: float = math.inf
    gear_peak_torque: float = math.inf
    gear_continuous_torque: float = math.inf
    gear_max_input_speed: float = math.inf
    torque_constant: float | None = None
    resistance: float | None = None
    nominal_voltage: float | None = None
    supply_voltage: float | None = None
    viscous_friction: float = 0.0
    coulomb_friction: float = 0.0
    backlash: float = 0.0
    encoder: str = "motor"
    counts_per_rev: float | None = None
    motor_id: str = ""
    gearhead_id: str = ""
    notes: tuple = field(default_factory=tuple)

    def __post_init__(self):
        def need(name, ok, rule):
            if not ok:
                raise InputError(f"drive {self.label}: {name} = {getattr(self, name)!r}: {rule}")
        for name in ("motor_peak_torque", "motor_max_speed", "motor_continuous_torque", "gear_peak_torque",
                     "gear_continuous_torque", "gear_max_input_speed"):
            need(name, _real(getattr(self, name)) and getattr(self, name) > 0, "must be a number > 0")
        need("ratio", _real(self.ratio) and self.ratio > 0 and math.isfinite(self.ratio), "must be a finite number > 0")
        need("efficiency", _real(self.efficiency) and 0 < self.efficiency <= 1, "must lie in (0, 1]")
        for name in ("rotor_inertia", "gear_inertia", "viscous_friction", "coulomb_friction", "backlash"):
            v = getattr(self, name)
            need(name, _real(v) and math.isfinite(v) and v >= 0, "must be a finite number >= 0")
        for name in ("torque_constant", "resistance", "nominal_voltage", "supply_voltage"):
            v = getattr(self, name)
            need(name, v is None or (_real(v) and math.isfinite(v) and v > 0), "must be None or a finite number > 0")
        need("encoder", self.encoder in ENCODER_SIDES, "must be 'motor' or 'joint'")
        need("counts_per_rev", self.counts_per_rev is None or (_real(self.counts_per_rev) and 0 <= self.counts_per_rev
                                                               <= 2.0 ** 32), "must be None or in [0, 2^32]")
        if self.supply_voltage is not None:
            need("supply_voltage", self.torque_constant is not None and self.resistance is not None,
                 "the voltage envelope needs torque_constant and resistance")

    # ------------------------------------------------------------------ constructors
    @classmethod
    def direct(cls, max_torque: float, max_speed: float) -> "Drive":
        """Today's direct drive: N = 1, no rotor or gear inertia, eta = 1, no backlash.

        Parameters
        ----------
        max_torque : float
            Peak torque at the joint, N*m.
        max_speed : float
            Speed limit at the joint, rad/s.
        """
        return cls(motor_peak_torque=float(max_torque), motor_max_speed=float(max_speed), gearhead_id="direct")

    # ------------------------------------------------------------------ at the joint
    @property
    def label(self) -> str:
        """The drive in words: ``motor + gearhead (N = ...)`` or ``given by numbers``."""
        if self.motor_id:
            return f"{self.motor_id} + {self.gearhead_id or 'direct'} (N = {self.ratio:g})"
        return f"given by numbers (N = {self.ratio:g})"

    @property
    def motor_side_inertia(self) -> float:
        """J_m + J_g, kg*m^2."""
        return self.rotor_inertia + self.gear_inertia

    @property
    def reflected_inertia(self) -> float:
        """N^2 (J_m + J_g): the motor side's inertia seen at the joint, kg*m^2."""
        return self.ratio ** 2 * self.motor_side_inertia

    @property
    def joint_peak_torque(self) -> float:
        """min(N eta motor_peak_torque, gear_peak_torque), N*m."""
        return min(self.ratio * self.efficiency * self.motor_peak_torque, self.gear_peak_torque)

    @property
    def joint_continuous_torque(self) -> float:
        """min(N eta motor_continuous_torque, gear_continuous_torque), N*m (inf: neither given)."""
        return min(self.ratio * self.efficiency * self.motor_continuous_torque, self.gear_continuous_torque)

    @property
    def joint_rated_speed(self) -> float:
        """min(motor_max_speed, gear_max_input_speed) / N, rad/s."""
        return min(self.motor_max_speed, self.gear_max_input_speed) / self.ratio

    @property
    def has_envelope(self) -> bool:
        return self.supply_voltage is not None

    @property
    def joint_no_load_speed(self) -> float:
        """U / (k_t N), rad/s at the joint (inf without a voltage envelope)."""
        if not self.has_envelope:
            return math.inf
        return self.supply_voltage / (self.torque_constant * self.ratio)

    @property
    def joint_stall_torque(self) -> float:
        """N eta k_t U / R, N*m at the joint: the voltage line's torque at rest (inf without one)."""
        if not self.has_envelope:
            return math.inf
        return self.ratio * self.efficiency * self.torque_constant * self.supply_voltage / self.resistance

    @property
    def joint_max_speed(self) -> float:
        """The joint speed limit, rad/s: the rated one, and with the voltage envelope at most
        :data:`ENVELOPE_SPEED_FRACTION` of the joint no-load speed."""
        return min(self.joint_rated_speed, ENVELOPE_SPEED_FRACTION * self.joint_no_load_speed)

    def voltage_torque(self, dtheta) -> np.ndarray:
        """The voltage-limited joint torque N eta k_t (U - k_t N |dtheta|) / R, N*m (inf without an envelope).

        Parameters
        ----------
        dtheta : float or array_like
            Joint rate, rad/s.
        """
        w = np.abs(np.asarray(dtheta, float))
        if not self.has_envelope:
            return np.full(w.shape, math.inf)
        return self.joint_stall_torque * (1.0 - w / self.joint_no_load_speed)

    @property
    def encoder_ratio(self) -> float:
        """Encoder revolutions per joint revolution: N on the motor, 1 on the joint."""
        return self.ratio if self.encoder == "motor" else 1.0

    def joint_counts_per_rev(self, counts_per_rev: float | None = None) -> float:
        """Encoder counts per joint revolution (``counts_per_rev``: default this drive's)."""
        c = self.counts_per_rev if counts_per_rev is None else counts_per_rev
        if c is None:
            raise InputError(f"drive {self.label}: counts_per_rev is not set")
        return float(c) * self.encoder_ratio

    def summary(self) -> dict:
        """The drive model's numbers at the joint (JSON-ready; inf as None)."""
        def num(x):
            return None if x is None or not math.isfinite(x) else float(x)
        return {"motor_id": self.motor_id, "gearhead_id": self.gearhead_id, "ratio": float(self.ratio),
                "efficiency": float(self.efficiency), "reflected_inertia_kgm2": float(self.reflected_inertia),
                "joint_peak_torque_Nm": num(self.joint_peak_torque),
                "joint_continuous_torque_Nm": num(self.joint_continuous_torque),
                "joint_max_speed_rad_s": num(self.joint_max_speed),
                "joint_no_load_speed_rad_s": num(self.joint_no_load_speed),
                "joint_stall_torque_Nm": num(self.joint_stall_torque),
                "backlash_rad": float(self.backlash), "encoder": self.encoder,
                "counts_per_rev": num(self.counts_per_rev), "notes": list(self.notes)}


def _real(x) -> bool:
    return isinstance(x, (int, float, np.floating, np.integer)) and not isinstance(x, bool) and not math.isnan(x)


# ------------------------------------------------------------------------------------- catalogue
def drive_from_catalog(catalog, motor_id: str, gearhead_id: str | None = None, **options) -> Drive:
    """The drive of a catalogue motor with a catalogue gearhead (or none).

    Parameters
    ----------
    catalog : Catalog
        From :func:`shoulder_ctrl.motors.catalog.load_catalog`.
    motor_id : str
    gearhead_id : str or None
        None or ``"direct"``: no gearhead (N = 1, eta = 1).
    **options
        The drive's keys the catalogue does not give: ``encoder``, ``counts_per_rev``,
        ``supply_voltage``, ``viscous_friction``, ``coulomb_friction``.

    Returns
    -------
    Drive
        Peak torque: the motor's ``peak_torque_Nm``, else its ``stall_torque_Nm`` (as the sizing checks
        take it); maximum speed: ``max_speed_rad_s``, else ``max_recommended_speed_rad_s``, else the
        no-load speed at the nominal voltage (which the motor cannot exceed there); a gear rating the row
        does not give sets no limit and a missing backlash is taken as 0, each named in ``notes``.

    Raises
    ------
    InputError
        For an unknown id (with the nearest one), or a row that lacks a value the drive cannot do
        without (rotor or gear inertia, efficiency, a peak torque, a speed limit).
    """
    from .motors.catalog import DIRECT_DRIVE
    motor = _row(catalog.motors, motor_id, "motor", catalog.path)
    gear = None if gearhead_id in (None, DIRECT_DRIVE) else _row(catalog.gearheads, gearhead_id, "gearhead",
                                                                 catalog.path)
    notes = []

    def value(row, keys, what, required=True):
        for k in keys:
            v = row.get(k)
            if math.isfinite(v):
                return v
            v = row.value_or_assumed(k)      # unpublished: the value the row states it assumes (as the sizing)
            if math.isfinite(v):
                notes.append(f"{'motor' if row is motor else 'gearhead'}.{k} unpublished: assumed {v:.6g}")
                return v
        if required:
            raise InputError(f"{'motor' if row is motor else 'gearhead'} {row.id!r} of {catalog.path}: "
                             f"{' / '.join(keys)}: not given, but the drive model needs the {what}")
        return None

    kw = {"motor_peak_torque": value(motor, ("peak_torque_Nm", "stall_torque_Nm"), "motor's peak torque"),
          "motor_max_speed": value(motor, ("max_speed_rad_s", "max_recommended_speed_rad_s", "no_load_speed_rad_s"),
                                   "motor's speed limit"),
          "rotor_inertia": value(motor, ("rotor_inertia_kgm2",), "rotor inertia"),
          "motor_continuous_torque": value(motor, ("nominal_torque_Nm",), "", required=False) or math.inf,
          "torque_constant": value(motor, ("torque_constant_Nm_A",), "", required=False),
          "resistance": value(motor, ("terminal_resistance_ohm",), "", required=False),
          "nominal_voltage": value(motor, ("nominal_voltage_V",), "", required=False),
          "motor_id": motor.id, "gearhead_id": DIRECT_DRIVE if gear is None else gear.id}
    if gear is not None:
        kw.update(ratio=value(gear, ("ratio",), "ratio"), efficiency=value(gear, ("efficiency",), "efficiency"),
                  gear_inertia=value(gear, ("inertia_kgm2",), "input inertia"))
        for key, cat in (("gear_peak_torque", "max_intermittent_torque_Nm"),
                         ("gear_continuous_torque", "max_continuous_torque_Nm"),
                         ("gear_max_input_speed", "max_input_speed_rad_s")):
            v = value(gear, (cat,), "", required=False)
            if v is None:
                notes.append(f"gearhead.{cat} not given: no limit from it")
            kw[key] = math.inf if v is None else v
        b = value(gear, ("backlash_rad",), "", required=False)
        if b is None:
            notes.append("gearhead.backlash_rad not given: taken as 0")
        kw["backlash"] = 0.0 if b is None else b
    if not math.isfinite(motor.get("peak_torque_Nm")):
        notes.append("motor.peak_torque_Nm not given: the stall torque is the peak")
    if options.get("supply_voltage") == "nominal":
        if kw["nominal_voltage"] is None:
            raise InputError(f"motor {motor.id!r} of {catalog.path}: nominal_voltage_V: not given, but the voltage "
                             "envelope at the nominal voltage needs it (give supply_voltage)")
        options = {**options, "supply_voltage": kw["nominal_voltage"]}
    return Drive(**kw, **options, notes=tuple(notes))


def _row(rows, row_id: str, kind: str, path: str):
    for r in rows:
        if r.id == row_id:
            return r
    raise InputError(f"{kind} {row_id!r}: not in the catalogue {path}{_did_you_mean(row_id, [r.id for r in rows])}")


def _did_you_mean(value: str, known) -> str:
    close = difflib.get_close_matches(str(value), list(known), n=1, cutoff=0.5)
    return f" (did you mean {close[0]!r}?)" if close else ""


# ------------------------------------------------------------------------------------- actuators
def drives_actuators(drives, *, coulomb_smoothing: float = 0.01, max_acceleration=None) -> Actuators:
    """The :class:`~shoulder_ctrl.mechanism.Actuators` of three drives: what the model and the planner see.

    ``max_torque`` the joint peak torques (the planner applies ``[timing] torque_headroom`` to them),
    ``max_speed`` the joint speed limits, ``rotor_inertia`` J_m + J_g with ``gear_ratio`` N (so the
    model adds N^2 (J_m + J_g) at each joint), the gear friction, and where set the efficiency, the
    encoder's ratio and the voltage envelope (no-load speed and stall torque at the joint). A direct
    drive (:meth:`Drive.direct`) gives ``Actuators(max_torque, max_speed)`` exactly.

    Parameters
    ----------
    drives : sequence of 3 Drive
    coulomb_smoothing : float
        rad/s, as in :class:`~shoulder_ctrl.mechanism.Actuators`.
    max_acceleration : array_like of shape (3,) or None
    """
    drives = tuple(drives)
    if len(drives) != 3:
        raise InputError(f"drives: {len(drives)} given: one per joint (3) is needed")

    def arr(name):
        return np.array([float(getattr(d, name)) for d in drives])

    N = arr("ratio")
    eta = arr("efficiency")
    enc = np.array([d.encoder_ratio for d in drives])
    envelope = any(d.has_envelope for d in drives)
    return Actuators(
        max_torque=arr("joint_peak_torque"), max_speed=arr("joint_max_speed"),
        rotor_inertia=arr("motor_side_inertia"), gear_ratio=N,
        viscous_friction=arr("viscous_friction"), coulomb_friction=arr("coulomb_friction"),
        coulomb_smoothing=float(coulomb_smoothing),
        max_acceleration=None if max_acceleration is None else np.asarray(max_acceleration, float),
        no_load_speed=arr("joint_no_load_speed") if envelope else None,
        efficiency=None if np.all(eta == 1.0) else eta,
        encoder_gear_ratio=None if np.array_equal(enc, N) else enc,
        envelope_torque=arr("joint_stall_torque") if envelope else None,
        backlash=arr("backlash") if any(d.backlash > 0 for d in drives) else None)


def drives_from_actuators(act: Actuators) -> tuple:
    """The three drives an ``[actuators]`` table describes (motor-side ratings = joint ones / N)."""
    out = []
    for j in range(3):
        N = float(act.gear_ratio[j])
        out.append(Drive(motor_peak_torque=float(act.max_torque[j]) / N, motor_max_speed=float(act.max_speed[j]) * N,
                         ratio=N, rotor_inertia=float(act.rotor_inertia[j]),
                         viscous_friction=float(act.viscous_friction[j]),
                         coulomb_friction=float(act.coulomb_friction[j]),
                         gearhead_id="direct" if N == 1 else ""))
    return tuple(out)


def delivered_torque(tau, dtheta, efficiency, smoothing: float):
    """The joint torque a drive delivers for the command ``tau`` (CasADi or numpy), see the module docstring.

    ``tau (1 + b (1 / eta^2 - 1))`` with b = (1 - sign(tau) tanh(dtheta / smoothing)) / 2, the
    back-driven share (0 while the motor drives the load, 1 while the load back-drives the gear).

    Parameters
    ----------
    tau, dtheta : casadi SX/MX or ndarray, shape (3,)
        Command (N*m) and joint rate (rad/s).
    efficiency : array_like, shape (3,)
        eta per joint.
    smoothing : float
        rad/s.
    """
    gain = 1.0 / np.asarray(efficiency, float) ** 2 - 1.0
    if isinstance(tau, np.ndarray) or np.isscalar(tau):
        b = 0.5 * (1.0 - np.sign(tau) * np.tanh(np.asarray(dtheta) / smoothing))
        return tau * (1.0 + b * gain)
    import casadi as ca
    b = 0.5 * (1.0 - ca.sign(tau) * ca.tanh(dtheta / smoothing))
    return tau * (1.0 + b * ca.DM(gain))



def command_for(tau, dtheta, efficiency, smoothing: float):
    """The command that makes a drive deliver the joint torque ``tau``: the inverse of
    :func:`delivered_torque` at the rate ``dtheta`` (CasADi or numpy).

    ``tau / (1 + b (1 / eta^2 - 1))`` with b = (1 - sign(tau) tanh(dtheta / smoothing)) / 2: the torque
    itself while the motor drives the load, eta^2 of it while the load back-drives the gear (braking).
    The factor is positive, so the command has the sign of ``tau`` and b is the same for both:
    ``delivered_torque(command_for(tau, w), w) = tau`` to rounding. The feed-forward of a drive with
    losses (the laws of :mod:`shoulder_ctrl.controllers`) passes through it.
    """
    gain = 1.0 / np.asarray(efficiency, float) ** 2 - 1.0
    if isinstance(tau, np.ndarray) or np.isscalar(tau):
        b = 0.5 * (1.0 - np.sign(tau) * np.tanh(np.asarray(dtheta) / smoothing))
        return tau / (1.0 + b * gain)
    import casadi as ca
    b = 0.5 * (1.0 - ca.sign(tau) * ca.tanh(dtheta / smoothing))
    return tau / (1.0 + b * ca.DM(gain))

def command_divisors(dtheta, efficiency, smoothing: float):
    """(d_pos, d_neg): the divisors :func:`command_for` applies at the rate ``dtheta`` (CasADi), to a positive
    and to a negative joint torque: ``command_for(tau) = tau / d_pos`` where tau > 0, ``tau / d_neg`` where
    tau < 0. Apart, a box on the command is a box on the torque, ``[-limit d_neg, limit d_pos]`` (the QP
    computed torque's bounds, :class:`~shoulder_ctrl.controllers.QPComputedTorque`)."""
    import casadi as ca
    gain = ca.DM(1.0 / np.asarray(efficiency, float) ** 2 - 1.0)
    t = ca.tanh(dtheta / smoothing)
    return 1.0 + 0.5 * (1.0 - t) * gain, 1.0 + 0.5 * (1.0 + t) * gain


# ------------------------------------------------------------------------------------- [drives]
#: keys a ``[drives]`` table gives by numbers, and the ones allowed with catalogue ids too
NUMBER_KEYS = {"ratio": {"gt": 0, "le": 1e5}, "efficiency": {"gt": 0, "le": 1},
               "rotor_inertia": {"ge": 0, "le": 1.0}, "gear_inertia": {"ge": 0, "le": 1.0},
               "motor_peak_torque": {"gt": 0, "le": 1e5}, "motor_continuous_torque": {"gt": 0, "le": 1e5},
               "gear_peak_torque": {"gt": 0, "le": 1e6}, "gear_continuous_torque": {"gt": 0, "le": 1e6},
               "motor_max_speed": {"gt": 0, "le": 1e6}, "gear_max_input_speed": {"gt": 0, "le": 1e6},
               "torque_constant": {"gt": 0, "le": 1e3}, "resistance": {"gt": 0, "le": 1e5},
               "nominal_voltage": {"gt": 0, "le": 1e4}, "backlash": {"ge": 0, "le": 1.0}}
COMMON_KEYS = {"viscous_friction": {"ge": 0, "le": 1e5}, "coulomb_friction": {"ge": 0, "le": 1e5},
               "supply_voltage": {"gt": 0, "le": 1e4}, "counts_per_rev": {"ge": 0, "le": 2.0 ** 32}}


def parse_drives(root, base) -> tuple:
    """The problem file's ``[drives]`` (one table for all joints) or ``[[drives]]`` (one per joint).

    Parameters
    ----------
    root : config.Node
        The problem file's root table (it has ``drives``).
    base : Path
        The problem file (a relative ``catalog`` path is taken from its folder).

    Returns
    -------
    tuple of 3 Drive

    Raises
    ------
    ProblemFileError
        One line naming ``drives.<key>`` (``drives[j].<key>``), the value and the rule.
    """
    if isinstance(root.data.get("drives"), list):
        nodes = root.tables("drives")
        if len(nodes) != 3:
            from .errors import ProblemFileError
            raise ProblemFileError(f"{root.file}: drives: {len(nodes)} [[drives]] tables: must be one [drives] table "
                                   "(every joint) or 3 [[drives]] tables (one per joint)")
        return tuple(_drive(n, base) for n in nodes)
    drive = _drive(root.table("drives"), base)
    return (drive,) * 3


def _drive(node, base) -> Drive:
    from .config import resolve_inside
    kw = {}
    for key, bounds in COMMON_KEYS.items():
        if key != "supply_voltage":
            v = node.float(key, None, **bounds)
            if v is not None:
                kw[key] = v
    if node.has("encoder"):
        kw["encoder"] = node.str("encoder", choices=ENCODER_SIDES)
    voltage = _supply_voltage(node)
    if node.has("motor"):
        given = [k for k in NUMBER_KEYS if node.has(k)]
        if given:
            raise node.error(given[0], node.data[given[0]], "the catalogue's motor and gearhead give it: give the "
                             "drive by its ids or by its numbers, not both")
        from .motors.catalog import DIRECT_DRIVE, load_catalog
        catalog = load_catalog(resolve_inside(node, "catalog", base.parent) if node.has("catalog") else None)
        motor_id = node.str("motor")
        if motor_id not in {m.id for m in catalog.motors}:
            raise node.error("motor", motor_id, f"not in the catalogue {catalog.path}"
                             + _did_you_mean(motor_id, [m.id for m in catalog.motors]))
        gear_id = node.str("gearhead", DIRECT_DRIVE)
        if gear_id != DIRECT_DRIVE and gear_id not in {g.id for g in catalog.gearheads}:
            raise node.error("gearhead", gear_id, f"not in the catalogue {catalog.path} (or {DIRECT_DRIVE!r} for "
                             "none)" + _did_you_mean(gear_id, [g.id for g in catalog.gearheads]))
        if voltage is not None:
            kw["supply_voltage"] = voltage
        node.finish()
        try:
            return drive_from_catalog(catalog, motor_id, gear_id, **kw)
        except InputError as exc:
            text = str(exc)
            key = ("gearhead" if text.startswith("gearhead") else "motor" if text.startswith("motor") else
                   "supply_voltage" if node.has("supply_voltage") else "voltage_envelope")
            raise node.error(key, node.data[key], text) from None
    for key in ("gearhead", "catalog"):
        if node.has(key):
            raise node.error(key, node.data[key], "needs motor = \"<catalogue id>\" (or give the drive by its numbers)")
    for key, bounds in NUMBER_KEYS.items():
        v = node.float(key, None, **bounds)
        if v is not None:
            kw[key] = v
    for key in ("motor_peak_torque", "motor_max_speed"):
        if key not in kw:
            raise node.missing(key, "a drive given by numbers needs its motor's peak torque and maximum speed")
    if voltage == "nominal":
        if "nominal_voltage" not in kw:
            raise node.error("voltage_envelope", True, "needs nominal_voltage (or give supply_voltage)")
        voltage = kw["nominal_voltage"]
    if voltage is not None:
        for key in ("torque_constant", "resistance"):
            if key not in kw:
                raise node.error("supply_voltage" if node.has("supply_voltage") else "voltage_envelope",
                                 voltage, f"the voltage envelope needs {key}")
        kw["supply_voltage"] = voltage
    node.finish()
    try:
        return Drive(**kw)
    except InputError as exc:
        from .errors import ProblemFileError
        raise ProblemFileError(f"{node.file}: {node.path}: {exc}") from None


def _supply_voltage(node):
    """``supply_voltage`` (V), or "nominal" for ``voltage_envelope = true`` without it, or None."""
    on = node.bool("voltage_envelope", None)
    volts = node.float("supply_voltage", None, **COMMON_KEYS["supply_voltage"])
    if on is False and volts is not None:
        raise node.error("supply_voltage", volts, "contradicts voltage_envelope = false (drop one)")
    if volts is not None:
        return volts
    return "nominal" if on else None


#: ``[actuators]`` keys a problem with ``[drives]`` may still give (the drives give the rest)
ACTUATOR_KEYS_WITH_DRIVES = ("max_acceleration", "coulomb_smoothing")


def problem_actuators(drives, node=None) -> Actuators:
    """The actuators of a problem with ``[drives]``: :func:`drives_actuators` plus what ``[actuators]`` adds.

    Parameters
    ----------
    drives : tuple of 3 Drive
    node : config.Node or None
        The problem's ``[actuators]`` table, if it has one: only :data:`ACTUATOR_KEYS_WITH_DRIVES`.
    """
    if node is None:
        return drives_actuators(drives)
    for key in node.keys():
        if key not in ACTUATOR_KEYS_WITH_DRIVES:
            raise node.error(key, node.data[key], "the [drives] table gives it: with [drives], [actuators] may "
                             "only hold " + " and ".join(ACTUATOR_KEYS_WITH_DRIVES))
    smoothing = node.float("coulomb_smoothing", 0.01, gt=0, le=100)
    acc = node.vector("max_acceleration", 3, None, broadcast=True, ge=1e-3, le=1e7)
    node.finish()
    return drives_actuators(drives, coulomb_smoothing=smoothing, max_acceleration=acc)


#: the drive model's numbers a decision entry gains (:func:`decision_numbers`)
DECISION_KEYS = ("efficiency", "reflected_inertia_kgm2", "joint_max_torque_Nm", "joint_continuous_torque_Nm",
                 "joint_max_speed_rad_s", "backlash_rad")


def decision_numbers(catalog, entry: dict, planned: Drive | None = None) -> dict:
    """The drive model's numbers of a decision entry's motor + gearhead, at the joint.

    Parameters
    ----------
    catalog : Catalog
    entry : dict
        A :func:`shoulder_ctrl.motors.decision.decision_entry` (``motor_id``, ``gearhead_id``).
    planned : Drive or None
        The drive the plan, the gains and the simulation used when the problem gives ``[drives]``.

    Returns
    -------
    dict
        :data:`DECISION_KEYS` (``efficiency``; ``reflected_inertia_kgm2`` N^2 (J_m + J_g);
        ``joint_max_torque_Nm`` min(N eta peak, gear rating); ``joint_continuous_torque_Nm``;
        ``joint_max_speed_rad_s``; ``backlash_rad``; None where unknown), ``planned_with`` (True when
        the plan, the gains and the simulation used this drive, False when they used the problem's
        own drive) and ``drive_model_note`` (why the numbers are None, else None).
    """
    out = {k: None for k in DECISION_KEYS}
    same = planned is not None and (planned.motor_id, planned.gearhead_id) == (entry.get("motor_id"),
                                                                               entry.get("gearhead_id"))
    out.update(planned_with=bool(same), drive_model_note=None)
    if entry.get("motor_id") is None:
        out["drive_model_note"] = "no drive selected"
        return out
    try:
        d = drive_from_catalog(catalog, entry["motor_id"], entry["gearhead_id"])
    except InputError as exc:
        out["drive_model_note"] = str(exc)
        return out

    def num(x):
        return float(x) if math.isfinite(x) else None
    out.update(efficiency=float(d.efficiency), reflected_inertia_kgm2=float(d.reflected_inertia),
               joint_max_torque_Nm=num(d.joint_peak_torque), joint_continuous_torque_Nm=num(d.joint_continuous_torque),
               joint_max_speed_rad_s=num(d.joint_max_speed), backlash_rad=float(d.backlash))
    if d.notes:
        out["drive_model_note"] = "; ".join(d.notes)
    return out
