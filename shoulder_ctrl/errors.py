"""Typed exceptions of shoulder_ctrl.

Every exception raised on purpose by the package derives from :class:`ShoulderCtrlError`
and also from the built-in exception that best describes it, so callers can catch either.
Messages are one line and name the quantity, its value and the rule it breaks.
"""

from __future__ import annotations

#: the longest message the command line prints, characters (values in it are cut at ~80 each)
MAX_MESSAGE_CHARS = 1000

_ESCAPES = {"\n": "\\n", "\r": "\\r", "\t": "\\t"}


def printable(text: object, limit: int = MAX_MESSAGE_CHARS) -> str:
    """``text`` made safe for a terminal: one printable line of at most ``limit`` characters.

    The one place a message is made safe: newlines, tabs, NUL, escape sequences and every other
    non-printable character (``str.isprintable``) are written as ``repr`` writes them (``\\n``,
    ``\\x1b``, ``\\u202e``), and a longer text is cut with ``... (N characters)``.

    Parameters
    ----------
    text : object
        A message (``str(text)`` is used).
    limit : int
        The largest length of the result.
    """
    text = str(text)
    out = "".join(ch if ch.isprintable() else _ESCAPES.get(ch) or repr(ch)[1:-1] for ch in text)
    if len(out) > limit:
        tail = f"... ({len(out)} characters)"
        out = out[:max(limit - len(tail), 0)] + tail
    return out


class ShoulderCtrlError(Exception):
    """Base class of all errors raised on purpose by shoulder_ctrl."""

    #: exit code used by the command line for this kind of error
    exit_code = 2


class ProblemFileError(ShoulderCtrlError, ValueError):
    """A problem, scenario or catalogue file is malformed (file, key path, value, rule)."""


class InputError(ShoulderCtrlError, ValueError):
    """A bad argument given to a function or to the command line."""


class SingularPostureError(ShoulderCtrlError, ValueError):
    """A posture is at or too near a singularity (names the limb and the kind)."""

    def __init__(self, message: str, *, limb: int | None = None, kind: str = "", measure: float = float("nan")):
        super().__init__(message)
        self.limb = limb
        self.kind = kind
        self.measure = measure


class ConvergenceError(ShoulderCtrlError, RuntimeError):
    """An iterative method (e.g. forward kinematics) did not converge."""

    exit_code = 1


class InfeasibleError(ShoulderCtrlError, RuntimeError):
    """No feasible solution exists (names the joint that binds and where on the path)."""

    exit_code = 1

    def __init__(self, message: str, *, joint: int | None = None, s: float | None = None,
                 psi=None, needed: float | None = None, limit: float | None = None):
        super().__init__(message)
        self.joint = joint
        self.s = s
        self.psi = psi
        self.needed = needed
        self.limit = limit


class SolverError(ShoulderCtrlError, RuntimeError):
    """A numerical solver failed (carries the solver's own status)."""

    exit_code = 1

    def __init__(self, message: str, *, status: str = ""):
        super().__init__(message)
        self.status = status
