"""The closed loop in C that proves an export: ``<prefix>_check.c`` and the Makefile's ``check`` target.

``make check`` builds the library and ``<prefix>_check`` with ``-std=c99 -Wall -Wextra -pedantic
-Werror`` and runs the exported controller against the exported plant model along the scenario's
reference, tick by tick as the simulator's compiled loop runs it (:mod:`shoulder_ctrl.simulation.tick`):

1. the error of tick k: the angle of R(psi_k)^T R(psi_ref(t_k)) (``<prefix>_orientation_error``),
   t_k = k dt, psi_k the plant's state at the tick's start;
2. the reading: the simulator's encoder model (``<prefix>_encoder_reading``: the plant's inverse
   kinematics plus the tick's noise, quantised, wrapped), through the encoder delay line; or the
   exact state;
3. ``<prefix>_step`` (``<prefix>_step_state`` for exact state) gives the torque;
4. ``<prefix>_plant_tick`` advances the plant one tick under it (forward dynamics, RK4 substeps; with
   backlash the simulator's 15-state two-inertia plant and its raised substeps, :mod:`shoulder_ctrl.simulation.backlash`).

The numbers the simulator draws before the loop are tables in ``<prefix>_check_data.h``, computed by
the simulator's own objects: the initial state, the estimator's state before t = 0 (the readings of the
initial state extrapolated back, :class:`~shoulder_ctrl.simulation.sensors._EncoderSensor`), and the
seeded noise of every tick (the same ``numpy.random.default_rng(seed)`` table the simulator adds; no
table when the noise is zero). The program prints one line
``max_error_deg=<v> rms_error_deg=<v> saturated_fraction=<v>`` (saturated_fraction: the worst joint's
fraction of ticks whose command exceeded the plant's limit, as the report's criterion) and, when the
export was given the report's figures, compares them (``CHECK_TOL_DEG`` = 1e-6 deg, the saturated
fraction to the tick): exit 0 when they match, 1 when not or when a tick faulted.
"""

from __future__ import annotations

from string import Template

import casadi as ca
import numpy as np

from ..errors import InputError

#: agreement asked of the C loop's tracking figures with the simulator's, deg
CHECK_TOL_DEG = 1e-6


def check_functions(plant, prefix: str, nx: int = 9) -> list[ca.Function]:
    """``plant_ik(psi) -> theta``, ``encoder(x, w, res) -> theta_m`` and ``orientation_error(psi_a, psi_b)
    -> angle`` (rad) of ``plant``, the simulator's expressions, named ``<prefix>...``; x the plant's state
    of ``nx`` (:func:`~shoulder_ctrl.simulation.plant.state_size`: 15 with backlash, whose motor side an
    encoder on the motor reads)."""
    from ..kinematics import rotation_zyx
    from ..simulation.sensors import encoder_reading
    psi = ca.SX.sym("psi", 3)
    ik = ca.Function(f"{prefix}plant_ik", [psi], [plant.ik(psi)], ["psi"], ["theta"])
    x, w, res = ca.MX.sym("x", nx), ca.MX.sym("w", 3), ca.MX.sym("res", 3)
    enc = ca.Function(f"{prefix}encoder", [x, w, res], [encoder_reading(plant, x, w, res)], ["x", "w", "res"],
                      ["theta_m"])
    a, b = ca.SX.sym("psi_a", 3), ca.SX.sym("psi_b", 3)
    E = ca.mtimes(rotation_zyx(a).T, rotation_zyx(b))
    c = 0.5 * (E[0, 0] + E[1, 1] + E[2, 2] - 1.0)
    v = ca.vertcat(E[2, 1] - E[1, 2], E[0, 2] - E[2, 0], E[1, 0] - E[0, 1])
    err = ca.Function(f"{prefix}orientation_error", [a, b], [ca.atan2(0.5 * ca.norm_2(v), c)], ["psi_a", "psi_b"],
                      ["angle"])
    return [ik, enc, err]


def check_data(scenario, reference, model, plant, psi0, dpsi0, expected: dict | None = None, *,
               controller=None) -> dict:
    """The tables of ``<prefix>_check_data.h``: what the simulator draws before its loop.

    Parameters
    ----------
    scenario : Scenario
    reference : object with ``duration``
    model, plant : ShoulderModel
        The controller's and the simulated mechanism's.
    psi0, dpsi0 : ndarray, shape (3,)
        The initial state, rad, rad/s.
    expected : dict, optional
        ``max_error_deg``, ``rms_error_deg``, ``saturated_fraction`` (worst joint) the loop must give.
    controller : Controller, optional
        The exported law; needed for a plant with backlash, whose motor side starts in contact
        transmitting the first command (as :func:`~shoulder_ctrl.simulation.loop.simulate` starts it).

    Returns
    -------
    dict
        ``ticks``, ``x0`` (9,) or with backlash (15,), ``encoders``, ``delay``, ``psi_est0``, ``theta_prev0``, ``dtheta0``,
        ``buffer0`` (delay, 3), ``resolution`` (3,), ``noise`` (ticks, 3) or None, ``disturbance``
        (ticks, 3) or None, ``tau_max`` (3,) of the plant, ``lag``, ``expected``.

    Raises
    ------
    InputError
        ``sampling = "continuous"`` (the law at every RK4 stage is not the exported step).
    """
    from ..simulation.sensors import _EncoderSensor
    s = scenario.settings
    if s.sampling == "continuous":
        raise InputError("check: sampling = 'continuous' (the law at every RK4 stage) is not what the exported step "
                         "runs; use sampling = 'zoh'")
    dt = s.dt
    duration = float(s.duration if s.duration is not None else float(reference.duration) + scenario.extra_time)
    n = int(round(duration / dt))
    x0 = initial_state(scenario, reference, plant, controller, psi0, dpsi0)
    encoders = not s.sensors.is_exact
    out = {"ticks": n, "x0": x0, "encoders": encoders, "delay": 0, "psi_est0": x0[0:3], "theta_prev0": np.zeros(3),
           "dtheta0": np.zeros(3), "buffer0": np.zeros((0, 3)), "resolution": np.zeros(3), "noise": None,
           "disturbance": None, "tau_max": np.asarray(plant.mechanism.actuators.max_torque, float) * np.ones(3),
           "lag": float(s.actuator_lag) > 0, "expected": expected}
    if encoders:
        sensor = _EncoderSensor(plant, model, s.sensors, dt, n)
        sensor.reset(x0)
        z = sensor.estimator_state()
        delay = int(s.sensors.delay_ticks)
        out.update(delay=delay, psi_est0=z[0:3], theta_prev0=z[3:6], dtheta0=z[6:9],
                   buffer0=z[9:].reshape(delay, 3), resolution=np.asarray(sensor.resolution, float) * np.ones(3))
        noise = np.asarray(sensor.noise[:n], float)
        out["noise"] = noise if np.any(noise) else None
    db = s.disturbance
    if db is not None and db.duration > 0:        # as simulation.loop.simulate lays it over the ticks
        t = np.arange(n) * dt
        on = (t >= db.start - 1e-12 * dt) & (t < db.start + db.duration - 1e-9 * dt)
        dist = np.zeros((n, 3))
        dist[on] = np.asarray(db.torque, float)
        out["disturbance"] = dist if np.any(dist) else None
    return out


def initial_state(scenario, reference, plant, controller, psi0, dpsi0) -> np.ndarray:
    """The plant's state at t = 0 as :func:`~shoulder_ctrl.simulation.loop.simulate` sets it: (psi, dpsi,
    delivered torque) (9,), the torque the first command where the drive has a lag, and with backlash
    the motor side (theta_m, omega_m referred to the joint) in contact transmitting that command (15,)."""
    from ..simulation.backlash import backlash_of, motor_start
    from ..simulation.loop import _first_command, sample_reference
    from ..simulation.sensors import _state_functions
    from ..batch import FastCall
    s = scenario.settings
    psi0, dpsi0 = np.asarray(psi0, float), np.asarray(dpsi0, float)
    x0 = np.concatenate([psi0, dpsi0, np.zeros(3)])
    bl = backlash_of(plant)
    if s.actuator_lag > 0 or bl is not None:
        if controller is None:
            raise InputError("check: the plant's first command (torque lag or backlash) needs the controller")
        tau_max = np.asarray(plant.mechanism.actuators.max_torque, float) * np.ones(3)
        pr, vr, ar = (a[0] for a in sample_reference(reference, np.array([0.0])))
        controller.reset()
        tau0 = _first_command(plant, controller, psi0, dpsi0, pr, vr, ar, tau_max, s.saturate)
        controller.reset()
        if s.actuator_lag > 0:
            x0[6:9] = tau0
        if bl is not None:
            x0 = np.concatenate([x0, motor_start(bl, *FastCall(_state_functions(plant))(psi0, dpsi0), tau0)])
    return x0


#: the header's plant tick (with_plant; ``${plant_motor_text}`` is MOTOR_SIDE_TEXT with backlash)
PLANT_DECL = Template(r'''/* Hardware-in-the-loop plant (generated from the simulator's plant step): one tick of length
 * ${P_UP}_DT under the held command (${plant_substeps} RK4 substeps). x[${P_UP}_PLANT_NX] = (psi rad, dpsi rad/s,
 * delivered torque N*m${plant_motor_text}), u[6] = (tau_cmd N*m, external joint torque N*m); writes
 * x_next[${P_UP}_PLANT_NX] and tau_sat[3]. Returns 0. */
#define ${P_UP}_PLANT_NX ${plant_nx}
int ${P}_plant_tick(${P}_ctx *ctx, const double x[${P_UP}_PLANT_NX], const double u[6], double x_next[${P_UP}_PLANT_NX],
                    double tau_sat[3]);

''')

#: its definition
PLANT_CODE = Template(r'''
int ${P}_plant_tick(${P}_ctx *c, const double x[${P_UP}_PLANT_NX], const double u[6], double x_next[${P_UP}_PLANT_NX],
                    double tau_sat[3]) {
    c->arg[0] = x; c->arg[1] = u;
    c->res[0] = x_next; c->res[1] = tau_sat;
    return CALL(${P}_cg_plant_step, c);
}

''')

MOTOR_SIDE_TEXT = "; with backlash the motor side: theta_m rad, omega_m rad/s, referred to the joint"

#: the header's hardware-in-the-loop declarations beside ``<prefix>_plant_tick`` (with_plant)
HIL_DECL = Template(r'''/* The plant's inverse kinematics: the actuated joint angles theta[3] (rad) of the posture psi[3] (rad),
 * the working mode the model uses (the simulator's ik). Returns 0. */
int ${P}_plant_ik(${P}_ctx *ctx, const double psi[3], double theta[3]);

/* The simulator's encoder model: the reading of the plant state x[${P_UP}_PLANT_NX] with the angle noise w[3]
 * (rad at the joint): ik(psi) (with backlash, an encoder on the motor reads the motor side x[9..11]) + w
 * quantised to res[3] (rad at the joint: 2 pi / (counts per rev x revolutions of the encoder per joint
 * revolution); 0: not quantised), wrapped to (-pi, pi]. Returns 0. */
int ${P}_encoder_reading(${P}_ctx *ctx, const double x[${P_UP}_PLANT_NX], const double w[3], const double res[3],
                         double theta[3]);

/* The orientation error: the angle of R(psi_a)^T R(psi_b), rad in [0, pi] (the report's tracking error). */
double ${P}_orientation_error(${P}_ctx *ctx, const double psi_a[3], const double psi_b[3]);
''')

#: their definitions (CasADi-generated numerics)
HIL_CODE = Template(r'''
int ${P}_plant_ik(${P}_ctx *c, const double psi[3], double theta[3]) {
    c->arg[0] = psi;
    c->res[0] = theta;
    return CALL(${P}_cg_plant_ik, c);
}

int ${P}_encoder_reading(${P}_ctx *c, const double x[${P_UP}_PLANT_NX], const double w[3], const double res[3],
                         double theta[3]) {
    c->arg[0] = x; c->arg[1] = w; c->arg[2] = res;
    c->res[0] = theta;
    return CALL(${P}_cg_encoder, c);
}

double ${P}_orientation_error(${P}_ctx *c, const double psi_a[3], const double psi_b[3]) {
    double angle = 0.0;
    c->arg[0] = psi_a; c->arg[1] = psi_b;
    c->res[0] = &angle;
    CALL(${P}_cg_orientation_error, c);
    return angle;
}
''')

_DATA = Template(r'''/* ${P}_check_data.h: what the simulator draws before its loop (generated by shoulder_ctrl; see
 * ${P}_check.c). Units SI, angles in rad. */
#ifndef ${P_UP}_CHECK_DATA_H
#define ${P_UP}_CHECK_DATA_H
#define CHECK_TICKS ${ticks}L             /* ticks simulated: round(duration / dt) */
#define CHECK_ENCODERS ${encoders}         /* 1: encoder readings (${P}_step); 0: exact state (${P}_step_state) */
#define CHECK_DELAY ${delay}               /* encoder delay, ticks */
#define CHECK_LAG ${lag}                   /* 1: a torque lag, whose state starts at the first command */
#define CHECK_NOISE_ROWS ${noise_rows}     /* rows of NOISE (0: no noise) */
#define CHECK_DIST_ROWS ${dist_rows}       /* rows of DIST (0: no disturbance) */
#define CHECK_HAS_EXPECTED ${has_expected} /* 1: compare with the report's figures */
#define CHECK_TOL_DEG ${tol}
#define CHECK_NX ${nx}                     /* the plant's state: 9, or 15 with backlash */
static const double X0[CHECK_NX] = {${x0}};   /* psi (rad), dpsi (rad/s), delivered torque (N*m)[, motor side
                                              * theta_m (rad), omega_m (rad/s) referred to the joint] */
static const double PSI_EST0[3] = {${psi_est0}};   /* the estimator's posture before t = 0, rad */
static const double THETA_PREV0[3] = {${theta_prev0}};   /* its previous reading, rad */
static const double DTHETA0[3] = {${dtheta0}};     /* its filtered joint rates, rad/s */
static const double BUFFER0[${buffer_rows}][3] = {${buffer0}};   /* the delay line before t = 0, oldest first, rad */
static const double RESOLUTION[3] = {${resolution}};   /* encoder resolution at the joint, rad (0: none) */
static const double PLANT_TAU_MAX[3] = {${tau_max}};   /* the plant's torque limits, N*m */
static const double EXPECTED[3] = {${expected}};   /* max_error_deg, rms_error_deg, saturated_fraction */
static const double NOISE[${noise_alloc}][3] = {${noise}};   /* angle noise of tick k, rad at the joint */
static const double DIST[${dist_alloc}][3] = {${dist}};      /* external joint torque of tick k, N*m */
#endif
''')

_PROGRAM = Template(r'''/* ${P}_check.c: the exported controller against the exported plant model along the reference, tick
 * by tick as the simulator runs the closed loop (generated by shoulder_ctrl; `make check`). Prints
 * max_error_deg=<v> rms_error_deg=<v> saturated_fraction=<v>; exit 0 when they match the report's
 * figures (CHECK_TOL_DEG, the saturated fraction to the tick), 1 otherwise or on a faulted tick. */
#include <math.h>
#include <stdio.h>
#include "${P}.h"
#include "${P}_check_data.h"

static ${P}_ctx ctx;

int main(void) {
    double x[CHECK_NX], xn[CHECK_NX], u[6], tau[3], ts[3], ref[3], w[3], reading[3], line[CHECK_DELAY + 1][3];
    double err, max_deg = 0.0, sum2 = 0.0, rms_deg, sat_frac = 0.0;
    const double *theta_m;
    long k, sat[3] = {0, 0, 0};
    int i, j, st;
    for (i = 0; i < CHECK_NX; i++) x[i] = X0[i];
    for (j = 0; j < CHECK_DELAY; j++)
        for (i = 0; i < 3; i++) line[j][i] = BUFFER0[j][i];
    ${P}_init(&ctx);
    ${P}_reset(&ctx, PSI_EST0, CHECK_ENCODERS ? THETA_PREV0 : NULL, CHECK_ENCODERS ? DTHETA0 : NULL);
    if (CHECK_LAG) {                     /* the torque loop starts at the command of the first tick */
        ${P}_step_state(&ctx, 0.0, x, x + 3, tau);
        for (i = 0; i < 3; i++) x[6 + i] = tau[i];
        ${P}_reset(&ctx, PSI_EST0, CHECK_ENCODERS ? THETA_PREV0 : NULL, CHECK_ENCODERS ? DTHETA0 : NULL);
    }
    for (k = 0; k < CHECK_TICKS; k++) {
        double t = (double)k * ${P_UP}_DT;
        ${P}_reference(&ctx, t, ref, NULL, NULL);
        err = ${P}_orientation_error(&ctx, x, ref) * (180.0 / 3.14159265358979323846);
        if (err > max_deg) max_deg = err;
        sum2 += err * err;
        if (CHECK_ENCODERS) {
            for (i = 0; i < 3; i++) w[i] = k < CHECK_NOISE_ROWS ? NOISE[k][i] : 0.0;
            ${P}_encoder_reading(&ctx, x, w, RESOLUTION, reading);
            for (i = 0; i < 3; i++) line[CHECK_DELAY][i] = reading[i];
            theta_m = line[0];           /* the reading of CHECK_DELAY ticks ago */
            st = ${P}_step(&ctx, t, theta_m, tau);
            for (j = 0; j < CHECK_DELAY; j++)
                for (i = 0; i < 3; i++) line[j][i] = line[j + 1][i];
        } else {
            st = ${P}_step_state(&ctx, t, x, x + 3, tau);
        }
        if (st & ${P_UP}_FAULT_MASK) {
            printf("tick %ld (t = %.9g s): %s\n", k, t, ${P}_status_text(st));
            return 1;
        }
        for (i = 0; i < 3; i++) {
            if (fabs(ctx.tau_cmd[i]) > PLANT_TAU_MAX[i]) sat[i]++;
            u[i] = tau[i];
            u[3 + i] = k < CHECK_DIST_ROWS ? DIST[k][i] : 0.0;
        }
        ${P}_plant_tick(&ctx, x, u, xn, ts);
        for (i = 0; i < CHECK_NX; i++) {
            if (!isfinite(xn[i])) {
                printf("tick %ld (t = %.9g s): the plant's state became non-finite\n", k, t);
                return 1;
            }
            x[i] = xn[i];
        }
    }
    rms_deg = sqrt(sum2 / (double)CHECK_TICKS);
    for (i = 0; i < 3; i++)
        if ((double)sat[i] / (double)CHECK_TICKS > sat_frac) sat_frac = (double)sat[i] / (double)CHECK_TICKS;
    printf("max_error_deg=%.17g rms_error_deg=%.17g saturated_fraction=%.17g\n", max_deg, rms_deg, sat_frac);
    if (CHECK_HAS_EXPECTED) {
        int ok = fabs(max_deg - EXPECTED[0]) <= CHECK_TOL_DEG && fabs(rms_deg - EXPECTED[1]) <= CHECK_TOL_DEG
                 && fabs(sat_frac - EXPECTED[2]) <= 0.5 / (double)CHECK_TICKS;
        printf("report: max_error_deg=%.17g rms_error_deg=%.17g saturated_fraction=%.17g: %s\n", EXPECTED[0],
               EXPECTED[1], EXPECTED[2], ok ? "match (1e-6 deg)" : "MISMATCH");
        return ok ? 0 : 1;
    }
    return 0;
}
''')


def _rows(a) -> str:
    from .c_sources import c_double
    a = np.atleast_2d(np.asarray(a, float))
    return ", ".join("{" + ", ".join(c_double(v) for v in row) + "}" for row in a)


def render_check(prefix: str, data: dict) -> dict[str, str]:
    """{file name: text} of ``<prefix>_check.c`` and ``<prefix>_check_data.h`` from :func:`check_data`."""
    from .c_sources import c_double
    P, up = prefix, prefix.upper()
    vec = lambda v: ", ".join(c_double(x) for x in np.asarray(v, float).reshape(-1))   # noqa: E731
    noise, dist, exp = data["noise"], data["disturbance"], data.get("expected")
    buf = data["buffer0"]
    text = _DATA.substitute(
        P=P, P_UP=up, ticks=int(data["ticks"]), encoders=int(data["encoders"]), delay=int(data["delay"]),
        lag=int(data["lag"]), noise_rows=0 if noise is None else len(noise), dist_rows=0 if dist is None else len(dist),
        has_expected=int(exp is not None), tol=c_double(CHECK_TOL_DEG), nx=len(data["x0"]), x0=vec(data["x0"]),
        psi_est0=vec(data["psi_est0"]), theta_prev0=vec(data["theta_prev0"]), dtheta0=vec(data["dtheta0"]),
        buffer_rows=max(1, len(buf)), buffer0=_rows(buf) if len(buf) else "{0.0, 0.0, 0.0}",
        resolution=vec(data["resolution"]), tau_max=vec(data["tau_max"]),
        expected=vec([exp["max_error_deg"], exp["rms_error_deg"], exp["saturated_fraction"]]) if exp else "0.0, 0.0, 0.0",
        noise_alloc=1 if noise is None else len(noise), noise=_rows(noise) if noise is not None else "{0.0, 0.0, 0.0}",
        dist_alloc=1 if dist is None else len(dist), dist=_rows(dist) if dist is not None else "{0.0, 0.0, 0.0}")
    return {f"{P}_check_data.h": text, f"{P}_check.c": _PROGRAM.substitute(P=P, P_UP=up)}


#: the Makefile's check rules (``$$`` is make's ``$`` through string.Template)
CHECK_RULES = Template('''
# `make check`: the library and ${P}_check built with -Werror, then the closed loop in C against the
# exported plant (prints max_error_deg=... rms_error_deg=... saturated_fraction=...)
check:
\t$$(MAKE) clean
\t$$(MAKE) ${P}_check WARNINGS="-Wall -Wextra -pedantic -Werror"
\t./${P}_check

${P}_check: ${P}_check.o $$(OBJS)
\t$$(CC) -o $$@ $$^ -lm
''')


def parse_check_line(text: str) -> dict:
    """The figures of the check program's output line (``max_error_deg=... rms_error_deg=...
    saturated_fraction=...``) as floats; raises ValueError when there is no such line."""
    for line in text.splitlines():
        if line.startswith("max_error_deg="):
            return {k: float(v) for k, v in (item.split("=", 1) for item in line.split())}
    raise ValueError(f"no 'max_error_deg=' line in the check's output: {text.strip()[:200]!r}")
