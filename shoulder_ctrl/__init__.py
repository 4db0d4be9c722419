"""shoulder_ctrl: trajectories, controllers and motor selection for a 3-RRR spherical shoulder.

Start with :func:`load_problem`::

    import shoulder_ctrl
    problem = shoulder_ctrl.load_problem("problems/zhang2015_shoulder.toml")
    model = problem.model                   # CasADi Functions, built once
    tau = model.inverse_dynamics(psi, dpsi, ddpsi)      # casadi.Function
    tau = model.np.inverse_dynamics(psi, dpsi, ddpsi)   # numpy, shape (N, 3)

The stages live in subpackages: :mod:`shoulder_ctrl.timing` (``plan``), :mod:`shoulder_ctrl.tuning`
(``tune``), :mod:`shoulder_ctrl.simulation` (``simulate``), :mod:`shoulder_ctrl.motors` (``run_study``),
and :mod:`shoulder_ctrl.report` renders their results. Importing this package is cheap: the numeric
libraries (CasADi, numpy, ...) load on first use of a name that needs them.
"""

from __future__ import annotations

import importlib

from .errors import (ConvergenceError, InfeasibleError, InputError, ProblemFileError,
                     ShoulderCtrlError, SingularPostureError, SolverError)

__version__ = "0.1.0"

#: public name -> defining module, imported on first access (PEP 562)
_LAZY = {
    "load_problem": "problem", "Problem": "problem",
    "build_model": "model", "ShoulderModel": "model",
    "Mechanism": "mechanism", "RigidBody": "mechanism", "Actuators": "mechanism",
}

__all__ = [
    "load_problem", "build_model", "Problem", "ShoulderModel", "Mechanism", "RigidBody", "Actuators",
    "ShoulderCtrlError", "ProblemFileError", "InputError", "SingularPostureError", "ConvergenceError",
    "InfeasibleError", "SolverError", "__version__",
]


def __getattr__(name: str):
    if name in _LAZY:
        value = getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(_LAZY))
