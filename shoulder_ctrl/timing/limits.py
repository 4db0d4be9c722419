"""Limits on the actuated joints: torque, speed, acceleration and the motor's speed-torque envelope.

The motor's speed-torque envelope
---------------------------------
Optionally (``[actuators] no_load_speed``, w0 > max_speed, per joint, at the joint), a
voltage-limited DC motor's peak torque falls with speed along the line through the peak torque
T = max_torque at rest and zero torque at the no-load speed w0::

    |tau_i| <= T_i (1 - |dtheta_i| / w0_i)      (intersected with |tau_i| <= max_torque_i)


:class:`Limits` carries it (``no_load_speed``, np.inf on joints without one); how each method
imposes it is described in :mod:`shoulder_ctrl.timing`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Limits:
    """Limits on the actuated joints, each shape (3,) (np.inf where absent).

    Attributes
    ----------
    max_torque : N*m
    max_speed : rad/s
    max_acceleration : rad/s^2
    no_load_speed : rad/s
        No-load speed of the speed-torque envelope |tau_i| <= T_i (1 - |dtheta_i| / no_load_speed_i)
        (np.inf: no envelope on that joint, the default).
    peak_torque : N*m or None
        T_i of the envelope (its torque at zero speed); None: ``max_torque``.
    max_torque_rate : N*m/s
        |dtau_i/dt| limit (np.inf: none, the default; imposed by ``method = "smooth"``).
    max_jerk : rad/s^3
        |dddtheta_i| limit (np.inf: none, the default; imposed by ``method = "smooth"``).
    """

    max_torque: np.ndarray
    max_speed: np.ndarray
    max_acceleration: np.ndarray
    no_load_speed: np.ndarray = field(default_factory=lambda: np.full(3, np.inf))
    peak_torque: np.ndarray | None = None
    max_torque_rate: np.ndarray = field(default_factory=lambda: np.full(3, np.inf))
    max_jerk: np.ndarray = field(default_factory=lambda: np.full(3, np.inf))

    @classmethod
    def from_actuators(cls, act) -> "Limits":
        """The limits of an :class:`~shoulder_ctrl.mechanism.Actuators` (np.inf where it gives none)."""
        acc = np.full(3, np.inf) if act.max_acceleration is None else np.asarray(act.max_acceleration, float)
        w0 = getattr(act, "no_load_speed", None)
        w0 = np.full(3, np.inf) if w0 is None else np.asarray(w0, float)
        peak = getattr(act, "envelope_torque", None)      # a drive's stall torque at the joint (drives.py)
        peak = None if peak is None else np.asarray(peak, float)
        return cls(np.asarray(act.max_torque, float), np.asarray(act.max_speed, float), acc, w0, peak)

    @property
    def has_envelope(self) -> bool:
        """True if the speed-torque envelope applies to at least one joint."""
        return bool(np.isfinite(self.no_load_speed).any())

    @property
    def envelope_torque(self) -> np.ndarray:
        """T_i of the envelope, shape (3,), N*m."""
        return self.max_torque if self.peak_torque is None else self.peak_torque

    def available_torque(self, dtheta) -> np.ndarray:
        """min(max_torque, T (1 - |dtheta| / no_load_speed)) at joint rates ``dtheta`` (N, 3), N*m."""
        env = self.envelope_torque * (1.0 - np.abs(dtheta) / self.no_load_speed)
        return np.minimum(self.max_torque, env)

    def scaled(self, torque, speed, acceleration, envelope=1.0) -> "Limits":
        """Limits with each kind multiplied by a factor (per joint); ``envelope`` scales the
        envelope line T (1 - |dtheta| / no_load_speed) as a whole (its no-load speed is kept)."""
        peak = None if not self.has_envelope else self.envelope_torque * envelope
        return Limits(self.max_torque * torque, self.max_speed * speed, self.max_acceleration * acceleration,
                      self.no_load_speed, peak, self.max_torque_rate, self.max_jerk)

    def tightened(self, scale: dict) -> "Limits":
        """Limits with each kind multiplied by ``scale[kind]`` (shape (3,); kinds "torque", "speed",
        "acceleration", "envelope", "torque_rate", "jerk"; a missing kind keeps its limit)."""
        one = np.ones(3)
        out = self.scaled(scale.get("torque", one), scale.get("speed", one), scale.get("acceleration", one),
                          scale.get("envelope", one))
        return Limits(out.max_torque, out.max_speed, out.max_acceleration, out.no_load_speed, out.peak_torque,
                      self.max_torque_rate * scale.get("torque_rate", one), self.max_jerk * scale.get("jerk", one))

    def as_dict(self) -> dict:
        """Arrays by name (max_torque, max_speed, max_acceleration; with an envelope also
        no_load_speed and envelope_torque; max_torque_rate and max_jerk where set), each shape (3,)."""
        out = {"max_torque": self.max_torque, "max_speed": self.max_speed,
               "max_acceleration": self.max_acceleration}
        if self.has_envelope:
            out["no_load_speed"] = self.no_load_speed
            out["envelope_torque"] = self.envelope_torque
        for name in ("max_torque_rate", "max_jerk"):
            if np.isfinite(getattr(self, name)).any():
                out[name] = getattr(self, name)
        return out

