"""The main job's simulation stage, computed: each stage controller tracking one reference.

:func:`simulate_controllers` runs every controller of :data:`STAGE_CONTROLLERS` on the planned
trajectory (or the problem's motion) and returns :class:`StageSimulations`;
:func:`shoulder_ctrl.report.simulation.stage_report` renders it (files, Markdown) and
``shoulder_ctrl.pipeline._simulate`` composes the two.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..controllers import default_gains, make_controller
from .loop import prepare, simulate
from .result import SimulationResult
from .settings import SensorSettings, SimulationSettings

#: controllers the main job's simulation stage runs, in this order
STAGE_CONTROLLERS = ("pd_feedforward", "computed_torque", "qp_computed_torque")


@dataclass(frozen=True)
class StageSimulations:
    """The runs of the simulation stage (or why there are none).

    Attributes
    ----------
    source : str
        What was tracked: ``"the planned trajectory"`` or ``"the problem's motion"`` ("" if skipped).
    skipped : str
        Why nothing ran ("" when the runs exist).
    reference_duration : float
        Duration of the reference, s.
    extra_time : float
        Time simulated at rest after the reference's end, s.
    rate_hz : float
        Control rate, Hz.
    kinds : tuple of str
        The controllers run, in order (:data:`STAGE_CONTROLLERS`).
    gain_origins : tuple of str
        Per run: ``"tuned"`` or the default gains' description.
    results : tuple of SimulationResult
        Per run, the closed-loop result (``result.name`` is ``"sim_<kind>"``).
    sensing : str
        The sensing of the runs in words (e.g. ``"encoders 4096 counts/rev, 1 tick delay, differenced
        velocity"`` or ``"exact state"``).
    """

    source: str = ""
    skipped: str = ""
    reference_duration: float = 0.0
    extra_time: float = 0.0
    rate_hz: float = 0.0
    kinds: tuple[str, ...] = ()
    gain_origins: tuple[str, ...] = ()
    results: tuple[SimulationResult, ...] = ()
    sensing: str = "exact state"

    @property
    def success(self) -> bool:
        """Every run succeeded (True when skipped)."""
        return all(r.success for r in self.results)

    def summary(self) -> dict:
        """JSON-able: ``{"reference", "rate_hz", "runs": {kind: run summary + "gains"}}``, or
        ``{"skipped": reason}``."""
        if self.skipped:
            return {"skipped": self.skipped}
        runs = {}
        for kind, origin, result in zip(self.kinds, self.gain_origins, self.results):
            s = result.summary()
            s["gains"] = origin
            runs[kind] = s
        return {"reference": self.source, "rate_hz": self.rate_hz, "sensing": self.sensing, "runs": runs}


def describe_sensing(sensors: SensorSettings | None) -> str:
    """The sensing of a run in words, for reports."""
    if sensors is None or sensors.is_exact:
        return "exact state"
    counts = np.broadcast_to(np.asarray(sensors.counts_per_rev, float), (3,))
    res = ("unquantised encoders" if not np.any(counts) else
           "encoders " + (f"{counts[0]:g}" if np.all(counts == counts[0]) else "/".join(f"{c:g}" for c in counts))
           + " counts/rev")
    vel = "differenced velocity" + (f" filtered at {sensors.velocity_cutoff:g} Hz" if sensors.velocity_cutoff else "")
    return f"{res}, {sensors.delay_ticks} tick{'s' if sensors.delay_ticks != 1 else ''} delay, {vel}"


def realistic_sensors(tuning=None, sensing=None) -> SensorSettings:
    """The main job's default sensing: the problem's encoders, the delay and velocity filter the gains were
    designed for.

    Parameters
    ----------
    tuning : TuningResult, optional
        The tuned design (its ``target`` gives ``delay_ticks`` and ``velocity_filter_hz``); without it,
        ``sensing``'s delay and cutoff.
    sensing : Sensing, optional
        The problem's ``[sensors]`` (:attr:`shoulder_ctrl.problem.Problem.sensing`): encoder counts per motor
        revolution; default :class:`shoulder_ctrl.problem.Sensing` (4096 counts, one tick, raw differences).
    """
    from ..problem import Sensing
    sensing = sensing if sensing is not None else Sensing()
    target = getattr(tuning, "target", None)
    delay = int(target.delay_ticks) if target is not None else sensing.delay_ticks
    cutoff = target.velocity_filter_hz if target is not None else sensing.velocity_cutoff
    return SensorSettings("encoders", counts_per_rev=tuple(sensing.counts_per_rev), delay_ticks=delay,
                          velocity_cutoff=cutoff)


def simulate_controllers(problem, trajectory=None, gains: dict | None = None, *,
                         extra_time: float = 0.5, sensors: SensorSettings | None = None,
                         kinds: tuple[str, ...] = STAGE_CONTROLLERS) -> StageSimulations:
    """Track ``trajectory`` (or else the problem's motion) with each of :data:`STAGE_CONTROLLERS`.

    Exact state, at ``gains["rate_hz"]`` (default 1 kHz), with the gains
    ``gains[kind] = {"kp", "kd"}`` when a tuning stage set them (the QP controller takes the
    computed-torque gains), else :func:`~shoulder_ctrl.controllers.default_gains`. A planned
    trajectory's final posture is held ``extra_time`` s more; the problem's motion is not extended.

    Parameters
    ----------
    problem : Problem
    trajectory : object with ``duration`` and ``sample(t)``, optional
        A planned trajectory (``context["trajectory"]`` of the main job).
    gains : dict, optional
        ``context["gains"]`` of the main job.
    extra_time : float
        s at rest after a planned trajectory.
    sensors : SensorSettings, optional
        Sensing of every run (default exact state; the main job passes :func:`realistic_sensors`).
    kinds : tuple of str
        The controllers to run (default :data:`STAGE_CONTROLLERS`).

    Returns
    -------
    StageSimulations
        ``skipped`` is set when there is neither a trajectory nor a ``[motion]``.
    """
    if trajectory is not None:
        reference, source = trajectory, "the planned trajectory"
    elif problem.motion is not None:
        reference, source, extra_time = problem.motion, "the problem's motion", 0.0
    else:
        return StageSimulations(skipped="no trajectory and no [motion]")
    gains = gains or {}
    rate = float(gains.get("rate_hz", 1000.0))
    model = problem.model
    settings = SimulationSettings(duration=float(reference.duration) + extra_time, control_rate=rate,
                                  **({"sensors": sensors} if sensors is not None else {}))
    origins, controllers = [], []
    for kind in kinds:
        g = gains.get("computed_torque" if kind == "qp_computed_torque" else kind)
        if g is not None:
            kp, kd, origin = g["kp"], g["kd"], "tuned"
        else:
            (kp, kd), origin = default_gains(model, kind), "default (30 rad/s, critically damped)"
        controllers.append(make_controller(kind, model, kp, kd))
        origins.append(origin)
    prepare(model, [(controller, settings, None) for controller in controllers])   # compiled at once
    results = [simulate(model, controller, reference, settings, name=f"sim_{kind}")
               for kind, controller in zip(kinds, controllers)]
    return StageSimulations(source=source, reference_duration=float(reference.duration), extra_time=extra_time,
                            rate_hz=rate, kinds=tuple(kinds), gain_origins=tuple(origins),
                            results=tuple(results), sensing=describe_sensing(sensors))
