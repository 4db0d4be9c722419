"""The tuning result and :func:`tune`, which designs and checks the gains of a problem.

:func:`tune` surveys the workspace (:mod:`.survey`), designs each joint's PD at its design
inertia and the computed-torque gains (:mod:`.design`), checks them over the survey, and
optionally compares an LQR (:mod:`.lqr`); it returns a :class:`TuningResult`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..criteria import criteria_for
from .design import JointDesign, design_computed_torque, design_pd, stability_limit
from .loop import SampledLoop, joint_loop
from .lqr import LQRComparison, lqr_comparison
from .plant import JointPlant
from .survey import (InertiaSurvey, check_gains, coupled_poles, dominant_pole_stats, scheduled_gains,
                     survey_region, workspace_inertia)
from .target import _CASES, DesignTarget
from .verdicts import judged


@dataclass(frozen=True)
class TuningResult:
    """Gains and the evidence they are good.

    Attributes
    ----------
    success : bool
        The design's own check passed (all loops stable at min / nominal / max inertia with
        positive margins, the coupled loop stable at every sampled posture) and no verdict failed.
    message : str
        The design's message, or the failing criteria with their values and thresholds.
    target : DesignTarget
    kp, kd : ndarray, shape (3,)
        Joint-space PD gains (PD + feedforward), N*m/rad, N*m*s/rad.
    joints : tuple of JointDesign
        The design of each joint at its design inertia.
    robustness : dict
        ``robustness[case][j]`` is the :class:`LoopFigures` of joint j at the case's inertia.
    survey : InertiaSurvey
    coupled_poles : ndarray, shape (N, nx), complex
        Closed-loop poles of the coupled loop at every surveyed posture.
    stable_all_postures : bool
    computed_torque : JointDesign
        Task-space gains (Kp = w_n^2, Kd = 2 zeta w_n, same on every axis).
    ct_stability_limit : dict
        {delay ticks: largest stable w_n, rad/s} for the computed-torque gains.
    friction : ndarray, shape (3,)
    verification : dict or None
        Simulated against predicted figures (filled by :func:`verify`).
    lqr : LQRComparison or None
        The LQR design on the linearised coupled model and its comparison with the PD
        (``tune(..., lqr=True)``).
    verdicts : tuple of Verdict
        Each criterion judged on these numbers (:func:`shoulder_ctrl.tuning.verdicts.tuning_verdicts`).
    criteria : dict
        The thresholds the verdicts used (:func:`shoulder_ctrl.criteria.criteria_for`).
    design_success, design_message : bool, str
        The design's own check alone, before the criteria.
    """

    success: bool
    message: str
    target: DesignTarget
    kp: np.ndarray
    kd: np.ndarray
    joints: tuple
    robustness: dict
    survey: InertiaSurvey
    coupled_poles: np.ndarray = field(repr=False)
    stable_all_postures: bool = False
    computed_torque: JointDesign | None = None
    ct_stability_limit: dict = field(default_factory=dict)
    friction: np.ndarray = field(default_factory=lambda: np.zeros(3))
    verification: dict | None = None
    problem_name: str = ""
    traces: tuple = field(default=(), repr=False, compare=False)
    scheduled_poles: np.ndarray | None = field(default=None, repr=False)
    lqr: LQRComparison | None = None
    verdicts: tuple = ()
    criteria: dict = field(default_factory=dict)
    design_success: bool = True
    design_message: str = ""

    @property
    def status(self) -> str:
        """The worst verdict: ``"pass"``, ``"warn"`` or ``"fail"`` (``"fail"`` too when the design's check failed)."""
        from ..criteria import worst
        return "fail" if not self.success else worst(self.verdicts)

    @property
    def gain_margin_db_min(self) -> float:
        return float(min(f.gain_margin_db for c in _CASES for f in self.robustness[c]))

    @property
    def phase_margin_deg_min(self) -> float:
        return float(min(f.phase_margin_deg for c in _CASES for f in self.robustness[c]))

    @property
    def bandwidth_hz(self) -> list[float]:
        """Closed-loop bandwidth of each joint at its design inertia, Hz."""
        return [j.figures.bandwidth_hz for j in self.joints]

    @property
    def coupled_spectral_radius(self) -> np.ndarray:
        """Largest closed-loop pole modulus of the coupled loop at each posture, shape (N,)."""
        return np.abs(self.coupled_poles).max(axis=1)

    def loops(self, case: str) -> list[SampledLoop]:
        """The sampled loop of each joint at the ``case`` ("min", "nominal", "max") effective inertia (3 loops)."""
        J = self.survey.effective(case)
        return [joint_loop(self.target, J[j], self.friction[j], self.kp[j], self.kd[j]) for j in range(3)]

    def computed_torque_loop(self) -> SampledLoop:
        """The sampled loop computed torque leaves (unit inertia, no friction) with its task-space gains."""
        ct = self.computed_torque
        return joint_loop(self.target, 1.0, 0.0, ct.kp, ct.kd)

    def gains(self) -> dict:
        """The gains as plain lists: {"pd_feedforward": {kp, kd}, "computed_torque": {kp, kd}}."""
        ct = self.computed_torque
        return {"pd_feedforward": {"kp": self.kp.tolist(), "kd": self.kd.tolist()},
                "computed_torque": {"kp": [ct.kp] * 3, "kd": [ct.kd] * 3},
                "rate_hz": self.target.rate_hz}

    def summary(self) -> dict:
        """The JSON summary (see the module docstring of :mod:`shoulder_ctrl.tuning`)."""
        ct = self.computed_torque
        rho = self.coupled_spectral_radius
        worst = int(np.argmax(rho))
        out = {
            "kp": self.kp, "kd": self.kd,
            "gain_margin_db_min": self.gain_margin_db_min,
            "phase_margin_deg_min": self.phase_margin_deg_min,
            "bandwidth_hz": self.bandwidth_hz,
            "stable_all_postures": self.stable_all_postures,
            "target": self.target.as_dict(),
            "design": [{"wn_rad_s": j.wn, "zeta": j.zeta, "bandwidth_max_hz": j.bandwidth_max_hz,
                        "wn_valid_range_rad_s": list(j.wn_range)} for j in self.joints],
            "robustness": {c: [f.as_dict() for f in self.robustness[c]] for c in _CASES},
            "coupled": {"n_postures": int(len(rho)), "max_pole_modulus": float(rho.max()),
                        "worst_posture": self.survey.psi[worst], "median_pole_modulus": float(np.median(rho)),
                        "dominant_poles": dominant_pole_stats(self.coupled_poles, self.target.sample_time)},
            "gain_scheduling": (None if self.scheduled_poles is None else
                                {"law": "kp_j(psi) = kp_j M_jj(psi) / M_jj(home), kd likewise",
                                 "dominant_poles": dominant_pole_stats(self.scheduled_poles, self.target.sample_time),
                                 "stable_all_postures": bool(np.abs(self.scheduled_poles).max() < 1)}),
            "workspace": self.survey.summary(),
            "computed_torque": {"kp": ct.kp, "kd": ct.kd, "wn_rad_s": ct.wn, "zeta": ct.zeta,
                                "figures": ct.figures.as_dict(),
                                "wn_stability_limit_rad_s": {str(k): v for k, v in self.ct_stability_limit.items()},
                                "wn_over_limit": ct.wn / self.ct_stability_limit[self.target.delay_ticks]},
            "lqr": None if self.lqr is None else self.lqr.summary(),
            "message": self.message,
            "status": self.status,
            "verdicts": [v.to_dict() for v in self.verdicts],
        }
        if self.verification is not None:
            out["verification"] = self.verification
        return out

    def to_toml(self) -> str:
        """The gains as a TOML fragment a scenario can include (``[controller]`` key names)."""
        def arr(v):
            return "[" + ", ".join(f"{x:.6g}" for x in v) + "]"
        ct = self.computed_torque
        t = self.target
        lines = [f"# gains designed by `shoulder-ctrl tune` for {self.problem_name or 'the problem'}",
                 f"# target: {t.describe()}",
                 f"# min gain margin {self.gain_margin_db_min:.3g} dB, min phase margin "
                 f"{self.phase_margin_deg_min:.3g} deg, stable at all {len(self.survey.psi)} sampled postures: "
                 f"{str(self.stable_all_postures).lower()}",
                 "",
                 "[controller]",
                 'kind = "pd_feedforward"',
                 f"kp = {arr(self.kp)}    # N*m/rad",
                 f"kd = {arr(self.kd)}    # N*m*s/rad",
                 "",
                 "[control]",
                 f"rate = {t.rate_hz:.1f}    # Hz: the rate the gains are designed for",
                 "",
                 f"# the design assumed {t.delay_ticks} tick(s) of delay between measurement and torque, "
                 + ("exact joint rates" if t.velocity == "exact" else
                    "joint rates from backward differences"
                    + (f" through a {t.velocity_filter_hz:g} Hz low-pass" if t.velocity_filter_hz else ""))
                 + f" and an actuator lag of {t.actuator_lag:g} s; in a scenario that is",
                 f"# [sensors] kind = \"encoders\", delay_ticks = {t.delay_ticks}"
                 + (f", velocity_cutoff = {t.velocity_filter_hz:g}" if t.velocity_filter_hz else "")
                 + (f" and [actuators] lag = {t.actuator_lag:g}" if t.actuator_lag else ""),
                 "",
                 "# computed torque (task space), for kind = \"computed_torque\" / \"qp_computed_torque\":",
                 f"# kp = {arr([ct.kp] * 3)}    # 1/s^2",
                 f"# kd = {arr([ct.kd] * 3)}    # 1/s",
                 ""]
        return "\n".join(lines)


def tune(problem, target: DesignTarget | None = None, *, trajectory=None, survey: InertiaSurvey | None = None,
         extent: float = math.pi / 4, lqr: bool = False, progress=None) -> TuningResult:
    """Design PD + feedforward and computed-torque gains for a problem, checked over the workspace.

    Parameters
    ----------
    problem : Problem
    target : DesignTarget, optional
        Defaults to ``DesignTarget()`` (10 Hz, damping 0.7, 1 kHz, one tick of delay).
    trajectory : object with ``duration`` and ``sample(t)``, optional
        Its postures join the workspace survey (default: the problem's motion, if any).
    survey : InertiaSurvey, optional
        A precomputed survey (default: :func:`~.survey.workspace_inertia` over the problem's ``[workspace]``
        cone when it has one (:func:`~.survey.survey_region`), else over +-``extent`` per Euler angle).
    lqr : bool
        Also design the LQR on the linearised coupled model at home and compare it with the PD
        (:func:`lqr_comparison`, matched to the PD's smallest design bandwidth; about 1 s).
    progress : callable(str), optional
        Called with the name of each step as it starts (survey, design, coupled poles, LQR, verdicts).

    Raises
    ------
    InputError
        If the target cannot be met (one line with the reason).
    """
    target = target or DesignTarget()
    step = progress or (lambda name: None)
    model = problem.model
    act = problem.mechanism.actuators
    if survey is None:
        step("workspace survey")
        survey = workspace_inertia(model, extent=extent, trajectory=trajectory if trajectory is not None
                                   else problem.motion, region=survey_region(problem))
    friction = np.asarray(act.viscous_friction, float)
    ts, d = target.sample_time, target.delay_ticks
    J_design = survey.effective(target.design_inertia)
    joints = []
    step("PD design per joint")
    for j in range(3):
        plant = JointPlant(float(J_design[j]), float(friction[j]), target.actuator_lag, ts, d)
        joints.append(design_pd(plant, target))
    kp = np.array([jd.kp for jd in joints])
    kd = np.array([jd.kd for jd in joints])
    step("robustness and coupled poles")
    robustness, poles, problems = check_gains(survey, friction, kp, kd, target)
    stable_all = bool(np.abs(poles).max() < 1.0)
    kps, kds = scheduled_gains(kp, kd, survey, survey.M_theta)
    sched = coupled_poles(survey.M_theta, survey.G_theta, friction, kps, kds, target)
    ct = design_computed_torque(target)
    limits = {k: stability_limit(ct.zeta, target.rate_hz, k, target.actuator_lag, target.velocity,
                                 target.filter_pole) for k in sorted({0, 1, 2, d})}
    success = not problems
    msg = (f"designed for {target.describe()}; stable at min/nominal/max inertia and at all "
           f"{len(survey.psi)} sampled postures" if success else "; ".join(problems))
    cmp = None
    if lqr:
        step("LQR comparison")
        cmp = lqr_comparison(survey, friction, kp, kd, target, float(min(j.figures.bandwidth_hz for j in joints)),
                             model=model, pd_poles=poles)
    result = TuningResult(success, msg, target, kp, kd, tuple(joints), robustness, survey, poles, stable_all, ct,
                          limits, friction, None, problem.name, scheduled_poles=sched, lqr=cmp,
                          design_success=success, design_message=msg)
    step("verdicts")
    return judged(result, criteria_for(problem))
