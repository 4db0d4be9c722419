"""Timing of motions under the motors' limits: time-optimal path parameterisation and more.

``plan(problem, method="topp", **options) -> TimingResult`` is the entry point:

* ``"topp"``: time-optimal timing of the problem's ``[path]`` with toppra (reachability
  analysis), limits on the *actuated joints*: |tau_i| <= max_torque_i (inverse dynamics with
  rotor inertia and friction), |dtheta_i| <= max_speed_i, optionally |ddtheta_i| <=
  max_acceleration_i and the motor's speed-torque envelope (see below). Every result is
  re-checked on a fine grid and re-timed until the check holds (:mod:`.check`).
* ``"casadi"``: the same problem transcribed independently (convex formulation in b = sdot^2,
  a = sddot of Verscheure et al. 2009, a different grid and a different discretisation) and
  solved with IPOPT: the check of toppra's optimality.
* ``"collocation"``: free minimum-time point-to-point (the path is not fixed).
* ``"ruckig"``: jerk-limited point-to-point / through the path's waypoints, made torque-feasible.
* ``"smooth"``: time-optimal along the path under torque headroom, torque-rate and jerk limits
  (C2 in time, continuous feed-forward torque; :mod:`.smooth`); the default when any of the
  ``[timing]`` keys torque_headroom, max_torque_rate, max_jerk, zero_end_acceleration is set.

Modules (one idea each; none is named like the function it defines, so that
``shoulder_ctrl.timing.topp`` is always the function):

============================  ==================================================================
:mod:`.limits`                :class:`Limits` (torque, speed, acceleration, speed-torque envelope)
:mod:`.options`               :data:`METHODS`, :data:`DEFAULTS`, the ``[timing]`` table
:mod:`.result`                :class:`TimingResult`, :class:`CheckResult`
:mod:`.path_dynamics`         tau = a sddot + b sdot^2 + c along a path, the shared model, the grid
:mod:`.feasibility`           singular / zero-length paths, gravity beyond a limit, explained
:mod:`.check`                 the fine re-check and the re-timing rule
:mod:`.reachability`          :func:`topp` (toppra)
:mod:`.convex`                :func:`convex_topp` (CasADi + IPOPT)
:mod:`.free_path`             :func:`collocation` (free point-to-point, CasADi + IPOPT)
:mod:`.ruckig_chain`          :func:`ruckig_plan` (ruckig segments through the waypoints)
:mod:`.smooth`                :func:`smooth_topp` (torque-rate / jerk limited, CasADi + IPOPT)
:mod:`.planner`               :func:`plan`, the front that dispatches to the methods
============================  ==================================================================

Files and figures of a plan are written by :mod:`shoulder_ctrl.report.timing`.

The motor's speed-torque envelope
---------------------------------
Optionally (``[actuators] no_load_speed``, w0 > max_speed, per joint), |tau_i| <= T_i (1 -
|dtheta_i| / w0_i) (see :mod:`.limits`). Along the path dtheta = k sdot, so the envelope is
|tau| + (T / w0) |k| sqrt(x) <= T: linear in (u, x) except for sqrt(x). toppra gets it like
friction, linearised about the previous pass's profile with the tangent sqrt(x) <= (x + x0) /
(2 sqrt(x0)); sqrt is concave, so the tangent over-estimates the speed term everywhere and the
linearised rows are *conservative* (exact at x = x0; a test proves it). Passes repeat until the
profile changes by less than 1e-6. From rest sdot grows like sqrt(s) and the optimal sddot
changes fast, where toppra's discretisation is conservative by O(interval): with an envelope the
grid gets grid_points // 4 extra points graded into each end. The CasADi transcription imposes
the envelope exactly (sqrt(b) at the midpoints); collocation as linear rows tau +- (T / w0)
dtheta in [-T, T] at the nodes; ruckig through the fine re-check. The fine re-check computes
the ratio |tau| / (T (1 - |dtheta| / w0)) (torque over the torque available *at that speed*)
as its own kind "envelope", and the re-timing loop scales the envelope line (T, keeping w0) by
the violation found.
"""

from ..paths import problem_path
from .check import check_trajectory, envelope_ratio, tightened_scale
from .convex import convex_topp
from .feasibility import check_path
from .free_path import collocation
from .limits import Limits
from .options import DEFAULTS, METHODS, timing_options
from .path_dynamics import coefficients, curvature_grid, model_for
from .planner import plan
from .reachability import topp
from .result import CheckResult, TimingResult
from .ruckig_chain import ruckig_plan
from .smooth import SplinePathTrajectory, smooth_topp

__all__ = ["plan", "topp", "convex_topp", "collocation", "ruckig_plan", "Limits", "TimingResult",
           "CheckResult", "DEFAULTS", "METHODS", "smooth_topp", "SplinePathTrajectory", "timing_options", "model_for", "coefficients",
           "curvature_grid", "check_path", "check_trajectory", "envelope_ratio", "tightened_scale",
           "problem_path"]
