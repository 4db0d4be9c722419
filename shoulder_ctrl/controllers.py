"""Control laws for the shoulder: pure functions of an estimate and a reference point.

Every controller has the same small interface and knows nothing of the simulator::

    tau = controller.torque(t, estimate, reference)     # ndarray (3,), N*m at the joints

with an :class:`Estimate` (psi, dpsi, theta, dtheta: what the sensors and the estimator give)
and a :class:`ReferencePoint` (psi, dpsi, ddpsi of the reference at time t). The laws that are
plain expressions also expose :attr:`Controller.law`, a ``casadi.Function``
``(psi, dpsi, theta, dtheta, psi_ref, dpsi_ref, ddpsi_ref) -> tau`` built symbolically from the
controller's model, so the simulator can fold the law into one compiled Function per control
tick; :meth:`torque` evaluates the same Function, so both paths compute the same law.
:attr:`Controller.law_p` is the same law with the gains as an input instead of constants,
``(psi, dpsi, theta, dtheta, psi_ref, dpsi_ref, ddpsi_ref, p) -> tau`` with
``p = controller.params`` (the same operations on the same numbers, so the same torques bit
for bit): the simulator compiles one tick per kind of law and model and feeds it the gains.

============================  ==================================================================
:class:`PDFeedforward`        joint space, the law servo drives run:
                              tau = tau_ff(ref) + Kp wrap(theta_ref - theta) + Kd (dtheta_ref - dtheta),
                              tau_ff = inverse_dynamics(psi_ref, dpsi_ref, ddpsi_ref)
:class:`ComputedTorque`       task space: a = ddpsi_ref + Kd (dpsi_ref - dpsi) + Kp wrap(psi_ref - psi),
                              tau = inverse_dynamics(psi, dpsi, a) = K^-T (M a + c + g) + friction
:class:`QPComputedTorque`     the achievable acceleration closest to the computed-torque ``a``
                              under the torque limits, one OSQP QP per tick (warm-started)
:class:`ZeroTorque`           tau = 0 (free motion; energy checks)
============================  ==================================================================

Gains: ``kp``, ``kd`` of shape (3,). Joint space: N*m/rad and N*m*s/rad. Task space: 1/s^2 and
1/s (for a critically damped axis of bandwidth w: kp = w^2, kd = 2 w). :func:`default_gains`
derives joint-space gains of a given bandwidth from the joint inertia at the home posture.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from .batch import FastCall
from .codegen import compiled
from .errors import InputError

CONTROLLER_KINDS = ("pd_feedforward", "computed_torque", "qp_computed_torque", "zero_torque")


@dataclass(frozen=True)
class Estimate:
    """The state the controller sees (from sensors and estimation, or exact).

    Attributes
    ----------
    psi, dpsi : ndarray, shape (3,)
        Platform ZYX Euler angles (rad) and their rates (rad/s).
    theta, dtheta : ndarray, shape (3,)
        Actuated joint angles (rad) and rates (rad/s).
    """

    psi: np.ndarray
    dpsi: np.ndarray
    theta: np.ndarray
    dtheta: np.ndarray


@dataclass(frozen=True)
class ReferencePoint:
    """The reference at one time: psi (rad), dpsi (rad/s), ddpsi (rad/s^2), each shape (3,)."""

    psi: np.ndarray
    dpsi: np.ndarray
    ddpsi: np.ndarray


def _wrap(x):
    return ca.atan2(ca.sin(x), ca.cos(x))


def _gain(name: str, value, unit: str) -> np.ndarray:
    g = np.asarray(value, float)
    if g.ndim == 0:
        g = np.full(3, float(g))
    if g.shape != (3,):
        raise InputError(f"{name} = {g.tolist()}: must be one number or 3 numbers ({unit})")
    for i, v in enumerate(g):
        if not np.isfinite(v) or v < 0:
            raise InputError(f"{name}[{i}] = {v:g} {unit}: must be finite and >= 0")
    return g


_LAW_INPUTS = ["psi", "dpsi", "theta", "dtheta", "psi_ref", "dpsi_ref", "ddpsi_ref"]


class Controller:
    """Base class: a control law ``torque(t, estimate, reference) -> tau``.

    Attributes
    ----------
    name : str
        The kind, one of :data:`CONTROLLER_KINDS`.
    model : ShoulderModel
        The controller's model (may differ from the plant's).
    law : casadi.Function or None
        The symbolic law (see the module docstring); None for laws that need per-tick Python
        (the QP).
    """

    name = "controller"
    law: ca.Function | None = None

    def __init__(self, model):
        self.model = model
        self._law_c = None
        self._law_p = None

    def _law(self, gains, **s):
        """The law's torque (SX (3,)) with ``gains`` (DM constants or SX inputs, :attr:`params` order)."""
        raise NotImplementedError

    def _build(self, expr_fn) -> ca.Function:
        s = {k: ca.SX.sym(k, 3) for k in _LAW_INPUTS}
        tau = expr_fn(**s)
        return ca.Function(f"law_{self.name}", [s[k] for k in _LAW_INPUTS], [tau], _LAW_INPUTS, ["tau"],
                           {"cse": True})

    @property
    def params(self) -> np.ndarray:
        """The parameters :attr:`law_p` takes, shape (n_p,): (kp, kd) (6,) for the PD and
        computed-torque laws (their units), (0,) for a law without any."""
        return np.zeros(0)

    @property
    def law_p(self) -> ca.Function | None:
        """:attr:`law` with :attr:`params` as its last input ``p`` instead of constants, or None.

        ``law_p(psi, dpsi, theta, dtheta, psi_ref, dpsi_ref, ddpsi_ref, p) -> tau`` (each (3,),
        p (n_p,)): the same expression as :attr:`law`, each gain multiplying where its constant
        does, so ``law_p(..., params)`` equals ``law(...)`` bit for bit. It depends only on the
        kind and the model (built once per controller), so one compiled loop serves every gain.
        """
        if self.law is None:
            return None
        if self._law_p is None:
            s = {k: ca.SX.sym(k, 3) for k in _LAW_INPUTS}
            p = ca.SX.sym("p", len(self.params))
            tau = self._law(tuple(p[3 * i:3 * i + 3] for i in range(len(self.params) // 3)), **s)
            self._law_p = ca.Function(f"law_p_{self.name}", [s[k] for k in _LAW_INPUTS] + [p], [tau],
                                      _LAW_INPUTS + ["p"], ["tau"], {"cse": True})
        return self._law_p

    def reset(self) -> None:
        """Forget any per-run state (warm starts, statistics)."""

    def pending_compilations(self) -> list:
        """What :meth:`torque` compiles on its first call, not compiled yet, so a caller can compile it
        with other Functions at once: ``[(ident, build, install)]`` (``build()`` the casadi.Function,
        ``install(compiled)`` keeps it; see :func:`shoulder_ctrl.simulation.cache.compile_pending`)."""
        if self._law_c is not None or self.law is None:
            return []

        def install(fun):
            if self._law_c is None:
                self._law_c = FastCall(fun)
        return [((id(self), "law"), lambda: self.law, install)]

    def torque(self, t: float, estimate: Estimate, reference: ReferencePoint) -> np.ndarray:
        """Joint torques, shape (3,), N*m, for the estimate and reference at time ``t`` (s)."""
        if self._law_c is None:
            self._law_c = FastCall(compiled(self.law))
        out = self._law_c(estimate.psi, estimate.dpsi, estimate.theta, estimate.dtheta,
                          reference.psi, reference.dpsi, reference.ddpsi)[0]
        return out.copy()

    def describe(self) -> dict:
        return {"kind": self.name}


class ZeroTorque(Controller):
    """tau = 0 at every joint (free motion under gravity)."""

    name = "zero_torque"

    def __init__(self, model):
        super().__init__(model)
        self.law = self._build(lambda **s: self._law((), **s))

    def _law(self, gains, **s):
        return ca.SX.zeros(3)


class PDFeedforward(Controller):
    """Joint-space PD plus inverse-dynamics feedforward along the reference.

    tau = C(ID(psi_ref, dpsi_ref, ddpsi_ref)) + kp * wrap(theta_ref - theta) + kd * (dtheta_ref - dtheta),
    theta_ref = ik(psi_ref), dtheta_ref = K(psi_ref) dpsi_ref; C the command for a joint torque through the
    model's drives (identity for lossless ones, the gear efficiency compensated otherwise:
    :func:`shoulder_ctrl.drives.command_for` at dtheta_ref).

    Parameters
    ----------
    model : ShoulderModel
    kp : array_like, shape (3,) or scalar
        N*m/rad.
    kd : array_like, shape (3,) or scalar
        N*m*s/rad.
    """

    name = "pd_feedforward"

    def __init__(self, model, kp, kd):
        super().__init__(model)
        self.kp = _gain("kp", kp, "N*m/rad")
        self.kd = _gain("kd", kd, "N*m*s/rad")
        self.law = self._build(lambda **s: self._law((ca.DM(self.kp), ca.DM(self.kd)), **s))

    def _law(self, gains, psi, dpsi, theta, dtheta, psi_ref, dpsi_ref, ddpsi_ref):
        kp_, kd_ = gains
        m = self.model
        theta_ref = m.ik(psi_ref)
        dtheta_ref = m.joint_rates(psi_ref, dpsi_ref)
        tau_ff = m.inverse_dynamics(psi_ref, dpsi_ref, ddpsi_ref)
        return _through_drive(m, tau_ff + kp_ * _wrap(theta_ref - theta) + kd_ * (dtheta_ref - dtheta), dtheta)

    @property
    def params(self) -> np.ndarray:
        """(kp, kd), shape (6,): N*m/rad, N*m*s/rad."""
        return np.concatenate([self.kp, self.kd])

    def describe(self) -> dict:
        return {"kind": self.name, "kp": self.kp.tolist(), "kd": self.kd.tolist()}


def _through_drive(model, tau, dtheta):
    """The command for the joint torque ``tau`` through the model's drives: ``tau`` itself for lossless
    drives (the law's expression as it always was), else :func:`shoulder_ctrl.drives.command_for` at the
    joint rate ``dtheta`` (the gear's efficiency compensated: eta^2 of the torque while the load
    back-drives the gear, where the plant delivers command / eta^2)."""
    act = model.mechanism.actuators if model.mechanism is not None else None
    if act is None or not act.has_losses:
        return tau
    from .drives import command_for
    return command_for(tau, dtheta, act.efficiency, act.coulomb_smoothing)


def _drive_divisors(model, dtheta):
    """(d_pos, d_neg), SX (3,): :func:`shoulder_ctrl.drives.command_divisors` of the model's drives at
    the joint rate ``dtheta``; ones for lossless drives."""
    act = model.mechanism.actuators if model.mechanism is not None else None
    if act is None or not act.has_losses:
        return ca.DM.ones(3), ca.DM.ones(3)
    from .drives import command_divisors
    return command_divisors(dtheta, act.efficiency, act.coulomb_smoothing)


def _through_divisors(tau, d_pos, d_neg):
    """The command for the joint torque ``tau`` (3,) with :func:`_drive_divisors`' values (numpy)."""
    return np.where(tau > 0, tau / d_pos, np.where(tau < 0, tau / d_neg, tau))


def _ct_acceleration(kp, kd, psi, dpsi, psi_ref, dpsi_ref, ddpsi_ref):
    # kp, kd: DM constants or SX inputs (3,)
    return ddpsi_ref + kd * (dpsi_ref - dpsi) + kp * _wrap(psi_ref - psi)


class ComputedTorque(Controller):
    """Task-space computed torque on the estimated state.

    a = ddpsi_ref + kd (dpsi_ref - dpsi) + kp wrap(psi_ref - psi),
    tau = C(K^-T [M a + c + g] + friction(dtheta)) = C(inverse_dynamics(psi, dpsi, a))

    (the model's friction, if any, is compensated too; C as in :class:`PDFeedforward`, at the
    estimated joint rate).

    Parameters
    ----------
    model : ShoulderModel
    kp : array_like, shape (3,) or scalar
        1/s^2.
    kd : array_like, shape (3,) or scalar
        1/s.
    """

    name = "computed_torque"

    def __init__(self, model, kp, kd):
        super().__init__(model)
        self.kp = _gain("kp", kp, "1/s^2")
        self.kd = _gain("kd", kd, "1/s")
        self.law = self._build(lambda **s: self._law((ca.DM(self.kp), ca.DM(self.kd)), **s))

    def _law(self, gains, psi, dpsi, theta, dtheta, psi_ref, dpsi_ref, ddpsi_ref):
        a = _ct_acceleration(*gains, psi, dpsi, psi_ref, dpsi_ref, ddpsi_ref)
        return _through_drive(self.model, self.model.inverse_dynamics(psi, dpsi, a), dtheta)

    @property
    def params(self) -> np.ndarray:
        """(kp, kd), shape (6,): 1/s^2, 1/s."""
        return np.concatenate([self.kp, self.kd])

    def describe(self) -> dict:
        return {"kind": self.name, "kp": self.kp.tolist(), "kd": self.kd.tolist()}


@dataclass
class QPStats:
    """Per-run statistics of :class:`QPComputedTorque` (times in s)."""

    solve_times: list = field(default_factory=list)     # wall time of each osqp solve()
    iterations: list = field(default_factory=list)      # OSQP iterations of each solve
    active: int = 0              # ticks where the unconstrained command was infeasible
    failures: int = 0            # ticks where OSQP did not report "solved"
    max_clip: float = 0.0        # largest torque-limit excess of the QP solution before clipping, N*m
    skipped: int = 0             # ticks without a solve: the computed torque was within the limits

    def summary(self) -> dict:
        st = np.asarray(self.solve_times, float)
        it = np.asarray(self.iterations, float)
        n = len(st)
        return {
            "ticks": n + int(self.skipped),
            "solved_ticks": n,
            "solve_time_median_s": float(np.median(st)) if n else None,
            "solve_time_p99_s": float(np.percentile(st, 99)) if n else None,
            "solve_time_max_s": float(st.max()) if n else None,
            "iterations_median": float(np.median(it)) if n else None,
            "iterations_max": int(it.max()) if n else None,
            "active_ticks": int(self.active),
            "failures": int(self.failures),
            "max_clip_Nm": float(self.max_clip),
        }


class QPComputedTorque(Controller):
    """Torque-limit-aware computed torque: one small QP per tick, solved by OSQP.

    With tau(a) = A a + b the torque the model needs for task acceleration a at the estimated
    state (A = K^-T M, b = K^-T (c + g) + friction), the law solves::

        minimise    1/2 (a - a_ct)^T W (a - a_ct)
        subject to  -tau_max <= A a + b <= tau_max

    where a_ct is the computed-torque acceleration (see :class:`ComputedTorque`) and W is the
    identity (``weight="identity"``, rad/s^2) or the task inertia M (``weight="mass"``). It
    returns the command for tau = A a* + b through the model's drives, as :class:`ComputedTorque`
    does (:func:`~shoulder_ctrl.drives.command_for` at the joint rate K dpsi: with gear losses the
    limits bound the command, so the bounds on tau are tau_max times that rate's divisors),
    clipped to the limits (the clip only removes OSQP's tolerance, its
    size is recorded in :attr:`stats`). When the unconstrained command is feasible the QP's
    answer is the computed torque itself (W is positive definite), so it is returned without a
    solve (``stats.skipped`` counts those ticks). The solver is set up at the first tick that
    needs it and warm-started from the previous solve; every solve's wall time is recorded. With exact state, ``simulate`` runs this
    law in C with OSQP's generated solver (:mod:`shoulder_ctrl.simulation.qp_compiled`: the same
    updates and solves, the same torques to rounding; ``method="python"`` keeps this class's loop).

    Parameters
    ----------
    model : ShoulderModel
    kp, kd : array_like, shape (3,) or scalar
        1/s^2 and 1/s.
    tau_max : array_like, shape (3,), optional
        Torque limits, N*m (default: the model's actuators).
    weight : {"identity", "mass"}
    eps : float
        OSQP's absolute and relative tolerance.
    """

    name = "qp_computed_torque"
    law = None

    def __init__(self, model, kp, kd, tau_max=None, weight: str = "identity", eps: float = 1e-7):
        super().__init__(model)
        import osqp  # noqa: F401  (fail early if missing)
        self.kp = _gain("kp", kp, "1/s^2")
        self.kd = _gain("kd", kd, "1/s")
        tmax = model.mechanism.actuators.max_torque if tau_max is None else tau_max
        self.tau_max = np.asarray(tmax, float).reshape(3)
        if np.any(~(self.tau_max > 0)):
            raise InputError(f"tau_max = {self.tau_max.tolist()} N*m: every limit must be > 0")
        if weight not in ("identity", "mass"):
            raise InputError(f"weight = {weight!r}: must be 'identity' or 'mass'")
        if not eps > 0:
            raise InputError(f"eps = {eps:g}: must be > 0")
        self.weight = weight
        self.eps = float(eps)
        m = model
        s = {k: ca.SX.sym(k, 3) for k in ("psi", "dpsi", "psi_ref", "dpsi_ref", "ddpsi_ref")}
        a_sym = ca.SX.sym("a", 3)
        a_ct = _ct_acceleration(ca.DM(self.kp), ca.DM(self.kd), s["psi"], s["dpsi"], s["psi_ref"], s["dpsi_ref"],
                                s["ddpsi_ref"])
        tau = m.inverse_dynamics(s["psi"], s["dpsi"], a_sym)
        A = ca.jacobian(tau, a_sym)                           # K^-T M (tau is affine in a)
        b = ca.substitute(tau, a_sym, ca.DM.zeros(3))
        W = m.mass_matrix(s["psi"]) if weight == "mass" else ca.DM.eye(3)
        dp, dn = _drive_divisors(m, m.joint_rates(s["psi"], s["dpsi"]))
        self.qp_data = ca.Function("qp_data", [s["psi"], s["dpsi"], s["psi_ref"], s["dpsi_ref"], s["ddpsi_ref"]],
                                   [a_ct, ca.densify(A), b, ca.densify(W), dp, dn],
                                   ["psi", "dpsi", "psi_ref", "dpsi_ref", "ddpsi_ref"],
                                   ["a_ct", "A", "b", "W", "d_pos", "d_neg"], {"cse": True})
        self._data_c = None
        self.reset()

    def reset(self) -> None:
        self.stats = QPStats()
        self._solver = None
        self._core = None

    def _setup(self, P_upper: np.ndarray, qv, A: np.ndarray, lo, hi):
        import osqp
        from scipy import sparse
        P = sparse.triu(sparse.csc_matrix(np.ones((3, 3))), format="csc")
        P.data = P_upper
        Am = sparse.csc_matrix(np.ones((3, 3)))
        Am.data = A.flatten(order="F")
        self._solver = osqp.OSQP()
        self._solver.setup(P, qv, Am, lo, hi, verbose=False, warm_starting=True, polishing=False,
                           eps_abs=self.eps, eps_rel=self.eps, max_iter=4000)
        # the compiled solver behind the Python object: the same update and solve calls without
        # the wrapper's per-call bookkeeping (its derivative cache and a namespace of every info
        # field); the bounds are finite (tau_max - b), so the wrapper's clip at OSQP_INFTY is moot
        self._core = getattr(self._solver, "_solver", None)
        if self._core is None or not all(hasattr(self._core, k) for k in ("update_data_vec", "update_data_mat",
                                                                         "solve", "info", "solution")):
            self._core = None

    def pending_compilations(self) -> list:
        """The QP data Function :meth:`torque` compiles on its first call (see :meth:`Controller.pending_compilations`)."""
        if self._data_c is not None:
            return []

        def install(fun):
            if self._data_c is None:
                self._data_c = FastCall(fun)
        return [((id(self), "qp_data"), lambda: self.qp_data, install)]

    def torque(self, t: float, estimate: Estimate, reference: ReferencePoint) -> np.ndarray:
        """Joint torques, shape (3,), N*m, within the limits (see the class docstring)."""
        import osqp
        if self._data_c is None:
            self._data_c = FastCall(compiled(self.qp_data))
        a_ct, Ax, b, Wx, dp, dn = (v.copy() for v in self._data_c(
            estimate.psi, estimate.dpsi, reference.psi, reference.dpsi, reference.ddpsi))
        A, W = Ax.reshape(3, 3, order="F"), Wx.reshape(3, 3, order="F")   # Ax, Wx: column-major
        cmd_ct = _through_divisors(A @ a_ct + b, dp, dn)
        active = bool(np.any(np.abs(cmd_ct) > self.tau_max))
        if not active and np.all(np.isfinite(cmd_ct)):
            # within the limits, the computed torque is the QP's optimum (W is positive definite)
            self.stats.skipped += 1
            return np.clip(cmd_ct, -self.tau_max, self.tau_max)
        # the upper triangle in CSC order: (0,0), (0,1), (1,1), (0,2), (1,2), (2,2)
        P_upper = Wx[[0, 3, 4, 6, 7, 8]]
        qv = -W @ a_ct
        # |command| <= tau_max as bounds on the joint torque: command = tau / d_pos (tau > 0), tau / d_neg
        lo, hi = -self.tau_max * dn - b, self.tau_max * dp - b
        if self._solver is None:
            self._setup(P_upper, qv, A, lo, hi)
        elif self._core is not None:
            self._core.update_data_vec(q=qv, l=lo, u=hi)
            self._core.update_data_mat(P_x=P_upper, P_i=None, A_x=Ax, A_i=None)
        else:
            self._solver.update(q=qv, l=lo, u=hi, Px=P_upper, Ax=Ax)
        if active:
            self.stats.active += 1
        t0 = time.perf_counter()
        if self._core is not None:
            self._core.solve()
            info, x = self._core.info, self._core.solution.x
        else:
            res = self._solver.solve(raise_error=False)
            info, x = res.info, res.x
        self.stats.solve_times.append(time.perf_counter() - t0)
        self.stats.iterations.append(int(info.iter))
        if info.status_val != osqp.SolverStatus.OSQP_SOLVED or not np.all(np.isfinite(x)):
            # fall back to the saturated computed torque for this tick, and say so in the stats
            self.stats.failures += 1
            return np.clip(cmd_ct, -self.tau_max, self.tau_max)
        cmd = _through_divisors(A @ x + b, dp, dn)
        excess = float(np.max(np.abs(cmd) - self.tau_max))
        self.stats.max_clip = max(self.stats.max_clip, excess)
        return np.clip(cmd, -self.tau_max, self.tau_max)

    def describe(self) -> dict:
        return {"kind": self.name, "kp": self.kp.tolist(), "kd": self.kd.tolist(),
                "tau_max": self.tau_max.tolist(), "weight": self.weight, "eps": self.eps}


def default_gains(model, kind: str, bandwidth: float = 30.0, damping: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Gains of a critically damped (``damping`` = 1) loop of ``bandwidth`` rad/s per axis.

    Joint space (``pd_feedforward``): kp = w^2 diag(M_theta(0)), kd = 2 zeta w diag(M_theta(0)),
    with M_theta the joint inertia at the home posture. Task space (``computed_torque``,
    ``qp_computed_torque``): kp = w^2, kd = 2 zeta w.

    Returns
    -------
    kp, kd : ndarray, shape (3,)
    """
    if not bandwidth > 0 or not damping > 0:
        raise InputError(f"bandwidth = {bandwidth:g} rad/s, damping = {damping:g}: both must be > 0")
    w = float(bandwidth)
    if kind == "pd_feedforward":
        inertia = np.diag(model.np.joint_inertia(np.zeros(3)))
        return w**2 * inertia, 2 * damping * w * inertia
    if kind in ("computed_torque", "qp_computed_torque"):
        return np.full(3, w**2), np.full(3, 2 * damping * w)
    raise InputError(f"controller kind = {kind!r}: must be one of {', '.join(CONTROLLER_KINDS[:3])}")


def make_controller(kind: str, model, kp=None, kd=None, **options) -> Controller:
    """Build a controller by kind (see :data:`CONTROLLER_KINDS`); options go to its constructor."""
    if kind == "zero_torque":
        return ZeroTorque(model)
    if kind not in CONTROLLER_KINDS:
        raise InputError(f"controller kind = {kind!r}: must be one of {', '.join(CONTROLLER_KINDS)}")
    if kp is None or kd is None:
        kp0, kd0 = default_gains(model, kind)
        kp = kp0 if kp is None else kp
        kd = kd0 if kd is None else kd
    if kind == "pd_feedforward":
        return PDFeedforward(model, kp, kd)
    if kind == "computed_torque":
        return ComputedTorque(model, kp, kd)
    return QPComputedTorque(model, kp, kd, **options)
