"""Controller design and gain tuning at the control rate, robust over the workspace.

The design works on plants taken from the dynamic model, one module per idea:

* :mod:`.target`: :class:`DesignTarget`, what the gains must achieve (bandwidth or 2 % settling
  time, damping or phase margin) and the sampled loop they are designed for (rate, delay,
  actuator lag, velocity estimator).
* :mod:`.plant`: :class:`JointPlant`, one joint ``1 / ((T_a s + 1)(J s^2 + b s))`` sampled with a
  zero-order hold, and the batched joint-space plant of the coupled loop.
* :mod:`.loop`: :class:`SampledLoop`, the sampled PD loop a servo drive runs at every tick, its
  frequency response, margins (:class:`LoopFigures`) and poles.
* :mod:`.design`: discrete PD pole placement (:func:`design_pd`), computed torque
  (:func:`design_computed_torque`), the stability limit (:func:`stability_limit`).
* :mod:`.survey`: the joint-space inertia and gravity stiffness over the workspace
  (:func:`workspace_inertia`), the coupled 3-DOF loop (:func:`coupled_poles`), gain scheduling,
  the check of fixed gains over the survey (:func:`check_gains`).
* :mod:`.lqr`: an LQR on the linearised coupled plant and its comparison with the PD.
* :mod:`.predict`: the tick-by-tick prediction from the linearised plant (:func:`predict_response`)
  and step figures.
* :mod:`.result`: :func:`tune` runs the design for a problem and returns a :class:`TuningResult`.
* :mod:`.verdicts`: each criterion of :mod:`shoulder_ctrl.criteria` judged on the result
  (:func:`tuning_verdicts`); ``TuningResult.success`` follows them.
* :mod:`.verification`: :func:`verify` runs the gains through the simulator against the
  predictions; :func:`tune_and_verify` is the main job's tuning.

The reference motions used for verification (:class:`HoldReference`, :class:`QuinticMove`,
:func:`quintic_move`) live in :mod:`shoulder_ctrl.trajectory`; the report page, figures and
files are rendered by :mod:`shoulder_ctrl.report.tuning` (``write_outputs``). All units SI (gains
in N*m/rad and N*m*s/rad at the joints; 1/s^2 and 1/s in task space), frequencies in Hz where the
name says so.
"""

from ..trajectory import HoldReference, QuinticMove, quintic_move
from .design import (JointDesign, _requested_poles, design_computed_torque, design_pd, formula_gains, place_pd,
                     stability_limit)
from .loop import LoopFigures, SampledLoop, joint_loop, pole_frequency
from .lqr import LQRComparison, LQRDesign, delay_augmented, design_lqr, lqr_comparison, lqr_weights
from .plant import JointPlant, _continuous_plant, _expm_batch, _zoh
from .predict import (LoopSettings, bandwidth_from_step, joint_linearisation, linearisation_function,
                      predict_response, step_metrics)
from .result import TuningResult, tune
from .survey import (InertiaSurvey, _unmap, check_gains, coupled_closed_loop, coupled_poles, dominant_pole_stats,
                     gravity_stiffness_function, scheduled_gains, workspace_inertia)
from .target import DEFAULT_BANDWIDTH_HZ, DEFAULT_DAMPING, DEFAULT_RATE_HZ, DesignTarget
from .verdicts import judged, tuning_verdicts
from .verification import _sim_loop, mismatched_plant, tune_and_verify, verify

__all__ = ["DEFAULT_BANDWIDTH_HZ", "DEFAULT_DAMPING", "DEFAULT_RATE_HZ", "DesignTarget", "JointPlant", "SampledLoop",
           "LoopFigures", "joint_loop", "pole_frequency", "JointDesign", "place_pd", "formula_gains",
           "stability_limit", "design_pd", "design_computed_torque", "InertiaSurvey", "gravity_stiffness_function",
           "workspace_inertia", "coupled_closed_loop", "coupled_poles", "scheduled_gains", "dominant_pole_stats",
           "check_gains", "delay_augmented", "lqr_weights", "LQRDesign", "design_lqr", "LQRComparison",
           "lqr_comparison", "linearisation_function", "joint_linearisation", "LoopSettings", "predict_response",
           "bandwidth_from_step", "step_metrics", "TuningResult", "tune", "mismatched_plant", "verify",
           "tune_and_verify", "tuning_verdicts", "judged", "HoldReference", "QuinticMove", "quintic_move"]
