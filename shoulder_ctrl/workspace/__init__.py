"""Workspace and dexterity of the shoulder over a set of platform orientations (issue 22, item 3).

Modules: :mod:`.settings` (the ``[workspace]`` table and options), :mod:`.geometry` (rotations, the
Haar measure, the inverse condition number, cones and arcs), :mod:`.analysis` (the measures and
:func:`workspace`). ``report.workspace`` draws the result.

For a mechanism and a set of orientations R (a cone of tilt with a torsion range, a problem's path or
motion), :func:`~.analysis.evaluate_orientations` gives per orientation, batched in numpy:

* **reachability**: the inverse kinematics has a real solution when, for every limb, the cone of
  half-angle alpha1_i = angle(U_i, W_i0) about U_i meets the cone of half-angle alpha2_i =
  angle(W_i0, V_i0) about V_i = R V_i0, i.e. when c_i = angle(U_i, V_i) lies in
  [|alpha1_i - alpha2_i|, min(alpha1_i + alpha2_i, 2 pi - alpha1_i - alpha2_i)]. ``reach_margin`` is the distance of c_i to that
  interval's nearer end, rad (> 0 reachable; 0 where the cones touch or coincide, which is also a
  serial singularity). The link angles come from the home posture (W_i0,
  :func:`~shoulder_ctrl.kinematics.initial_middle_axes`), so this holds for any link angles; the
  working mode only picks which of the two intersections the limb sits on, so it does not change
  the set. For the orthogonal design (alpha1 = alpha2 = 90 deg) every orientation with U_i not
  parallel to V_i is reachable.
* **distance to each singularity kind**, the model's own measures (the ``singularity`` Function,
  :func:`~shoulder_ctrl.kinematics.singularity_measures`) divided by their values at the home
  posture (R = I), so 1 means "as far as home" and 0 "singular": ``serial`` per limb (today
  |U_i x V_i|, the sine of the angle between base and platform axis), ``parallel`` (the inverse
  condition number of the matrix A of rows W_i x V_i, which loses rank at a parallel singularity)
  and ``euler`` (|cos beta|, the ZYX chart's own singularity, not one of the mechanism).
* **dexterity**: the inverse condition number 1 / kappa of the map J from the platform's angular
  velocity omega (fixed frame, rad/s) to the joint rates dtheta = J omega. All its entries are
  rad/rad, so no length scale enters. J = K E(psi)^-1 with K = d theta / d psi the model's
  ``velocity_map`` and omega = E(psi) dpsi (:func:`~shoulder_ctrl.kinematics.euler_rate_matrix`):
  the same map whatever Euler angles reach R (the tests check it), undefined only where the chart
  itself is (|cos beta| < :data:`~.analysis.CHART_TOL`; NaN there, counted as ``chart_singular``).
* **link clearance**: each link is a great-circle arc on the unit sphere, the frame link from U_i to
  W_i and the connecting link from W_i to V_i; ``link_angle`` is the least angle between arcs of
  different limbs (:func:`~.geometry.arc_distance`: exact for arcs shorter than pi). W_i is rebuilt from the
  joint angle, W_i = rotation about U_i by theta_i of W_i0 (the definition of theta_i).

The cone of tilt (:func:`~.geometry.cone_grid`): with k the torsion axis (the platform's axis of symmetry at
home by default, unit(sum V_i0)), e1 the fixed x axis projected off k (y if x is along k) and
e2 = k x e1, the orientation of tilt angle t in tilt direction phi and torsion s is
R = Rot(k x d(phi), t) Rot(k, s), d(phi) = cos(phi) e1 + sin(phi) e2: the platform's axis R k
leans by t towards d(phi), then the platform turns by s about it. In the frame (e1, e2, k) this is
Rz(phi) Ry(t) Rz(s - phi), ZYZ Euler angles (phi, t, s - phi), whose Haar measure is
sin(t) dphi dt d(s - phi); the change of variables has Jacobian 1, so
dV = sin(t) dt dphi ds and the cone's measure is 2 pi (1 - cos t_max) (s_max - s_min) (8 pi^2 for
the whole of SO(3)). The grid uses cells with these exact weights; the global conditioning index
(Gosselin & Angeles 1989) is GCI = sum_w (1/kappa) / sum_w over the cone's reachable cells. A
single torsion (s_min = s_max) gives the slice's own measure sin(t) dt dphi.
"""

from .analysis import (CHART_TOL, Curve, OrientationMeasures, WorkspaceResult, evaluate_orientations, home_measures,
                       velocity_jacobian, workspace)
from .geometry import (ConeGrid, arc_distance, chart, cone_grid, cone_margin, cone_measure, inverse_condition,
                       link_angle, point_arc_distance, tilt_torsion_angles, tilt_torsion_rotation, zyx_angles)
from .settings import (WORKSPACE_KEYS, WorkspaceSettings, default_torsion_axis, parse_angle_list,
                       workspace_settings)

__all__ = ["CHART_TOL", "Curve", "OrientationMeasures", "WorkspaceResult", "evaluate_orientations", "home_measures",
           "velocity_jacobian", "workspace", "ConeGrid", "arc_distance", "chart", "cone_grid", "cone_margin",
           "cone_measure", "inverse_condition", "link_angle", "point_arc_distance", "tilt_torsion_angles",
           "tilt_torsion_rotation", "zyx_angles", "WORKSPACE_KEYS", "WorkspaceSettings", "default_torsion_axis",
           "parse_angle_list", "workspace_settings"]
