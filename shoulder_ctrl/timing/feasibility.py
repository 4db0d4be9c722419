"""Explaining infeasibility: singular or zero-length paths, and limits gravity alone exceeds.

Every error is an :class:`~shoulder_ctrl.errors.InfeasibleError` naming the joint (or limb),
the path position s, the posture psi, what is needed and the limit.
"""

from __future__ import annotations

import weakref

import numpy as np

from ..errors import InfeasibleError, SingularPostureError
from ..paths import Path, problem_path
from .limits import Limits
from .path_dynamics import model_for


def check_path(model, path: Path, n: int = 1001) -> None:
    """Raise :class:`InfeasibleError` for a zero-length path or one through a singularity.

    The error names the limb (as ``joint``), the path position s and the posture.
    """
    s = np.linspace(0.0, 1.0, n)
    psi, p1, _ = path.evaluate(s)
    length = float(np.sum(np.linalg.norm(np.diff(psi, axis=0), axis=1)))
    if length < 1e-9:
        raise InfeasibleError(
            f"zero-length path: psi(s) = ({psi[0, 0]:.4f}, {psi[0, 1]:.4f}, {psi[0, 2]:.4f}) rad for all s "
            f"(length {length:.3g} rad): nothing to time", joint=None, s=0.0, psi=psi[0], needed=0.0, limit=0.0)
    serial, parallel, euler = model.np.singularity_measures(psi)
    from ..model import EULER_TOL, PARALLEL_TOL, SERIAL_TOL
    bad = (serial.min(axis=1) < SERIAL_TOL) | (parallel < PARALLEL_TOL) | (euler < EULER_TOL)
    if np.any(bad):
        k = int(np.argmax(bad))
        try:
            model.check_posture(psi[k])
        except SingularPostureError as exc:
            raise InfeasibleError(f"path at s = {s[k]:.4f} passes through a singular posture: {exc}",
                                  joint=exc.limb, s=float(s[k]), psi=psi[k], needed=exc.measure,
                                  limit={"serial": SERIAL_TOL, "parallel": PARALLEL_TOL}.get(exc.kind, EULER_TOL)
                                  ) from exc


def fixed_path_inputs(problem, path: Path | None, limits: Limits | None):
    """What a fixed-path method times: the shared model, the path (default: the problem's
    ``[path]``), the actuators and the limits (default: the actuators'), the path checked by
    :func:`check_path`.

    Returns
    -------
    model : ShoulderModel
    path : Path
    actuators : Actuators
    limits : Limits
    """
    model = model_for(problem)
    path = path or problem_path(problem)
    act = problem.mechanism.actuators
    limits = limits or Limits.from_actuators(act)
    checked = _CHECKED.setdefault(model, weakref.WeakSet())
    if path not in checked:            # a path of a model is checked once (it does not change)
        check_path(model, path)
        checked.add(path)
    return model, path, act, limits


#: per model, the paths that passed :func:`check_path` (by identity)
_CHECKED: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def _fmt_psi(psi) -> str:
    return f"({psi[0]:.4f}, {psi[1]:.4f}, {psi[2]:.4f}) rad"


def _static_error(co, s, limits: Limits, where) -> InfeasibleError:
    """The error for the grid point where gravity alone needs the most of a torque limit."""
    ratio = np.abs(co["c"]) / limits.max_torque
    k = where if where is not None else int(np.argmax(ratio.max(axis=1)))
    j = int(np.argmax(ratio[k]))
    need, lim = float(abs(co["c"][k, j])), float(limits.max_torque[j])
    return InfeasibleError(
        f"joint {j + 1} needs {need:.4g} N*m to hold posture psi = {_fmt_psi(co['psi'][k])} at s = {s[k]:.4f} "
        f"against gravity, but max_torque[{j}] = {lim:.4g} N*m", joint=j + 1, s=float(s[k]), psi=co["psi"][k],
        needed=need, limit=lim)



def _diagnose(co, s, limits: Limits, K) -> InfeasibleError:
    """Explain a failed toppra solve: where the controllable set became empty, and why."""
    ratio = np.abs(co["c"]) / limits.max_torque
    where = None
    if K is not None:
        bad = np.nonzero(np.isnan(K).any(axis=1))[0]
        if bad.size:
            where = int(bad.max())          # backward pass: the last stage it could not compute
    if ratio.max() > 1:
        k = int(np.argmax(ratio.max(axis=1)))
        return _static_error(co, s, limits, k)
    k = where if where is not None else int(np.argmax(ratio.max(axis=1)))
    j = int(np.argmax(ratio[k]))
    return InfeasibleError(
        f"no feasible timing found: toppra's controllable set is empty near s = {s[k]:.4f} (posture psi = "
        f"{_fmt_psi(co['psi'][k])}), where joint {j + 1} binds; gravity alone needs only "
        f"{abs(co['c'][k, j]):.4g} N*m of max_torque[{j}] = {limits.max_torque[j]:.4g} N*m there, so the "
        "velocity-dependent torque or the solver's conditioning is the cause, not a proof that no timing "
        "exists (method 'casadi' solves the same problem independently)",
        joint=j + 1, s=float(s[k]), psi=co["psi"][k], needed=float(abs(co["c"][k, j])),
        limit=float(limits.max_torque[j]))


def _check_rest_ends(co, s, limits, sd_start, sd_end):
    ratio = np.abs(co["c"]) / limits.max_torque
    for k, sd in ((0, sd_start), (len(s) - 1, sd_end)):
        if sd == 0 and ratio[k].max() > 1:
            raise _static_error(co, s, limits, k)


