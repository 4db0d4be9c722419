"""The model with the geometry and the inertial parameters as an input vector p: one library, every design.

:func:`parametric_model` builds (once per process) the model's Functions with a last input ``p``
(:data:`N_PARAMETERS` values, layout below); their compiled code is the same for every design, so
it is generated and compiled once per machine (the disk cache of :mod:`shoulder_ctrl.codegen`).
``ShoulderModel.with_parameters(p)`` (or :func:`bind`) gives a model of another design or of an
identified parameter set with the usual call signatures, in well under a millisecond and with no
code generation.

Layout of p (SI units, angles in rad), :func:`parameter_names` gives every entry's name:

======================  =====  ==============================================================
block                   size   contents
======================  =====  ==============================================================
base_axes               9      U_1, U_2, U_3 (rows, unit)
platform_axes           9      V_10, V_20, V_30 (rows, unit)
link_angles             6      (alpha1_i, alpha2_i) for i = 1, 2, 3
working_mode            3      m_i = +-1
gravity                 3      m/s^2, fixed frame
coulomb_smoothing       1      rad/s
bodies (pi)             80     8 bodies x 10: frame_link1..3, connecting_link1..3, platform,
                               payload (zeros: none); each (m, m c_x, m c_y, m c_z, I_xx, I_yy,
                               I_zz, I_xy, I_xz, I_yz), inertia about O, in the body frame
joints (pi)             9      reflected rotor inertia J N^2 (3), viscous friction (3), Coulomb
                               friction (3)
======================  =====  ==============================================================

The last 89 entries (:data:`INERTIAL`) are the standard inertial parameters pi in which the
joint torques are linear (:mod:`shoulder_ctrl.regressor`). The parametric Functions always use
the general closed forms (symbolic link angles), so for the paper's shoulder they agree with
:class:`~shoulder_ctrl.model.ShoulderModel` (its own 90 deg closed forms, constants folded) to
rounding, not bit for bit.
"""

from __future__ import annotations

from dataclasses import replace
from functools import lru_cache

import casadi as ca
import numpy as np

from . import dynamics as dyn
from .codegen import compiled_many
from .errors import InputError
from .mechanism import Mechanism, RigidBody, assembly_error
from .model import _SIGNATURES, FK_GUESS_SNAP, NumpyAdapters, ShoulderModel, _wrap

BODIES = ("frame_link1", "frame_link2", "frame_link3", "connecting_link1", "connecting_link2",
          "connecting_link3", "platform", "payload")
BODY_PARAMETERS = ("m", "mcx", "mcy", "mcz", "Ixx", "Iyy", "Izz", "Ixy", "Ixz", "Iyz")
N_GEOMETRY = 31
N_INERTIAL = 10 * len(BODIES) + 9
N_PARAMETERS = N_GEOMETRY + N_INERTIAL
#: the standard inertial parameters pi within p
INERTIAL = slice(N_GEOMETRY, N_PARAMETERS)


def parameter_names() -> list[str]:
    """Names of the entries of p, in order (see the module docstring)."""
    names = [f"base_axes[{i}][{j}]" for i in range(3) for j in range(3)]
    names += [f"platform_axes[{i}][{j}]" for i in range(3) for j in range(3)]
    names += [f"link_angles[{i}][{j}]" for i in range(3) for j in range(2)]
    names += [f"working_mode[{i}]" for i in range(3)] + [f"gravity[{j}]" for j in range(3)]
    names += ["coulomb_smoothing"]
    names += [f"{b}.{q}" for b in BODIES for q in BODY_PARAMETERS]
    names += [f"{q}[{j}]" for q in ("rotor_inertia_reflected", "viscous_friction", "coulomb_friction")
              for j in range(3)]
    return names


def body_parameters(body: RigidBody | None) -> np.ndarray:
    """(m, m c, I_O: xx, yy, zz, xy, xz, yz) of a body, shape (10,) (zeros for None)."""
    if body is None:
        return np.zeros(10)
    I = body.inertia_about_origin
    return np.concatenate([[body.mass], body.first_moment, [I[0, 0], I[1, 1], I[2, 2], I[0, 1], I[0, 2], I[1, 2]]])


def parameter_vector(mech: Mechanism) -> np.ndarray:
    """p of ``mech``, shape (N_PARAMETERS,)."""
    act = mech.actuators
    bodies = list(mech.frame_links) + list(mech.connecting_links) + [mech.platform, mech.payload]
    return np.concatenate([
        np.asarray(mech.base_axes, float).ravel(), np.asarray(mech.platform_axes, float).ravel(),
        mech.link_angle_pairs.ravel(), np.asarray(mech.working_mode, float), np.asarray(mech.gravity, float),
        [act.coulomb_smoothing], *[body_parameters(b) for b in bodies],
        act.reflected_inertia, act.viscous_friction, act.coulomb_friction])


def check_parameters(p) -> np.ndarray:
    """p as a float array of shape (N_PARAMETERS,), or a one-line :class:`InputError` naming the entry.

    Rules: finite; unit base and platform axes (to 1e-9); working modes +-1; link angles in (0, pi);
    coulomb_smoothing > 0; the masses of the frame links, connecting links and platform > 0 and the
    payload's >= 0. (A physically consistent inertia is not required: an identified pi may not be.)
    """
    arr = np.asarray(p, dtype=float)
    if arr.shape != (N_PARAMETERS,):
        raise InputError(f"parameters: shape {arr.shape}: must be ({N_PARAMETERS},) (see shoulder_ctrl.parametric)")
    names = parameter_names()
    bad = np.flatnonzero(~np.isfinite(arr))
    if bad.size:
        raise InputError(f"parameters: {names[bad[0]]} = {arr[bad[0]]}: must be finite")
    for block, start in (("base_axes", 0), ("platform_axes", 9)):
        for i in range(3):
            n = float(np.linalg.norm(arr[start + 3 * i:start + 3 * i + 3]))
            if abs(n - 1) > 1e-9:
                raise InputError(f"parameters: {block}[{i}] has norm {n:.12g}: must be a unit vector (to 1e-9)")
    for k in range(18, 24):
        if not 0 < arr[k] < np.pi:
            raise InputError(f"parameters: {names[k]} = {arr[k]:g} rad: must lie in (0, pi)")
    for k in range(24, 27):
        if arr[k] not in (-1.0, 1.0):
            raise InputError(f"parameters: {names[k]} = {arr[k]:g}: must be +1 or -1")
    if not arr[30] > 0:
        raise InputError(f"parameters: coulomb_smoothing = {arr[30]:g} rad/s: must be > 0")
    for k, body in enumerate(BODIES):
        m = arr[N_GEOMETRY + 10 * k]
        if body == "payload" and not m >= 0 or body != "payload" and not m > 0:
            rule = ">= 0 (0: no payload)" if body == "payload" else "> 0"
            raise InputError(f"parameters: {body}.m = {m:g} kg: must be {rule}")
    return arr


def _body(name: str, q: np.ndarray) -> RigidBody | None:
    m = float(q[0])
    if m == 0 and not np.any(q[1:]):
        return None
    c = q[1:4] / m
    I = np.array([[q[4], q[7], q[8]], [q[7], q[5], q[9]], [q[8], q[9], q[6]]])
    return RigidBody(name, m, c, I - m * (c @ c * np.eye(3) - np.outer(c, c)))


def mechanism_from_parameters(p, template: Mechanism) -> Mechanism:
    """The :class:`Mechanism` of p, with ``template``'s limits, gear ratios and name.

    A payload of zeros becomes None; the rotor inertia is the reflected one divided by ``template``'s
    gear ratio squared. p is checked (:func:`check_parameters`) and the posture psi = 0 must assemble
    (:func:`~shoulder_ctrl.mechanism.assembly_error`); either failure is one :class:`InputError`.
    """
    p = check_parameters(p)
    why = assembly_error(p[0:9].reshape(3, 3), p[9:18].reshape(3, 3), p[18:24].reshape(3, 2))
    if why:
        raise InputError(f"parameters: {why}")
    q = p[N_GEOMETRY:]
    if q[70] == 0 and np.any(q[71:80]):
        raise InputError("parameters: payload.m = 0 kg with a non-zero first moment or inertia: a payload needs "
                         "a mass > 0 (or all ten entries 0: none)")
    bodies = [_body(n, q[10 * k:10 * k + 10]) for k, n in enumerate(BODIES)]
    j = q[80:]
    act = replace(template.actuators, rotor_inertia=j[0:3] / np.asarray(template.actuators.gear_ratio) ** 2,
                  viscous_friction=j[3:6], coulomb_friction=j[6:9], coulomb_smoothing=float(p[30]))
    return replace(template, base_axes=p[0:9].reshape(3, 3), platform_axes=p[9:18].reshape(3, 3),
                   link_angles=p[18:24].reshape(3, 2), working_mode=p[24:27], gravity=p[27:30],
                   frame_links=tuple(bodies[0:3]), connecting_links=tuple(bodies[3:6]), platform=bodies[6],
                   payload=bodies[7], actuators=act)


class _Geometry:
    """The geometry of p as symbols (the attributes :mod:`shoulder_ctrl.kinematics` reads)."""

    def __init__(self, p):
        self.base_axes = ca.reshape(p[0:9], 3, 3).T
        self.platform_axes = ca.reshape(p[9:18], 3, 3).T
        self.link_angles = ca.reshape(p[18:24], 2, 3).T
        self.working_mode = p[24:27]
        self.gravity = p[27:30]


def symbolic_inertial(p) -> dyn.Inertial:
    """The :class:`~shoulder_ctrl.dynamics.Inertial` of p's symbols."""
    def body(k):
        q = p[N_GEOMETRY + 10 * k:N_GEOMETRY + 10 * k + 10]
        I = ca.vertcat(ca.horzcat(q[4], q[7], q[8]), ca.horzcat(q[7], q[5], q[9]), ca.horzcat(q[8], q[9], q[6]))
        return I, q[1:4]

    bodies = []
    for i in range(3):
        bodies.append(("frame", i, *body(i)))
        bodies.append(("connecting", i, *body(3 + i)))
    # the payload moves with the platform: one body of the summed parameters (the same torques, one body's
    # Newton-Euler terms fewer per sample; Y's payload columns are the platform's)
    (Ip, fp), (Iq, fq) = body(6), body(7)
    bodies.append(("platform", None, Ip + Iq, fp + fq))
    j = p[N_GEOMETRY + 80:]
    return dyn.Inertial(bodies, j[0:3], j[3:6], j[6:9], p[30], p[27:30])


class ParametricModel:
    """The model's Functions with the last input p (see the module docstring); build with
    :func:`parametric_model`.

    ``functions[name]`` takes the inputs of :class:`~shoulder_ctrl.model.ShoulderModel`'s Function of
    that name and then p; besides them ``path_coefficients`` (psi, dpsi_ds, ddpsi_ds2, p -> the
    stacked a, b, c, k, j of :mod:`shoulder_ctrl.timing.path_dynamics`) and ``regressor`` (psi, dpsi,
    ddpsi, p -> Y, shape (3, N_INERTIAL), tau = Y pi). :attr:`np` holds numpy adapters (inputs (3,) or
    (N, 3), p (N_PARAMETERS,) or (N, N_PARAMETERS): a population of designs).
    """

    def __init__(self):
        psi, dpsi, ddpsi, tau = (ca.SX.sym(n, 3) for n in ("psi", "dpsi", "ddpsi", "tau"))
        p = ca.SX.sym("p", N_PARAMETERS)
        self.p = p
        exprs, theta = dyn.expressions(_Geometry(p), symbolic_inertial(p), psi, dpsi, ddpsi, tau,
                                       rate_velocity_map=True)
        self.functions: dict[str, ca.Function] = {}
        for name, (ins, outs) in exprs.items():
            in_names, out_names = _SIGNATURES[name]
            self.functions[name] = ca.Function(name + "_p", ins + [p], [ca.densify(o) for o in outs],
                                               in_names + ["p"], out_names, {"cse": True})
        # path coefficients (the definition of timing.path_dynamics: f(psi, dpsi, ddpsi) along a path)
        p1, p2 = ca.SX.sym("dpsi_ds", 3), ca.SX.sym("ddpsi_ds2", 3)
        tf, zero = self.functions["task_forces"], ca.SX.zeros(3)
        fc = tf(psi, zero, zero, p)
        K = self.functions["velocity_map"](psi, p)
        KiT = dyn.inv3(K).T
        abckj = ca.vertcat(ca.mtimes(KiT, tf(psi, zero, p1, p) - fc), ca.mtimes(KiT, tf(psi, p1, p2, p) - fc),
                           ca.mtimes(KiT, fc), ca.mtimes(K, p1), self.functions["joint_accelerations"](psi, p1, p2, p))
        self.functions["path_coefficients"] = ca.Function("path_coefficients_p", [psi, p1, p2, p], [abckj],
                                                          ["psi", "dpsi_ds", "ddpsi_ds2", "p"], ["abckj"], {"cse": True})
        tau_id = exprs["inverse_dynamics"][1][0]
        Y = ca.densify(ca.jacobian(tau_id, p[INERTIAL]))
        self.functions["regressor"] = ca.Function("regressor_p", [psi, dpsi, ddpsi, p], [Y],
                                                  ["psi", "dpsi", "ddpsi", "p"], ["Y"], {"cse": True})
        #: True when Y does not depend on pi (tau exactly linear in pi), checked structurally
        self.regressor_is_linear = not ca.depends_on(Y, p[INERTIAL])
        theta_in, psi_guess = ca.SX.sym("theta", 3), ca.SX.sym("psi_guess", 3)
        solver = ca.rootfinder("fk_newton_p", "fast_newton",
                               {"x": psi, "p": ca.vertcat(theta_in, p), "g": _wrap(theta - theta_in)},
                               {"max_iter": 30, "abstol": 1e-13, "abstolStep": 1e-14, "error_on_fail": False})
        guess = ca.if_else(ca.fabs(psi_guess) < FK_GUESS_SNAP, 0, psi_guess)
        self.functions["fk"] = ca.Function("fk_p", [theta_in, psi_guess, p], [solver(guess, ca.vertcat(theta_in, p))],
                                           ["theta", "psi_guess", "p"], ["psi"])
        for name, fn in self.functions.items():
            setattr(self, name, fn)
        self.np = ParametricAdapters(self)

    def compile(self, names=None, *, lazy: bool | None = None) -> "ParametricModel":
        """Compile the named Functions (default: every one but ``fk``) to C through the disk cache.

        As :meth:`ShoulderModel.compile <shoulder_ctrl.model.ShoulderModel.compile>`: named Functions
        now (the missing libraries concurrently), without names each at its first numpy call. The
        libraries serve every design (p is an input), so this is paid once per machine.
        """
        if lazy is None:
            lazy = names is None
        names = [n for n in (names or [n for n in self.functions if n != "fk"]) if n not in self.np._compiled]
        if lazy:
            self.np._lazy.update(names)
        else:
            for n, f in zip(names, compiled_many([self.functions[n] for n in names])):
                self.np._compiled[n] = f
                self.np._lazy.discard(n)
        self.np._forget(names)        # only these: the others' maps, blocks and buffers stay (every design's)
        return self


@lru_cache(maxsize=1)
def parametric_model() -> ParametricModel:
    """The process's :class:`ParametricModel`, built at the first call (about a second) and kept."""
    return ParametricModel()


def bind(p, mechanism: Mechanism | None = None):
    """A :class:`~shoulder_ctrl.model.ShoulderModel` of parameters p (see :class:`BoundModel`)."""
    return BoundModel(parametric_model(), p, mechanism)


class ParametricAdapters(NumpyAdapters):
    """numpy adapters of the parametric Functions: the usual inputs, then p.

    p is (N_PARAMETERS,) (one design, broadcast over a batch) or (N, N_PARAMETERS) (a population:
    sample k evaluated with design k); the other inputs (3,) or (N, 3) as in
    :class:`~shoulder_ctrl.model.NumpyAdapters`. Batches of at least ``BLOCK_MIN`` samples of a
    compiled Function run through a compiled block map (the loop over samples and designs in C).
    p is not checked here (a population call costs no Python per design): a design out of reach or
    not assembled gives NaN in its rows; :func:`check_parameters` checks one.
    """

    def __init__(self, model):
        super().__init__(model)
        for name in model.functions:             # named adapters: ``np.inverse_dynamics(psi, dpsi, ddpsi, p)``
            if name != "singularity":
                setattr(self, name, _adapter(self, name))

    def _forget(self, names) -> None:
        """Drop the maps, blocks and one-sample buffers of ``names`` (their Function changed)."""
        names = set(names)
        for n in names:
            self._buffers.pop(n, None)
            self._blocks.pop(n, None)
        for key in [k for k in self._maps if k[0] in names]:
            del self._maps[key]

    def singularity_measures(self, psi, p):
        """(serial (N, 3), parallel (N,), euler (N,)) for psi of shape (N, 3) and p (see the class docstring)."""
        psi = np.atleast_2d(np.asarray(psi, float))
        serial, A, euler = self.call("singularity", psi, p)
        from .model import _inverse_condition
        parallel = _inverse_condition(np.asarray(A).reshape(-1, 3, 3))
        return np.asarray(serial).reshape(-1, 3), parallel, np.asarray(euler).reshape(-1)


def _adapter(adapters, name):
    def call(*args):
        return adapters.call(name, *args)
    call.__name__ = name
    call.__doc__ = f"The parametric ``{name}``: its model inputs, then p (shape (N_PARAMETERS,) or (N, N_PARAMETERS))."
    return call


@lru_cache(maxsize=1)
def parametric_model() -> ParametricModel:
    """The process's :class:`ParametricModel`, built at the first call (about 0.3 s) and kept."""
    return ParametricModel()


def bind(p, mechanism: Mechanism | None = None):
    """A :class:`~shoulder_ctrl.model.ShoulderModel` of parameters p (see :class:`BoundModel`)."""
    return BoundModel(parametric_model(), p, mechanism)


class _BoundFunctions(dict):
    """name -> Function of the usual inputs: the parametric one with p fixed (MX wrappers made on first use).

    These embed p as a constant: fine to call or to compose symbolically, but compiling one of them
    (``codegen.compiled``) generates code for this design; the numpy adapters never do.
    """

    def __init__(self, parametric: ParametricModel, p: np.ndarray):
        super().__init__()
        self._parametric, self._p = parametric, p

    def __missing__(self, name):
        if name not in self._parametric.functions:
            raise KeyError(name)
        pf = self._parametric.functions[name]
        ins = [ca.MX.sym(pf.name_in(i), pf.sparsity_in(i)) for i in range(pf.n_in() - 1)]
        fn = ca.Function(name, ins, pf.call(ins + [ca.DM(self._p)]), pf.name_in()[:-1], pf.name_out())
        self[name] = fn
        return fn

    def __contains__(self, name):
        return name in self._parametric.functions

    def __iter__(self):
        return iter(self._parametric.functions)

    def __len__(self):
        return len(self._parametric.functions)

    def keys(self):
        return self._parametric.functions.keys()

    def values(self):
        return [self[n] for n in self._parametric.functions]

    def items(self):
        return [(n, self[n]) for n in self._parametric.functions]

    def get(self, name, default=None):
        return self[name] if name in self else default


class BoundAdapters(NumpyAdapters):
    """The numpy adapters of a bound model: the parametric Functions' (shared compiled code, maps, blocks
    and one-sample buffers: a new design prepares nothing), p appended.

    Not thread-safe across designs: every bound model of one process shares the parametric model's
    buffers (as one ShoulderModel's adapters share theirs), so threads evaluating designs at once need
    a population call or a ParametricModel each."""

    def __init__(self, model):
        self._model = model
        shared = model.parametric.np
        self._shared = shared
        self._compiled, self._lazy = shared._compiled, shared._lazy
        self._maps, self._buffers, self._blocks = shared._maps, shared._buffers, shared._blocks

    def _fun(self, name):
        return self._shared._fun(name)

    def _block(self, name):
        return self._shared._block(name)

    def call(self, name, *args):
        return NumpyAdapters.call(self, name, *args, self._model.parameters)


class BoundModel(ShoulderModel):
    """A model of parameters p on the shared parametric Functions: the usual API, no code generation.

    ``functions[name]`` are the usual Functions (p fixed, see :class:`_BoundFunctions`), ``np`` the usual
    adapters (:class:`BoundAdapters`); :meth:`compile` compiles the parametric library (once for every
    design). ``mechanism`` is the :class:`Mechanism` of p when given (``ShoulderModel.with_parameters``
    gives it), else None.
    """

    def __init__(self, parametric: ParametricModel, p, mechanism: Mechanism | None = None):
        p = check_parameters(p).copy()
        p.flags.writeable = False
        self.parametric = parametric
        self.parameters = p
        self.mechanism = mechanism
        self.functions = _BoundFunctions(parametric, p)
        self.np = BoundAdapters(self)

    def compile(self, names=None, *, lazy: bool | None = None) -> "BoundModel":
        """Compile the parametric Functions (:meth:`ParametricModel.compile`): shared by every design."""
        self.parametric.compile(names, lazy=lazy)
        return self

    def with_parameters(self, p) -> "BoundModel":
        """A model of parameters p on the same parametric Functions (see ``ShoulderModel.with_parameters``)."""
        mech = None if self.mechanism is None else mechanism_from_parameters(p, self.mechanism)
        return BoundModel(self.parametric, p, mech)

    def __getattr__(self, name):
        if name != "functions" and name in self.__dict__.get("functions", {}):
            return self.functions[name]
        raise AttributeError(name)
