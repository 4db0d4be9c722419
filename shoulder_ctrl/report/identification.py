"""The files of ``shoulder-ctrl excite`` and ``shoulder-ctrl identify``: CSV, JSON, the identified problem
file and figures (docs/identification.md lists them)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .figures import decimate, figures_on, legend_outside, new_figure, render_figure, wait_figures
from .writers import write_json, write_text

EXCITE_FIGURES = ("excitation.png", "excitation_singular_values.png")
IDENTIFY_FIGURES = ("parameters.png", "residuals.png", "validation.png")


# ------------------------------------------------------------------------------------------- excite
def write_excitation(result, model, out_dir, *, rate: float = 1000.0) -> list[Path]:
    """``excitation.csv`` and ``excitation_joint_trajectory.json`` (the plan export's layout, at ``rate`` Hz),
    ``excitation.json`` (:meth:`ExcitationResult.summary`) and the figures; returns the files."""
    from .timing import write_export
    out_dir = Path(out_dir)
    files = write_export(result.trajectory, model, out_dir, rate=rate, prefix="excitation")
    files.append(write_json(out_dir / "excitation.json", result.summary()))
    if figures_on():
        files.append(render_figure(draw_excitation, excitation_data(result, model), out_dir / EXCITE_FIGURES[0]))
        files.append(render_figure(draw_singular_values, singular_value_data(result, model),
                                   out_dir / EXCITE_FIGURES[1]))
        wait_figures()
    return files


def excitation_data(result, model) -> dict:
    """Picklable data of :func:`draw_excitation`: one period at 200 Hz with the joint quantities and limits."""
    traj = result.trajectory
    t = np.linspace(0.0, traj.period, max(int(traj.period * 200), 50))
    smp = traj.evaluate(model, t)
    return {"t": t, "psi": smp.psi, "dtheta": smp.dtheta, "tau": smp.tau_ff, "limits": result.limits}


def draw_excitation(d: dict):
    """Figure: psi (rad), dtheta (rad/s) and the feed-forward torque (N*m) over one period, limits dashed."""
    fig, ax = new_figure(3, 1, figsize=(9, 8), sharex=True, right=1.6)
    rows = (("psi", "psi (rad)", "excursion"), ("dtheta", "dtheta (rad/s)", "joint_rate"),
            ("tau", "tau (N*m)", "torque"))
    names = {"psi": ("alpha", "beta", "gamma")}
    for k, (key, label, lim) in enumerate(rows):
        a = ax[k, 0]
        for j in range(3):
            x, y = decimate(d["t"], d[key][:, j])
            a.plot(x, y, label=names.get(key, ("joint 1", "joint 2", "joint 3"))[j])
        if lim in d["limits"] and key != "psi":
            b = float(np.max(d["limits"][lim]["bound"]))
            a.axhline(b, color="k", ls="--", lw=0.8, label="limit")
            a.axhline(-b, color="k", ls="--", lw=0.8)
        a.set_ylabel(label)
        legend_outside(a)
    ax[2, 0].set_xlabel("t (s)")
    ax[0, 0].set_title("Excitation trajectory (one period)")
    return fig


def singular_value_data(result, model) -> dict:
    """Singular values (relative) of the column-scaled stacked base regressor: design and plain sinusoid."""
    from ..identification.excitation import joint_to_task, plain_sinusoid, stacked_regressor
    from ..regressor import base_parameters
    bp = base_parameters(model)
    traj = result.trajectory
    t = np.linspace(0.0, traj.period, 400, endpoint=False)
    sinusoid = plain_sinusoid(traj.q0, result.limits["excursion"]["max"], traj.period, t)
    if traj.coordinates == "joint":
        sinusoid = joint_to_task(model, *sinusoid, traj.psi0, t)
    out = {}
    for name, motion in (("designed", traj.sample(t)), ("plain sinusoid", sinusoid)):
        W = np.nan_to_num(stacked_regressor(model, bp, *motion))
        n = np.linalg.norm(W, axis=0)
        s = np.linalg.svd(W / np.where(n > 0, n, 1.0), compute_uv=False)
        out[name] = s / s[0]
    return {"sv": out, "cond": result.condition_number, "sin_cond": result.sinusoid_condition_number}


def draw_singular_values(d: dict):
    """Figure: singular values of the scaled regressor (log), the design against a plain sinusoid."""
    fig, ax = new_figure(1, 1, figsize=(8, 3.4), right=2.2)
    a = ax[0, 0]
    for name, s in d["sv"].items():
        a.semilogy(np.arange(1, len(s) + 1), np.maximum(s, 1e-17), "o-", ms=3, label=name)
    a.set(xlabel="index", ylabel="s_k / s_1",
          title=f"cond: designed {d['cond']:.3g}, plain sinusoid {d['sin_cond']:.3g}")
    legend_outside(a)
    return fig


# ----------------------------------------------------------------------------------------- identify
def parameter_csv(result) -> str:
    """CSV text of the base parameters: name, estimate, std, nominal, consistent, identifiable (SI units)."""
    lines = ["name,estimate,std,nominal,consistent,identifiable"]
    for k, n in enumerate(result.names):
        cons = "" if result.beta_consistent is None else f"{result.beta_consistent[k]:.17g}"
        lines.append(f"{n},{result.beta[k]:.17g},{result.std[k]:.17g},{result.beta_nominal[k]:.17g},{cons},"
                     f"{int(result.identifiable[k])}")
    return "\n".join(lines) + "\n"


def write_identification(result, problem_text: str | None, out_dir, *, validation=None,
                         identified_model=None, nominal_model=None) -> list[Path]:
    """``identified.toml`` (when given), ``identification.json``, ``parameters.csv`` and the figures."""
    out_dir = Path(out_dir)
    files = []
    if problem_text is not None:
        files.append(write_text(out_dir / "identified.toml", problem_text))
    summary = result.summary()
    if validation is not None:
        summary["validation"] = validation.summary()
    files.append(write_json(out_dir / "identification.json", summary))
    files.append(write_text(out_dir / "parameters.csv", parameter_csv(result)))
    if figures_on():
        files.append(render_figure(draw_parameters, parameter_data(result), out_dir / IDENTIFY_FIGURES[0]))
        if nominal_model is not None:
            files.append(render_figure(draw_residuals, residual_data(result, nominal_model, identified_model),
                                       out_dir / IDENTIFY_FIGURES[1]))
        if validation is not None:
            files.append(render_figure(draw_validation, validation_data(validation), out_dir / IDENTIFY_FIGURES[2]))
        wait_figures()
    return files


def parameter_data(result) -> dict:
    """Estimates and 2-sigma bars relative to the largest of |nominal|, |estimate| and 2 sigma (finite)."""
    two_sigma = np.where(np.isfinite(result.std), 2 * result.std, 0.0)
    ref = np.maximum.reduce([np.abs(result.beta_nominal), np.abs(result.beta), two_sigma, np.full(len(two_sigma),
                                                                                                  1e-300)])
    return {"names": list(result.names), "est": result.beta / ref, "std": np.where(np.isfinite(result.std),
                                                                                   result.std / ref, np.nan),
            "nom": result.beta_nominal / ref,
            "cons": None if result.beta_consistent is None else result.beta_consistent / ref}


def draw_parameters(d: dict):
    """Figure: each base parameter's estimate with 2 sigma, the nominal and the consistent value (scaled)."""
    n = len(d["names"])
    fig, ax = new_figure(1, 1, figsize=(max(8, 0.28 * n + 3), 4.2), bottom=1.6, right=2.2)
    a = ax[0, 0]
    x = np.arange(n)
    a.errorbar(x, d["est"], yerr=2 * np.nan_to_num(d["std"], nan=0.0), fmt="o", ms=3, label="estimate +- 2 sigma")
    a.plot(x, d["nom"], "x", label="nominal")
    if d["cons"] is not None:
        a.plot(x, d["cons"], "s", mfc="none", ms=4, label="consistent")
    a.set_xticks(x)
    a.set_xticklabels(d["names"], rotation=90, fontsize=6)
    a.set(ylabel="value / max(|nominal|, |estimate|, 2 sigma)", title="Base parameters", ylim=(-2.1, 2.1))
    legend_outside(a)
    return fig


def residual_data(result, nominal, identified) -> dict:
    """Measured (filtered) and predicted torques on the identification data (the first file)."""
    p = result.prepared[0]
    d = {"t": p.t, "tau": p.tau, "nominal": np.reshape(nominal.np.inverse_dynamics(p.psi, p.dpsi, p.ddpsi), (-1, 3))}
    if identified is not None:
        d["identified"] = np.reshape(identified.np.inverse_dynamics(p.psi, p.dpsi, p.ddpsi), (-1, 3))
    return d


def draw_residuals(d: dict):
    """Figure: per joint, the measured torque and the nominal and identified predictions' errors (N*m)."""
    return _torque_panels(d, "Identification data: torque and prediction error")


def validation_data(v) -> dict:
    """Measured and predicted torques of a :class:`ValidationResult`."""
    return {"t": v.t, "tau": v.tau, "nominal": v.tau_nominal, "identified": v.tau_identified}


def draw_validation(d: dict):
    """Figure: as :func:`draw_residuals`, on the validation file."""
    return _torque_panels(d, "Validation data: torque and prediction error")


def _torque_panels(d: dict, title: str):
    fig, ax = new_figure(3, 1, figsize=(9, 8), sharex=True, right=2.2)
    for j in range(3):
        a = ax[j, 0]
        a.plot(d["t"], d["tau"][:, j], color="k", lw=0.8, label="measured (filtered)")
        for key in ("nominal", "identified"):
            if key in d:
                a.plot(d["t"], d["tau"][:, j] - d[key][:, j], lw=0.8, label=f"error, {key}")
        a.set_ylabel(f"tau{j + 1} (N*m)")
        legend_outside(a)
    ax[0, 0].set_title(title)
    ax[2, 0].set_xlabel("t (s)")
    return fig
