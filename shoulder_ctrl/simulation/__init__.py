"""Closed-loop simulation of the shoulder: plant, actuators, sensors, a sampled controller.

Python API::

    from shoulder_ctrl.simulation import simulate, SimulationSettings, SensorSettings
    from shoulder_ctrl.controllers import ComputedTorque
    result = simulate(model, ComputedTorque(model, kp=900, kd=60), problem.motion,
                      SimulationSettings(duration=5.0, control_rate=1000.0),
                      plant_model=None)          # None: the plant is the controller's model
    result.success, result.message
    result.summary()        # {"rms_error_deg", "max_error_deg", "peak_torque", ...}

    from shoulder_ctrl.report.simulation import write_outputs
    write_outputs(result, "out/sim")             # CSV, JSON, figures (rendering lives in report/)

    from shoulder_ctrl.scenario import run_scenario
    result = run_scenario("sims/paper_computed_torque.toml")   # the same from a scenario file

``reference`` is anything with ``.duration`` (s) and ``.sample(t) -> (psi, dpsi, ddpsi)``, each
of shape (N, 3), for t of shape (N,) (a problem's motion, a planned trajectory, a CSV table).
Analytic (``kind == "expression"``) references are sampled as they are beyond their duration;
any other reference holds its final posture at rest after its end.

What one control tick of length dt = 1 / control_rate does
----------------------------------------------------------
1. **Sensors** (:class:`SensorSettings`). ``kind = "exact"``: the controller sees the true
   psi, dpsi, theta = ik(psi), dtheta = K dpsi. ``kind = "encoders"``: the motor angles
   N theta (N the gear ratio) are read by encoders of ``counts_per_rev`` counts per motor
   revolution (rounded to the nearest count, after optional seeded Gaussian noise of
   ``noise_std`` rad at the joint), ``delay_ticks`` ticks late; psi comes from the model's
   forward kinematics of the measured angles, warm-started at the previous estimate;
   dtheta from the backward difference of the readings through a first-order low-pass of
   ``velocity_cutoff`` Hz; dpsi = K(psi)^-1 dtheta.
2. **Controller**: tau_cmd = controller.torque(t, estimate, reference(t))
   (:mod:`shoulder_ctrl.controllers`).
3. **Actuators**: tau_cmd is saturated at the plant's ``max_torque`` and held for the tick
   (zero-order hold); with ``actuator_lag`` T > 0 the delivered torque follows a first-order
   torque loop, tau' = (sat(tau_cmd) - tau) / T, solved exactly over the tick. Rotor inertia and
   (smoothed) friction are part of the plant model's dynamics. An external joint torque
   (:class:`Disturbance`, a pulse) adds to the delivered torque.
4. **Plant**: the plant model's forward dynamics (psi, dpsi, tau) -> ddpsi integrated over the
   tick by ``substeps`` steps of the classical 4th-order Runge-Kutta method.

Why fixed-step RK4: the controller is sampled, so the plant's input is piecewise smooth with
kinks at every tick; a fixed-step method that restarts at each tick has no step-size
control to confuse, is deterministic (bit-identical reruns), and is an explicit expression
of the model's Functions, so one tick (sensors + controller + RK4 substeps) becomes a single
CasADi Function that ``mapaccum`` strings over many ticks and that compiles to C. CVODES
(``casadi.integrator``) would have to restart every tick and cannot be code-generated inside
``mapaccum``. The step's accuracy is checked against finer steps (the tests; the benchmark).

``sampling = "continuous"`` (exact state only, laws with a symbolic form, no lag) evaluates the
law at every RK4 stage instead of once per tick: the loop is then a continuous-time system and
any tracking error left with an exact model is the integrator's own.

Two execution paths compute the same thing:

* ``method = "compiled"``: one Function per tick (sensors + controller + saturation + lag + RK4
  substeps), ``mapaccum`` over chunks of ticks, compiled to C (:func:`codegen.compiled`). With
  encoders the tick carries the estimator's state (previous estimate and reading, filtered
  rates, delay buffer), quantises with ``floor``, runs the model's Newton FK rootfinder
  (code-generated too) and takes the seeded noise as a mapped input.
* ``method = "python"``: a Python loop over ticks calling the compiled RK4 substep and the
  controller; needed for per-tick Python (the OSQP controller).

``method = "auto"`` picks "compiled" whenever the controller has a symbolic law. The tests check
that both paths agree.

Modules
-------
=====================  ==========================================================================
:mod:`.settings`       :class:`SensorSettings`, :class:`Disturbance`, :class:`SimulationSettings`
:mod:`.plant`          the drive and plant: RK4 substep, actuation (saturation, ZOH, lag), plant step
:mod:`.sensors`        exact and encoder sensors (Python reference) and their symbolic pieces
:mod:`.tick`           the one composed tick (sensor, estimator, law, actuation), its compiled
                       chunks, and :func:`dispatch` (which path runs)
:mod:`.loop`           :func:`simulate`, the compiled and Python loops, :func:`sample_reference`
:mod:`.result`         :class:`SimulationResult`
:mod:`.metrics`        figures of a run, :func:`time_series` (its columns as data)
:mod:`.angles`         :func:`geodesic_angle`, :func:`rotation_zyx_np`, angle wrapping
:mod:`.stage`          the main job's stage runs: :func:`simulate_controllers`, :class:`StageSimulations`
=====================  ==========================================================================
"""

from .angles import geodesic_angle, rotation_zyx_np
from .loop import CHUNK, FK_TOL, sample_reference, simulate
from .metrics import time_series
from .plant import EXPAND_MAX_SUBSTEPS, plant_step_function, substep_function
from .result import SimulationResult
from .settings import Disturbance, SensorSettings, SimulationSettings
from .stage import STAGE_CONTROLLERS, StageSimulations, simulate_controllers
from .tick import TickShape, composed_tick, dispatch

__all__ = ["CHUNK", "EXPAND_MAX_SUBSTEPS", "FK_TOL", "STAGE_CONTROLLERS", "Disturbance", "SensorSettings",
           "SimulationResult", "SimulationSettings", "StageSimulations", "TickShape", "composed_tick", "dispatch",
           "geodesic_angle", "plant_step_function", "rotation_zyx_np", "sample_reference", "simulate",
           "simulate_controllers", "substep_function", "time_series"]
