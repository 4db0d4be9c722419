"""Verdicts with explicit thresholds: pass / warn / fail, each with the number that decided it.

Every stage of the main job judges its own figures against documented criteria. Defaults are in
:data:`DEFAULT_CRITERIA`; a problem file overrides any of them in a ``[criteria]`` table::

    [criteria]
    phase_margin_deg = 40.0      # demand more phase margin than the default 30 deg

A criterion passes when its value is on the good side of the threshold, warns when it passes by
less than ``warn_band`` (relative to the threshold; 10 % by default), and fails otherwise. A value
that could not be computed (NaN) fails, with the reason in ``detail``.

Example
-------
>>> v = judge("phase_margin_deg", 48.5, 30.0, rule=">= 30 deg")
>>> v.status, v.line()
('pass', 'pass  phase_margin_deg = 48.5 (>= 30 deg)')
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Iterable, Mapping

#: the statuses, best first
STATUSES = ("pass", "warn", "fail", "skipped")

#: documented default thresholds, overridable per problem in ``[criteria]``. Units in the names.
DEFAULT_CRITERIA: dict[str, float] = {
    # tuning (PD + feedforward loop at the control rate, one tick of delay)
    "gain_margin_db": 6.0,              # worst over min / nominal / max joint inertia, >=
    "phase_margin_deg": 30.0,           # worst over the inertia cases, >=
    "least_damping": 0.3,               # least damping ratio of the coupled loop over the workspace, >=
    "max_pole_modulus": 0.995,          # largest closed-loop pole modulus over postures, <=
    "bandwidth_agreement": 0.2,         # |predicted - simulated| / simulated bandwidth, <=
    # tracking under realistic sensing (encoders, one tick of delay, differenced velocity)
    "max_tracking_error_deg": 1.0,      # max orientation error along the planned motion, <=
    "saturated_fraction": 0.01,         # fraction of control ticks with a saturated joint torque, <=
    "feedback_torque_headroom": 0.1,    # (max_torque - peak |tau_ff|) / max_torque left for feedback, >=
    # motors (every check is a ratio of rating to need)
    "motor_margin": 1.0,                # peak, RMS, thermal and speed margins of the chosen drive, >=
}

#: the direction of each default criterion: True when a larger value is better
HIGHER_IS_BETTER: dict[str, bool] = {
    "gain_margin_db": True, "phase_margin_deg": True, "least_damping": True, "max_pole_modulus": False,
    "bandwidth_agreement": False, "max_tracking_error_deg": False, "saturated_fraction": False,
    "feedback_torque_headroom": True, "motor_margin": True,
}

#: relative band inside which a passing value only warns
WARN_BAND = 0.1


@dataclass(frozen=True)
class Verdict:
    """One criterion's outcome.

    Attributes
    ----------
    name : str
        The criterion, with its unit in the name (e.g. ``"phase_margin_deg"``).
    status : str
        ``"pass"``, ``"warn"``, ``"fail"`` or ``"skipped"``.
    value : float
        The number that decided it (NaN when it could not be computed or the check was skipped).
    threshold : float
        The threshold it was compared with.
    rule : str
        The rule in words, e.g. ``">= 30 deg (worst over min/nominal/max inertia)"``.
    detail : str
        Why, when it is not a plain comparison (NaN, skipped, what binds).
    stage : str
        The main job's stage that judged it (``"tune"``, ...; empty outside the main job).
    """

    name: str
    status: str
    value: float
    threshold: float
    rule: str
    detail: str = ""
    stage: str = ""

    def line(self) -> str:
        """One line for a terminal: ``pass  phase_margin_deg = 48.5 (>= 30 deg)`` (``fail  tune: ...``
        when judged by a stage of the main job)."""
        value = "n/a" if not math.isfinite(self.value) else f"{self.value:.4g}"
        text = f"{self.status:<5} {self.stage + ': ' if self.stage else ''}{self.name} = {value} ({self.rule})"
        return f"{text}: {self.detail}" if self.detail else text

    def to_dict(self) -> dict:
        """JSON-able form (NaN becomes None)."""
        return {"name": self.name, "status": self.status,
                "value": self.value if math.isfinite(self.value) else None,
                "threshold": self.threshold if math.isfinite(self.threshold) else None,
                "rule": self.rule, "detail": self.detail, "stage": self.stage}


def judge(name: str, value: float, threshold: float, *, higher_is_better: bool | None = None,
          warn_band: float = WARN_BAND, rule: str | None = None, detail: str = "") -> Verdict:
    """Compare ``value`` with ``threshold`` and return the :class:`Verdict`.

    Parameters
    ----------
    name : str
        Criterion name (unit in the name).
    value, threshold : float
        The figure and its threshold, same unit.
    higher_is_better : bool, optional
        Direction; default from :data:`HIGHER_IS_BETTER` (True for unknown names).
    warn_band : float
        A pass by less than ``warn_band * max(|threshold|, tiny)`` is a warning.
    rule : str, optional
        The rule in words; default ``">= threshold"`` or ``"<= threshold"``.
    detail : str
        Extra explanation shown beside the verdict.
    """
    if higher_is_better is None:
        higher_is_better = HIGHER_IS_BETTER.get(name, True)
    if rule is None:
        rule = f"{'>=' if higher_is_better else '<='} {threshold:g}"
    value = float(value)
    if not math.isfinite(value):
        return Verdict(name, "fail", value, threshold, rule, detail or "could not be computed")
    margin = (value - threshold) if higher_is_better else (threshold - value)
    if margin < 0:
        status = "fail"
    elif margin < warn_band * max(abs(threshold), 1e-12) and threshold != 0:
        status = "warn"
    else:
        status = "pass"
    return Verdict(name, status, value, threshold, rule, detail)


def skipped(name: str, reason: str, threshold: float = math.nan, rule: str = "") -> Verdict:
    """A criterion that does not apply here, with the reason."""
    return Verdict(name, "skipped", math.nan, threshold, rule or "not applicable", reason)


def incomplete(status: str, reason: str) -> Verdict:
    """The verdict of a stage whose computation did not complete (a solver failure, an infeasible plan,
    a run that stopped): criterion ``stage_completed``, no number, ``reason`` in ``detail``."""
    return Verdict("stage_completed", status, math.nan, math.nan,
                   "the stage's computation completes (solver converged, plan feasible, runs finished)",
                   reason or "failed")


def ordered(verdicts: Iterable[Verdict]) -> tuple[Verdict, ...]:
    """``verdicts`` worst first: every fail, then every warn, pass, skipped (stable within a status)."""
    rank = {s: k for k, s in enumerate(("fail", "warn", "pass", "skipped"))}
    return tuple(sorted(verdicts, key=lambda v: rank.get(v.status, len(rank))))


def worst(verdicts: Iterable[Verdict]) -> str:
    """The worst status among ``verdicts`` (``"fail"`` > ``"warn"`` > ``"pass"``); skipped ones are ignored.

    Returns ``"skipped"`` when every verdict was skipped (or there are none).
    """
    statuses = {v.status for v in verdicts} - {"skipped"}
    for s in ("fail", "warn", "pass"):
        if s in statuses:
            return s
    return "skipped"


def criteria_for(problem) -> dict[str, float]:
    """The thresholds for ``problem``: :data:`DEFAULT_CRITERIA` overridden by its ``[criteria]`` table."""
    merged = dict(DEFAULT_CRITERIA)
    merged.update(getattr(problem, "criteria", None) or {})
    return merged


def validate_criteria(table: Mapping, where: str = "criteria") -> dict[str, float]:
    """Check a ``[criteria]`` table: known names, finite numbers; return it as floats.

    Raises
    ------
    ProblemFileError
        Naming the key, the value and the rule (with a did-you-mean for a mistyped name).
    """
    import difflib

    from .errors import ProblemFileError
    out = {}
    for key, value in table.items():
        if key not in DEFAULT_CRITERIA:
            close = difflib.get_close_matches(key, DEFAULT_CRITERIA, n=1)
            hint = f" (did you mean '{close[0]}'?)" if close else f" (known: {', '.join(DEFAULT_CRITERIA)})"
            raise ProblemFileError(f"{where}.{key}: unknown criterion{hint}")
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ProblemFileError(f"{where}.{key} = {value!r}: must be a finite number")
        if key != "gain_margin_db" and key != "phase_margin_deg" and value < 0:
            raise ProblemFileError(f"{where}.{key} = {value!r}: must be >= 0")
        out[key] = float(value)
    return out
