"""The shoulder's kinematics and dynamics as CasADi Functions, built once per mechanism.

``build_model(mechanism)`` derives, by Lagrange's method on the exact rigid-body kinetic and
potential energies, every Function the rest of the package uses:

===================  ==============================  ==========================================
Function             inputs -> outputs               meaning
===================  ==============================  ==========================================
ik                   psi -> theta                    closed-form inverse kinematics
velocity_map         psi -> K                        K = d theta / d psi
fk                   theta, psi_guess -> psi         Newton forward kinematics
joint_rates          psi, dpsi -> dtheta             dtheta = K dpsi
joint_accelerations  psi, dpsi, ddpsi -> ddtheta
mass_matrix          psi -> M                        task-space inertia (the paper's D)
coriolis             psi, dpsi -> c                  Coriolis/centrifugal generalised forces
gravity              psi -> g                        dE/dpsi
task_forces          psi, dpsi, ddpsi -> f           f = M ddpsi + c + g
inverse_dynamics     psi, dpsi, ddpsi -> tau         tau = K^-T f + friction(dtheta)
forward_dynamics     psi, dpsi, tau -> ddpsi
joint_inertia        psi -> M_theta                  K^-T M K^-1, inertia seen by the motors
kinetic_energy       psi, dpsi -> T
potential_energy     psi -> E
singularity          psi -> serial, A, euler         see :func:`kinematics.singularity_measures`
===================  ==============================  ==========================================

The dynamics are derived by Newton-Euler equations of each body about the fixed centre O,
projected onto the generalised coordinates by virtual work (f = sum_b J_b^T n_b); an
independent Lagrangian derivation in :mod:`shoulder_ctrl.lagrange` checks it in the tests.
Rotor inertia (``J N^2`` at each joint) is part of the kinetic energy, so it is in M, c, tau
and the forward dynamics; friction acts at the joints. All units SI, angles in rad.

Each Function has a numpy adapter on :attr:`ShoulderModel.np` that takes arrays of shape
(3,) or (N, 3) and evaluates batches through ``Function.map`` (compiled C when
:meth:`ShoulderModel.compile` was called; large batches through a compiled map of a fixed block,
the loop over samples in C) and single samples through buffers prepared at the first call.
"""

from __future__ import annotations

from functools import cached_property

import casadi as ca
import numpy as np

from . import dynamics as dyn
from .batch import BlockMap, FastCall
from .codegen import compiled, compiled_many
from .dynamics import body_kinematics, inv3  # noqa: F401  (re-exported)
from .errors import ConvergenceError, SingularPostureError
from .mechanism import Mechanism

#: default thresholds of :meth:`ShoulderModel.check_posture`
SERIAL_TOL = 0.02      # sin of the angle between U_i and V_i (about 1.1 deg)
PARALLEL_TOL = 0.02    # inverse condition number of A
EULER_TOL = 0.02       # |cos beta|

_SIGNATURES = {
    "ik": (["psi"], ["theta"]),
    "velocity_map": (["psi"], ["K"]),
    "joint_rates": (["psi", "dpsi"], ["dtheta"]),
    "joint_accelerations": (["psi", "dpsi", "ddpsi"], ["ddtheta"]),
    "mass_matrix": (["psi"], ["M"]),
    "coriolis": (["psi", "dpsi"], ["c"]),
    "gravity": (["psi"], ["g"]),
    "task_forces": (["psi", "dpsi", "ddpsi"], ["f"]),
    "inverse_dynamics": (["psi", "dpsi", "ddpsi"], ["tau"]),
    "forward_dynamics": (["psi", "dpsi", "tau"], ["ddpsi"]),
    "joint_inertia": (["psi"], ["M_theta"]),
    "kinetic_energy": (["psi", "dpsi"], ["T"]),
    "potential_energy": (["psi"], ["E"]),
    "singularity": (["psi"], ["serial", "A", "euler"]),
}


#: warm-start angles below this magnitude (rad) are snapped to zero in the forward kinematics
FK_GUESS_SNAP = 1e-12


def _wrap(x):
    return ca.atan2(ca.sin(x), ca.cos(x))


class ShoulderModel:
    """CasADi Functions of one mechanism, built once (see the module docstring).

    Parameters
    ----------
    mechanism : Mechanism
    """

    def __init__(self, mechanism: Mechanism):
        self.mechanism = mechanism
        mech = mechanism
        psi = ca.SX.sym("psi", 3)
        dpsi = ca.SX.sym("dpsi", 3)
        ddpsi = ca.SX.sym("ddpsi", 3)
        tau = ca.SX.sym("tau", 3)
        theta_in = ca.SX.sym("theta", 3)
        psi_guess = ca.SX.sym("psi_guess", 3)

        exprs, theta = dyn.expressions(mech, dyn.mechanism_inertial(mech), psi, dpsi, ddpsi, tau)
        self.functions: dict[str, ca.Function] = {}
        for name, (ins, outs) in exprs.items():
            in_names, out_names = _SIGNATURES[name]
            outs = [ca.densify(o) for o in outs]   # dense outputs: numpy buffers map 1:1
            fn = ca.Function(name, ins, outs, in_names, out_names, {"cse": True})
            self.functions[name] = fn
            setattr(self, name, fn)

        # forward kinematics: Newton on wrap(theta(psi) - theta), warm-started at psi_guess
        residual = _wrap(theta - theta_in)
        solver = ca.rootfinder("fk_newton", "fast_newton", {"x": psi, "p": theta_in, "g": residual},
                               {"max_iter": 30, "abstol": 1e-13, "abstolStep": 1e-14, "error_on_fail": False})
        # A warm start whose angles are tiny but not zero (e.g. 1e-156 rad, left by holding a posture
        # with alpha = gamma = 0) underflows in the Jacobian (x^2 -> 0, 0 * inf) and Newton returns NaN;
        # each tick shrinks such values further, so they are snapped to zero first (exactly 0 is fine).
        guess = ca.if_else(ca.fabs(psi_guess) < FK_GUESS_SNAP, 0, psi_guess)
        self.fk = ca.Function("fk", [theta_in, psi_guess], [solver(guess, theta_in)],
                              ["theta", "psi_guess"], ["psi"])
        self.functions["fk"] = self.fk
        self.np = NumpyAdapters(self)

    # ----------------------------------------------------------------- parameters
    @cached_property
    def parameters(self) -> np.ndarray:
        """p of this model's mechanism, shape (N_PARAMETERS,) (:mod:`shoulder_ctrl.parametric`)."""
        from .parametric import parameter_vector
        return parameter_vector(self.mechanism)

    @cached_property
    def parametric(self):
        """The shared :class:`~shoulder_ctrl.parametric.ParametricModel`: every Function with p as its last input."""
        from .parametric import parametric_model
        return parametric_model()

    def with_parameters(self, p) -> "ShoulderModel":
        """A model of parameters p (another design, an identified set) with this model's limits and gear
        ratios, on the shared parametric Functions: the same call signatures, no code generation."""
        from .parametric import BoundModel, mechanism_from_parameters
        return BoundModel(self.parametric, p, mechanism_from_parameters(p, self.mechanism))

    # ----------------------------------------------------------------- helpers
    def compile(self, names=None, *, lazy: bool | None = None) -> "ShoulderModel":
        """Compile the named Functions (default: all but ``fk``) to C, cached on disk.

        The numpy adapters then evaluate through the compiled code. Named Functions are
        compiled now, the libraries missing from the cache concurrently
        (:func:`~shoulder_ctrl.codegen.compiled_many`); without names (``lazy`` defaults to
        True then) each Function is compiled at its first numpy call instead, so a run pays
        only for the Functions it evaluates. Returns ``self``.
        """
        if lazy is None:
            lazy = names is None
        names = list(names or [n for n in self.functions if n != "fk"])
        if lazy:
            self.np._lazy.update(n for n in names if n not in self.np._compiled)
        else:
            for n, f in zip(names, compiled_many([self.functions[n] for n in names])):
                self.np._compiled[n] = f
                self.np._lazy.discard(n)
        self.np._clear()
        return self

    def check_posture(self, psi, *, serial_tol: float = SERIAL_TOL, parallel_tol: float = PARALLEL_TOL,
                      euler_tol: float = EULER_TOL) -> None:
        """Raise :class:`SingularPostureError` if any posture in ``psi`` is near a singularity.

        Parameters
        ----------
        psi : array_like, shape (3,) or (N, 3)
            Postures, rad.
        """
        psi = np.atleast_2d(np.asarray(psi, float))
        serial, A, euler = self.np.call("singularity", psi)
        check_measures(psi, serial, A, euler, serial_tol=serial_tol, parallel_tol=parallel_tol,
                       euler_tol=euler_tol)

    def forward_kinematics(self, theta, psi_guess, *, tol: float = 1e-9) -> np.ndarray:
        """Numerical forward kinematics with a convergence check.

        Parameters
        ----------
        theta : array_like, shape (3,) or (N, 3)
            Actuated angles, rad.
        psi_guess : array_like, same shape
            Warm start (the previous posture); selects the assembly mode.

        Returns
        -------
        psi : ndarray, same shape as theta

        Raises
        ------
        ConvergenceError
            If the Newton iteration leaves a residual above ``tol`` rad.
        """
        theta = np.asarray(theta, float)
        psi = self.np.fk(theta, psi_guess)
        res = np.abs(np.angle(np.exp(1j * (self.np.ik(psi) - theta))))
        bad = np.nonzero(np.atleast_2d(res).max(axis=1) > tol)[0]
        if bad.size or not np.all(np.isfinite(psi)):
            k = int(bad[0]) if bad.size else 0
            th = np.atleast_2d(theta)[k]
            raise ConvergenceError(
                f"forward kinematics did not converge for theta = ({th[0]:.4f}, {th[1]:.4f}, "
                f"{th[2]:.4f}) rad from the guess given: residual {np.atleast_2d(res)[k].max():.3g} rad "
                f"> {tol:g} (a posture near a singularity, or a guess too far away)")
        return psi


class NumpyAdapters:
    """numpy front-ends of a model's Functions, batched over the first axis.

    Every adapter takes arrays of shape (3,) (one sample) or (N, 3) (a batch) and returns
    arrays of shape (3,), (3, 3) or scalar per sample, stacked along a leading N axis for a
    batch. Batches are evaluated with ``Function.map`` in one call (no Python loop); batches of
    at least ``BLOCK_MIN`` samples of a compiled Function go through a compiled map of
    ``BLOCK`` samples (:class:`~shoulder_ctrl.batch.BlockMap`: the loop over samples in C).
    One sample (1-D numpy arrays) goes through a :class:`~shoulder_ctrl.batch.FastCall` prepared
    at the first call (float64 arrays of the input shapes copied straight into its buffers).
    """

    #: samples per compiled block map, and the smallest batch that uses it
    BLOCK = 512
    BLOCK_MIN = 2048

    def __init__(self, model: ShoulderModel):
        self._model = model
        self._compiled: dict[str, ca.Function] = {}
        self._lazy: set[str] = set()       # to compile at their first call (ShoulderModel.compile)
        self._maps: dict[tuple[str, int], ca.Function] = {}
        self._buffers: dict[str, tuple] = {}
        self._blocks: dict[str, BlockMap] = {}

    def _fun(self, name: str) -> ca.Function:
        fun = self._compiled.get(name)
        if fun is None and name in self._lazy:
            fun = self._compiled[name] = compiled(self._model.functions[name])
            self._lazy.discard(name)
        return fun or self._model.functions[name]

    def _clear(self) -> None:
        """Forget the maps, blocks and buffers (after the Functions changed)."""
        self._maps.clear()
        self._buffers.clear()
        self._blocks.clear()

    def call(self, name: str, *args):
        """Evaluate Function ``name`` on numpy inputs; see the class docstring for shapes."""
        entry = self._buffers.get(name)
        if entry is not None:                       # fast path: one sample, float64 arrays of the input shapes
            load, evaluate, finish, _ = entry
            try:
                load(*args)
            except (TypeError, ValueError):         # batches, lists, other dtypes: the general path
                pass
            else:
                evaluate()
                return finish()
        args = [np.asarray(a, float) for a in args]
        batched = any(a.ndim == 2 for a in args)
        fun = self._fun(name)
        if not batched:
            return self._single(name, fun, args)
        n = max(a.shape[0] for a in args if a.ndim == 2)
        # an (N, k) C-ordered array is exactly CasADi's column-major k x N matrix: hand the
        # memory to the mapped Function's buffer, no conversion through DM
        cols = [np.ascontiguousarray(np.broadcast_to(a, (n, a.shape[-1]))) for a in args]
        sizes = [fun.size_out(i) for i in range(fun.n_out())]
        if n >= self.BLOCK_MIN and name in self._compiled:
            outs = [o.reshape(n, c, r) for o, (r, c) in zip(self._block(name)(*cols), sizes)]
        else:
            outs = self._mapped(name, fun, n, cols, sizes)
        res = []
        for o, (r, c) in zip(outs, sizes):
            if c == 1:
                res.append(o.reshape(n, r) if r > 1 else o.reshape(n))
            else:
                res.append(o.transpose(0, 2, 1))
        return res[0] if len(res) == 1 else tuple(res)

    def _block(self, name: str) -> BlockMap:
        blk = self._blocks.get(name)
        if blk is None:
            f = self._model.functions[name]
            blk = BlockMap(compiled(f.map(f"{name}_block{self.BLOCK}", "serial", self.BLOCK, [], [])), self.BLOCK)
            self._blocks[name] = blk
        return blk

    def _mapped(self, name: str, fun: ca.Function, n: int, cols, sizes) -> list[np.ndarray]:
        """Outputs (n, c, r) of ``fun.map(n)`` on ``cols``."""
        key = (name, n)
        entry = self._maps.get(key)
        if entry is None or entry[0] is not fun:
            fmap = fun.map(n, "thread", 2) if n >= 4096 else fun.map(n)
            if len(self._maps) > 64:
                self._maps.clear()
            if not all(fmap.sparsity_out(i).is_dense() for i in range(fmap.n_out())):
                raise RuntimeError(f"{name}: outputs must be dense")  # guaranteed by ShoulderModel
            entry = (fun, fmap, *fmap.buffer())
            self._maps[key] = entry
        _, fmap, buf, evaluate = entry
        for i, c in enumerate(cols):
            buf.set_arg(i, memoryview(c))
        outs = []
        for i, (r, c) in enumerate(sizes):
            o = np.empty((n, c, r))
            buf.set_res(i, memoryview(o))
            outs.append(o)
        evaluate()
        return outs

    def _single(self, name: str, fun: ca.Function, args):
        """One sample through the Function's evaluation buffer, prepared at the first call.

        Not thread-safe: the buffer is shared by all calls of this adapter.
        """
        if not all(fun.sparsity_out(i).is_dense() for i in range(fun.n_out())):
            outs = fun.call([ca.DM(a) for a in args])
            res = [_squeeze(o.full(), fun.size_out(i)) for i, o in enumerate(outs)]
            return res[0] if len(res) == 1 else tuple(res)
        entry = self._buffers.get(name)
        if entry is None:
            entry = self._buffers[name] = _single_call(fun)
        _, _, finish, fast = entry               # (outputs are dense: see ShoulderModel)
        fast(*(a.reshape(-1) for a in args))     # scalars and shapes to broadcast cast by numpy
        return finish()

    # named adapters ------------------------------------------------------------
    def ik(self, psi):
        """theta, shape like psi, rad."""
        return self.call("ik", psi)

    def velocity_map(self, psi):
        """K = d theta / d psi, shape (3, 3) or (N, 3, 3)."""
        return self.call("velocity_map", psi)

    def fk(self, theta, psi_guess):
        """psi from theta (no convergence check; see ShoulderModel.forward_kinematics)."""
        return self.call("fk", theta, psi_guess)

    def joint_rates(self, psi, dpsi):
        """dtheta = K dpsi, rad/s, shape like psi."""
        return self.call("joint_rates", psi, dpsi)

    def joint_accelerations(self, psi, dpsi, ddpsi):
        """ddtheta, rad/s^2, shape like psi."""
        return self.call("joint_accelerations", psi, dpsi, ddpsi)

    def mass_matrix(self, psi):
        """M (the paper's D), kg*m^2, shape (3, 3) or (N, 3, 3)."""
        return self.call("mass_matrix", psi)

    def coriolis(self, psi, dpsi):
        """c(psi, dpsi), N*m (generalised), shape like psi."""
        return self.call("coriolis", psi, dpsi)

    def gravity(self, psi):
        """g(psi) = dE/dpsi, shape like psi."""
        return self.call("gravity", psi)

    def task_forces(self, psi, dpsi, ddpsi):
        """f = M ddpsi + c + g, shape like psi."""
        return self.call("task_forces", psi, dpsi, ddpsi)

    def inverse_dynamics(self, psi, dpsi, ddpsi):
        """tau, N*m, shape like psi."""
        return self.call("inverse_dynamics", psi, dpsi, ddpsi)

    def forward_dynamics(self, psi, dpsi, tau):
        """ddpsi, rad/s^2, shape like psi."""
        return self.call("forward_dynamics", psi, dpsi, tau)

    def joint_inertia(self, psi):
        """M_theta = K^-T M K^-1, kg*m^2, shape (3, 3) or (N, 3, 3)."""
        return self.call("joint_inertia", psi)

    def kinetic_energy(self, psi, dpsi):
        """T, J, scalar or (N,)."""
        return self.call("kinetic_energy", psi, dpsi)

    def potential_energy(self, psi):
        """E, J, scalar or (N,)."""
        return self.call("potential_energy", psi)

    def singularity_measures(self, psi):
        """(serial (N, 3), parallel (N,), euler (N,)) for psi of shape (N, 3).

        serial: |U_i x V_i|; parallel: inverse condition number of A; euler: |cos beta|.
        """
        psi = np.atleast_2d(np.asarray(psi, float))
        serial, A, euler = self.call("singularity", psi)
        parallel = _inverse_condition(np.asarray(A).reshape(-1, 3, 3))
        return np.asarray(serial).reshape(-1, 3), parallel, np.asarray(euler).reshape(-1)


def check_measures(psi, serial, A, euler, *, serial_tol: float = SERIAL_TOL, parallel_tol: float = PARALLEL_TOL,
                   euler_tol: float = EULER_TOL) -> None:
    """:meth:`ShoulderModel.check_posture` on the outputs of the model's ``singularity`` Function.

    Parameters
    ----------
    psi : ndarray, shape (N, 3)
        The postures, rad (named in the message).
    serial : ndarray, shape (N, 3)
        |U_i x V_i|.
    A : ndarray, shape (N, 3, 3)
        The W_i x V_i matrix (its inverse condition number is the parallel measure).
    euler : ndarray, shape (N,)
        |cos beta|.

    Raises
    ------
    SingularPostureError
        For the first posture below a threshold (serial, then parallel, then Euler).
    """
    serial, A, euler = np.reshape(serial, (-1, 3)), np.reshape(A, (-1, 3, 3)), np.reshape(euler, -1)
    # the exact inverse condition number (an SVD) only where its cheap lower bound
    # |det A| / (|A|_F |adj A|_F) does not already clear the tolerance (NaN included)
    parallel = np.full(len(A), np.inf)
    near = ~(_inverse_condition_bound(A) >= parallel_tol)
    parallel[near] = _inverse_condition(A[near])
    hit = (serial.min(axis=1) < serial_tol) | (parallel < parallel_tol) | (euler < euler_tol)
    hit |= ~np.isfinite(serial).all(axis=1)    # a limb out of reach (its cones do not meet): NaN
    for k in np.flatnonzero(hit)[:1]:          # the first posture that fails, checked in order
        where = f"posture psi = ({psi[k, 0]:.4f}, {psi[k, 1]:.4f}, {psi[k, 2]:.4f}) rad"
        if not np.isfinite(serial[k]).all():
            i = int(np.flatnonzero(~np.isfinite(serial[k]))[0])
            raise SingularPostureError(
                f"limb {i + 1} cannot reach {where}: the cones of its link angles about U_{i + 1} and "
                f"V_{i + 1} do not meet", limb=i + 1, kind="serial", measure=0.0)
        i = int(np.argmin(serial[k]))
        if serial[k, i] < serial_tol:
            raise SingularPostureError(
                f"serial singularity of limb {i + 1} at {where}: |U_{i + 1} x V_{i + 1}| = "
                f"{serial[k, i]:.3g} < {serial_tol:g} (U and V nearly parallel)",
                limb=i + 1, kind="serial", measure=float(serial[k, i]))
        if parallel[k] < parallel_tol:
            raise SingularPostureError(
                f"parallel singularity at {where}: inverse condition number of the "
                f"W_i x V_i matrix = {parallel[k]:.3g} < {parallel_tol:g}",
                kind="parallel", measure=float(parallel[k]))
        if euler[k] < euler_tol:
            raise SingularPostureError(
                f"ZYX Euler-angle representation singularity at {where}: |cos beta| = "
                f"{euler[k]:.3g} < {euler_tol:g} (not a singularity of the mechanism)",
                kind="euler", measure=float(euler[k]))


def _inverse_condition(A: np.ndarray) -> np.ndarray:
    """sigma_min / sigma_max of each of A (N, 3, 3), by SVD; (N,)."""
    if not len(A):
        return np.zeros(0)
    ok = np.isfinite(A).all(axis=(1, 2))       # NaN where a limb is out of reach
    out = np.full(len(A), np.nan)
    sv = np.linalg.svd(A[ok], compute_uv=False)
    out[ok] = sv[:, -1] / sv[:, 0]
    return out


def _inverse_condition_bound(A: np.ndarray) -> np.ndarray:
    """A lower bound of sigma_min / sigma_max of each of A (N, 3, 3): |det A| / (|A|_F |adj A|_F), (N,).

    ``sigma_max <= |A|_F`` and ``1 / sigma_min = |A^-1|_2 <= |A^-1|_F = |adj A|_F / |det A|``;
    the bound is within a factor 3 of the exact value, 0 or NaN where A is singular or not finite.
    """
    a = np.ascontiguousarray(np.moveaxis(A, 0, -1))        # (3, 3, N): a[i, j] is A_ij of every sample
    cof = np.empty_like(a)                                 # cofactors C_ij
    for i in range(3):
        i1, i2 = (i + 1) % 3, (i + 2) % 3
        for j in range(3):
            j1, j2 = (j + 1) % 3, (j + 2) % 3
            cof[i, j] = a[i1, j1] * a[i2, j2] - a[i1, j2] * a[i2, j1]
    det = a[0, 0] * cof[0, 0] + a[0, 1] * cof[0, 1] + a[0, 2] * cof[0, 2]
    adj = np.sqrt(np.einsum("ijk,ijk->k", cof, cof))
    fro = np.sqrt(np.einsum("ijk,ijk->k", a, a))
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.abs(det) / (fro * adj)


def _single_call(fun: ca.Function) -> tuple:
    """(load, evaluate, finish, FastCall) of one-sample calls of ``fun`` (dense outputs).

    ``finish()`` returns the FastCall's outputs as the adapters do: (r,) copies for column
    vectors, floats for scalars, (r, c) copies for matrices; a tuple for several outputs.
    """
    fast = FastCall(fun)
    getters = []
    for o, (r, c) in zip(fast.outputs, (fun.size_out(i) for i in range(fun.n_out()))):
        if c > 1:
            getters.append(lambda o=o, r=r, c=c: o.reshape(c, r).T.copy())
        elif r > 1:
            getters.append(o.copy)
        else:
            getters.append(lambda o=o: float(o[0]))
    if len(getters) == 1:
        finish = getters[0]
    else:
        def finish():
            return tuple(g() for g in getters)
    return fast.load, fast.evaluate, finish, fast


def _squeeze(a: np.ndarray, size: tuple[int, int]):
    r, c = size
    if c == 1:
        return a.reshape(r) if r > 1 else float(a.reshape(()))
    return a


def build_model(mechanism: Mechanism) -> ShoulderModel:
    """Build the CasADi Functions of ``mechanism`` (once; pass the model around)."""
    return ShoulderModel(mechanism)
