"""The tuning stage's page and figures: Bode, step, poles, inertia survey, LQR and verification tables.

Renders a :class:`shoulder_ctrl.tuning.TuningResult`: :func:`write_outputs` writes the gains TOML
fragment (``tune_gains.toml``), the JSON summary, the report page (``tune_report.md``) and the
figures; :func:`tuning_report` is the main job's tuning section.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..tuning import DesignTarget, LQRComparison, TuningResult, dominant_pole_stats
from ..tuning.target import _CASES
from ..imports import python_control
from ..simulation.angles import AXES
from .figures import decimate, figures_on, legend_outside, new_figure, render_figure, wait_figures
from .index import StageReport
from .markdown import markdown_table, verdict_table
from .writers import write_json, write_text


_STYLE = {"min": ("tab:blue", "--"), "nominal": ("k", "-"), "max": ("tab:red", "-.")}


def figure_data(result: TuningResult) -> dict:
    """The pure data of :func:`figures`: frequency responses (Hz, dB, deg), step responses (s, 1),
    closed-loop poles (complex, 1), surveyed inertias (kg*m^2); the responses from python-control."""
    control = python_control()
    t = result.target
    nyq = math.pi / t.sample_time
    omega = np.geomspace(2 * math.pi * 0.1, nyq * 0.999, 600)
    loops = {c: result.loops(c) for c in _CASES}
    ct = result.computed_torque_loop()
    bode, step = [], []
    T = np.arange(0, 0.4, t.sample_time)
    for j in range(4):
        curves_b, curves_s = [], []
        for c in _CASES:
            if j == 3 and c != "nominal":
                continue
            loop = ct if j == 3 else loops[c][j]
            resp = control.frequency_response(loop.loop_system(), omega)
            z = np.asarray(resp.complex).reshape(-1)
            label = "computed torque, unit inertia" if j == 3 else f"{c}: J = {loop.plant.inertia:.4g} kg*m^2"
            curves_b.append((c, label, 20 * np.log10(np.abs(z)), np.degrees(np.unwrap(np.angle(z)))))
            sr = control.step_response(loop.step_system(), T=T)
            curves_s.append((c, "computed torque" if j == 3 else f"{c}: J = {loop.plant.inertia:.4g} kg*m^2",
                             np.asarray(sr.time), np.asarray(sr.outputs).reshape(-1)))
        bode.append(curves_b)
        step.append(curves_s)
    poles = result.coupled_poles
    return {"pole_map": _pixel_points(poles), "f_hz": omega / (2 * math.pi), "bode": bode, "step": step,
            "poles": poles,
            "requested": np.concatenate([jd.requested_poles(t.sample_time) for jd in result.joints]),
            "diagonal": result.survey.diagonal, "extent_deg": math.degrees(result.survey.extent),
            "region": result.survey.describe()}


def _pixel_points(poles, *, zoom: bool = False, pixels: int = 500):
    """The poles a figure can show: one per cell of a ``pixels`` x ``pixels`` grid over their extent
    (of those with |z| > 0.8 when ``zoom``), the one whose posture has the largest pole modulus.

    Parameters
    ----------
    poles : ndarray, shape (P, K), complex
        K closed-loop poles at each of P postures.

    Returns
    -------
    z : ndarray, shape (M,), complex
        Kept poles, drawn in increasing order of ``rho`` (the largest on top).
    rho : ndarray, shape (M,)
        Largest pole modulus at the posture of each kept pole (the colour).
    """
    rho = np.repeat(np.abs(poles).max(axis=1), poles.shape[1])
    z = poles.reshape(-1)
    if zoom:
        keep = np.abs(z) > 0.8
        z, rho = (z[keep], rho[keep]) if keep.any() else (z, rho)
    if z.size <= 2 * pixels:
        order = np.argsort(rho)
        return z[order], rho[order]
    span = max(np.ptp(z.real), np.ptp(z.imag), 1e-12)
    cell = np.floor((z.real - z.real.min()) / span * pixels) * (pixels + 1) + np.floor(
        (z.imag - z.imag.min()) / span * pixels)
    order = np.lexsort((-rho, cell))               # by cell, the largest rho first
    first = np.r_[True, cell[order][1:] != cell[order][:-1]]
    kept = order[first]
    kept = kept[np.argsort(rho[kept])]
    return z[kept], rho[kept]


def draw_bode(d: dict):
    """Figure: open-loop L(z) magnitude (dB) and phase (deg) against frequency (Hz), per joint at
    min / nominal / max inertia, and the computed-torque loop."""
    from matplotlib.ticker import LogLocator
    fig, ax = new_figure(2, 4, figsize=(15, 6.8), top=0.7, bottom=1.1, wspace=0.8)
    f = d["f_hz"]
    for j, curves in enumerate(d["bode"]):
        for c, label, mag, ph in curves:
            color, ls = _STYLE[c]
            ax[0, j].semilogx(f, mag, color=color, ls=ls)
            ax[1, j].semilogx(f, ph, color=color, ls=ls, label=label)
        ax[0, j].axhline(0, color="grey", lw=0.6)
        ax[1, j].axhline(-180, color="grey", lw=0.6)
        ax[0, j].set_title("computed torque (unit inertia)" if j == 3 else f"joint {j + 1}: loop gain L(z)",
                           fontsize=9)
        ax[0, j].set(ylabel="magnitude |L| (dB)")
        ax[1, j].set(xlabel="frequency f (Hz)", ylabel="phase of L (deg)")
        legend_outside(ax[1, j], "below", gap=0.5, fontsize=7)
        for r in range(2):
            # minor ticks at 2 and 5 per decade: as readable as 2..9, at half the figure's drawing time
            ax[r, j].xaxis.set_minor_locator(LogLocator(subs=(2.0, 5.0)))
            ax[r, j].grid(alpha=0.3, which="both")
    fig.suptitle("Open-loop frequency response L(z), broken at the plant input, at min / nominal / max "
                 "effective inertia", fontsize=10)
    return fig


def draw_step(d: dict):
    """Figure: closed-loop set-point step responses (joint angle over set point, 1) against time (s)."""
    fig, ax = new_figure(1, 4, figsize=(15, 4.4), top=0.7, bottom=1.15, wspace=0.8)
    for j, curves in enumerate(d["step"]):
        for c, label, tt, y in curves:
            color, ls = _STYLE[c]
            ax[0, j].step(tt, y, where="post", color=color, ls=ls, label=label)
        ax[0, j].axhline(1.02, color="grey", lw=0.5, ls=":", label="2 % band")
        ax[0, j].axhline(0.98, color="grey", lw=0.5, ls=":")
        ax[0, j].set(xlabel="time t (s)", ylabel="theta / theta_ref (1)")
        ax[0, j].set_title("computed torque" if j == 3 else f"joint {j + 1}", fontsize=9)
        legend_outside(ax[0, j], "below", gap=0.5, fontsize=7)
        ax[0, j].grid(alpha=0.3)
    fig.suptitle("Closed-loop step response of the sampled loop (D on the measurement) at min / nominal / max "
                 "inertia", fontsize=10)
    return fig


def draw_poles(d: dict):
    """Figure: coupled closed-loop poles in the z-plane over all surveyed postures, and a zoom near z = 1."""
    fig, ax = new_figure(1, 2, figsize=(12, 6.0), right=1.1, bottom=1.15, wspace=0.9)
    poles, req = d["poles"], d["requested"]
    rho = np.abs(poles).max(axis=1)
    ring = np.exp(1j * np.linspace(0, 2 * math.pi, 400))
    for k, a in enumerate(ax[0]):
        a.plot(ring.real, ring.imag, color="grey", lw=0.8, label="unit circle")
        zmap, cmap = d["pole_map"] if k == 0 else _pixel_points(poles, zoom=True)
        sc = a.scatter(zmap.real, zmap.imag, c=cmap, s=4, cmap="viridis", vmin=rho.min(), vmax=rho.max(),
                       label="coupled loop, all postures")
        a.plot(req.real, req.imag, "rx", ms=9, label="placed pair (design inertia)")
        a.set_aspect("equal")
        a.grid(alpha=0.3)
        a.set(xlabel="real part of z (1)", ylabel="imaginary part of z (1)")
    ax[0, 0].set_title(f"Closed-loop poles of the coupled loop over {len(rho)} postures", fontsize=10)
    zz = poles.reshape(-1)[np.abs(poles.reshape(-1)) > 0.8]
    if zz.size:
        pad = 0.02
        ax[0, 1].set(xlim=(zz.real.min() - pad, 1.005), ylim=(zz.imag.min() - pad, zz.imag.max() + pad))
    ax[0, 1].set_title(f"near z = 1 (largest |z| = {rho.max():.4f})", fontsize=10)
    legend_outside(ax[0, 0], "below", gap=0.5, fontsize=7, ncol=2)
    fig.colorbar(sc, ax=ax[0, 1], label="largest |z| at that posture (1)")
    return fig


def draw_inertia(d: dict):
    """Figure: histograms of the effective joint inertias (kg*m^2) and of the coupled loop's spectral
    radius (1) over the surveyed postures."""
    fig, ax = new_figure(1, 2, figsize=(12, 4.4), bottom=1.15, wspace=0.9)
    for j in range(3):
        ax[0, 0].hist(d["diagonal"][:, j], bins=40, alpha=0.5, label=f"joint {j + 1}: M_theta{j + 1}{j + 1}")
    ax[0, 0].set(xlabel="effective joint inertia (kg*m^2)", ylabel="number of postures")
    ax[0, 0].set_title(f"Effective inertia over the workspace ({d['region']})",
                       fontsize=10)
    legend_outside(ax[0, 0], "below", gap=0.5, fontsize=7, ncol=3)
    ax[0, 1].hist(np.abs(d["poles"]).max(axis=1), bins=40, color="tab:green")
    ax[0, 1].axvline(1.0, color="r", ls="--", lw=0.8, label="stability limit |z| = 1")
    ax[0, 1].set(xlabel="largest closed-loop pole modulus |z| (1)", ylabel="number of postures")
    ax[0, 1].set_title("Spectral radius of the coupled loop over the workspace", fontsize=10)
    legend_outside(ax[0, 1], "below", gap=0.5, fontsize=7)
    for a in ax[0]:
        a.grid(alpha=0.3)
    return fig


def figures(result: TuningResult, out_dir: Path, prefix: str = "tune_") -> list[Path]:
    """Bode (L) and step figures at min / nominal / max inertia, the pole map and the inertia survey;
    returns the paths (on disk once :func:`~shoulder_ctrl.report.figures.wait_figures` returns)."""
    out_dir = Path(out_dir)
    names = (("bode", draw_bode), ("step", draw_step), ("poles", draw_poles), ("inertia", draw_inertia))
    if not figures_on():
        return [out_dir / f"{prefix}{n}.png" for n, _ in names]
    d = figure_data(result)
    return [render_figure(draw, d, out_dir / f"{prefix}{n}.png") for n, draw in names]


def report_markdown(result: TuningResult, prefix: str = "tune_") -> str:
    """The tuning report section (tables and links to the figures)."""
    t = result.target
    lines = [f"Target: {t.describe()}; gains designed at the **{t.design_inertia}** effective inertia of each "
             "joint by discrete-time pole placement (the requested pair is a root of 1 + L(z), with sampling, "
             "delay, lag and the velocity estimator in L). Step = set-point step with D on the measurement "
             "(= recovery from an initial offset under PD + feedforward); margins from L broken at the plant input.",
             "", f"**{result.status}**: {result.message}", ""]
    if result.verdicts:
        lines += [verdict_markdown(result.verdicts), ""]
    lines.append(markdown_table(["joint", "Kp (N*m/rad)", "Kd (N*m*s/rad)", "w_n (rad/s)", "zeta",
                                 "largest valid bandwidth (Hz)"],
                                [[j + 1, result.kp[j], result.kd[j], jd.wn, jd.zeta, jd.bandwidth_max_hz]
                                 for j, jd in enumerate(result.joints)]))
    rows = []
    for j in range(3):
        for c in _CASES:
            f = result.robustness[c][j]
            rows.append([j + 1, c, f.inertia, f.gain_margin_db, f.phase_margin_deg, f.gain_crossover_hz,
                         f.bandwidth_hz, f.overshoot_pct, 1e3 * f.settling_time, f.dominant_damping,
                         f.spectral_radius])
    lines += ["", "Robustness over the workspace (min / nominal / max effective inertia):", "",
              markdown_table(["joint", "case", "J (kg*m^2)", "GM (dB)", "PM (deg)", "crossover (Hz)",
                              "bandwidth (Hz)", "overshoot (%)", "settling 2 % (ms)", "dominant zeta",
                              "max |z|"], rows)]
    rho = result.coupled_spectral_radius
    sv = result.survey
    cpl = sv.coupling()
    lines += ["", f"Coupled 3-DOF loop (full M_theta, gravity stiffness, same sampling) at {len(rho)} postures "
              f"({sv.skipped} near-singular skipped): largest pole modulus {rho.max():.4f} at psi = "
              f"{np.round(sv.psi[int(np.argmax(rho))], 3).tolist()} rad, median {np.median(rho):.4f}; "
              f"stable at all postures: **{result.stable_all_postures}**. Largest normalised coupling "
              f"|M_ij|/sqrt(M_ii M_jj): {cpl[0]:.3f} (12), {cpl[1]:.3f} (13), {cpl[2]:.3f} (23)."]
    dom = dominant_pole_stats(result.coupled_poles, t.sample_time)
    lines += ["", f"The six slowest coupled poles (the three placed pairs) spread over the postures to damping "
              f"{dom['zeta_min']:.3g}..{dom['zeta_max']:.3g} and natural frequency {dom['wn_min_hz']:.3g}.."
              f"{dom['wn_max_hz']:.3g} Hz (placed: {result.joints[0].zeta:.3g}, "
              f"{result.joints[0].wn / (2 * math.pi):.3g} Hz)."]
    if result.scheduled_poles is not None:
        ds = dominant_pole_stats(result.scheduled_poles, t.sample_time)
        lines += [f"Gain scheduling on the diagonal (kp_j, kd_j scaled by M_jj(psi) / M_jj(home)) gives damping "
                  f"{ds['zeta_min']:.3g}..{ds['zeta_max']:.3g}, {ds['wn_min_hz']:.3g}..{ds['wn_max_hz']:.3g} Hz, "
                  f"largest pole modulus {ds['max_modulus']:.4f} (fixed gains: {dom['max_modulus']:.4f}): it "
                  "removes the diagonal inertia variation, not the coupling, which only a full-matrix law "
                  "(computed torque) cancels. The simulator's controllers take fixed gains, so it is not "
                  "simulated."]
    ct = result.computed_torque
    f = ct.figures
    lim = result.ct_stability_limit
    lines += ["", f"Computed torque (task space, same on every axis): Kp = w_n^2 = {ct.kp:.5g} 1/s^2, "
              f"Kd = 2 zeta w_n = {ct.kd:.5g} 1/s (w_n = {ct.wn:.4g} rad/s, zeta = {ct.zeta:.3g}); sampled loop: "
              f"GM {f.gain_margin_db:.3g} dB, PM {f.phase_margin_deg:.3g} deg, bandwidth {f.bandwidth_hz:.3g} Hz, "
              f"overshoot {f.overshoot_pct:.3g} %, settling {1e3 * f.settling_time:.3g} ms, dominant zeta "
              f"{f.dominant_damping:.3g}.", "",
              markdown_table(["delay (ticks)", "largest stable w_n (rad/s)", "(Hz)", "design w_n / limit"],
                             [[k, v, v / (2 * math.pi), ct.wn / v] for k, v in lim.items()])]
    if result.lqr is not None:
        lines += ["", lqr_markdown(result.lqr, t)]
    if result.verification:
        lines += ["", verification_markdown(result.verification, prefix)]
    lines += ["", f"![Bode]({prefix}bode.png)", "", f"![step]({prefix}step.png)", "", f"![poles]({prefix}poles.png)",
              "", f"![inertia]({prefix}inertia.png)"]
    return "\n".join(lines)


def verdict_markdown(verdicts) -> str:
    """The verdict table: criterion, value, threshold, rule, status, detail (one row per :class:`Verdict`)."""
    return verdict_table(verdicts)


def lqr_markdown(cmp: LQRComparison, target: DesignTarget) -> str:
    """The report section comparing the LQR with the designed diagonal PD + feedforward."""
    d = cmp.design
    f = cmp.figures
    laws = ("pd", "lqr_pd", "lqr_state")

    def rng(a, b, fmt=".3g"):
        return f"{a:{fmt}}..{b:{fmt}}"

    rows = [["worst pole modulus over postures"] + [f[k]["max_pole_modulus"] for k in laws],
            ["pole modulus at home"] + [f[k]["home_pole_modulus"] for k in laws],
            ["dominant damping range (6 slowest poles)"]
            + [rng(f[k]["dominant_poles"]["zeta_min"], f[k]["dominant_poles"]["zeta_max"]) for k in laws],
            ["dominant natural frequency range (Hz)"]
            + [rng(f[k]["dominant_poles"]["wn_min_hz"], f[k]["dominant_poles"]["wn_max_hz"]) for k in laws],
            ["stable at all postures"] + [f[k]["stable_all_postures"] for k in laws],
            ["bandwidth at home, joints 1/2/3 (Hz)"]
            + [" / ".join(f"{x:.4g}" for x in f[k]["bandwidth_home_hz"]) for k in laws],
            ["GM at home, loops 1/2/3 (dB)"] + [" / ".join(f"{x:.3g}" for x in f[k]["gain_margin_db"]) for k in laws],
            ["PM at home, loops 1/2/3 (deg)"] + [" / ".join(f"{x:.3g}" for x in f[k]["phase_margin_deg"]) for k in laws]]
    if cmp.prediction is not None:
        pr = cmp.prediction
        rows += [["predicted overshoot, offset at home (%)"]
                 + [" / ".join(f"{x:.3g}" for x in pr[k]["overshoot_pct"]) if k in pr else "-" for k in laws],
                 ["predicted settling 2 %, offset at home (ms)"]
                 + [" / ".join(f"{1e3 * x:.3g}" for x in pr[k]["settling_time"]) if k in pr else "-" for k in laws]]
    arr = lambda m: "[" + "; ".join(", ".join(f"{x:.5g}" for x in r) for r in m) + "]"
    nz = d.K.shape[1]
    lines = [f"**LQR on the linearised coupled model** ({'OK' if d.success else 'FAILED'}): {d.message}. "
             f"The plant is M_theta(home) e'' + B e' + G_theta(home) e = tau sampled (zero-order hold) at "
             f"{target.rate_hz:g} Hz with the same lag and delay as the PD design, the delay as extra states "
             f"({nz} states). Weights: Q = diag(w^4 M, c w^2 M, 0), R = M^-1, which in the coordinates "
             "M^(1/2) e makes three unit double integrators with dominant poles at w_n = w, damping "
             f"sqrt(2 + c)/2 = {d.zeta:.3g} (c = max(4 zeta^2 - 2, 0); LQR cannot damp a double integrator "
             "less than 1/sqrt(2)); w is chosen so the smallest per-joint bandwidth at home of the LQR's PD part, "
             f"run as the sampled PD + feedforward law, equals the PD's {d.bandwidth_hz:g} Hz.",
             "", f"LQR as a coupled PD + feedforward law: Kp = {arr(d.kp)} N*m/rad, Kd = {arr(d.kd)} N*m*s/rad; "
             f"gains on the lag/delay states (dropped by a PD law, which keeps no past commands): {arr(d.k_rest)}.",
             "", markdown_table(["", "diagonal PD + ff (designed)", "LQR as PD + ff (Kp, Kd of K)",
                                 "LQR full state (ideal)"], rows), "",
             "Columns: the designed diagonal PD and the LQR's PD part run in the same sampled loop (the "
             "target's delay and velocity estimator, D on the measurement); 'full state' is u = -K z on the exact "
             "design state including the delayed commands, which a PD + feedforward drive cannot run. Poles: the "
             f"coupled loop at all {f['pd']['n_postures']} surveyed postures (home included). "
             "Margins: at home, each loop broken at the plant input with the other two closed (not the disk "
             "margin), read from the frequency response. The offset recovery is predicted by the linearised "
             "tick-by-tick model (the plant's inverse dynamics linearised about the posture, controller, delay "
             "and differences as the simulator runs them), not simulated: the simulator's PD + feedforward "
             "controller takes gain vectors only (a diagonal law)."]
    return "\n".join(lines)


def verification_markdown(verification: dict, prefix: str = "tune_") -> str:
    """The table of predicted against simulated figures (see :func:`verify`)."""
    rows = verification.get("rows", [])
    if not rows:
        return verification.get("note", "")
    header = list(rows[0].keys())
    return ("Verification in simulation (the nonlinear plant, RK4, sampled controller; "
            f"offset {verification.get('offset_deg', float('nan')):g} deg): predicted against simulated.\n\n"
            + markdown_table(header, [[r[h] for h in header] for r in rows])
            + ("\n\n" + verification["note"] if verification.get("note") else "")
            + f"\n\n![verification]({prefix}verify.png)")


def write_outputs(result: TuningResult, out_dir: Path, *, prefix: str = "tune_",
                  design_figures: list[Path] | None = None) -> list[Path]:
    """Write the TOML fragment, the JSON summary, the report page and the figures into ``out_dir``
    (the design figures only when ``design_figures``, the paths :func:`figures` returned for the
    same design, is None)."""
    out_dir = Path(out_dir)
    files = [write_text(out_dir / f"{prefix}gains.toml", result.to_toml()),
             write_json(out_dir / f"{prefix}summary.json", result.summary())]
    if design_figures is None:
        # the verification figure (12 axes, the stage's largest) handed over first: a figure worker takes it
        # while the caller goes on, and the small design figures are left for whoever is free at the end
        verify = verification_figure(result, out_dir, prefix)
        files += figures(result, out_dir, prefix) + verify
    else:
        files += list(design_figures) + verification_figure(result, out_dir, prefix)
    files.append(write_text(out_dir / f"{prefix}report.md",
                            f"# Gain tuning: {result.problem_name}\n\n{report_markdown(result, prefix)}\n"))
    wait_figures()
    return files


def tuning_report(result: TuningResult, out_dir: Path, *, prefix: str = "tune_",
                  design_figures: list[Path] | None = None) -> StageReport:
    """The main job's tuning section: write the outputs (:func:`write_outputs`) and summarise them.

    Parameters
    ----------
    result : TuningResult
        Tuned (and verified) gains, e.g. from :func:`shoulder_ctrl.tuning.tune_and_verify`.
    out_dir : Path
        Folder for the files.
    design_figures : list of Path, optional
        What :func:`figures` returned when the design figures were already handed over (before
        the verification); default: draw them here.

    Returns
    -------
    StageReport
        Stage "tune": the JSON summary without its "workspace" entry, the report section, the files.
    """
    files = write_outputs(result, out_dir, prefix=prefix, design_figures=design_figures)
    s = result.summary()
    s.pop("workspace", None)
    return StageReport("tune", "Controller design and gain tuning", s, report_markdown(result, prefix), result.success,
                       tuple(files), verdicts=tuple(result.verdicts))


def verification_figure(result: TuningResult, out_dir: Path, prefix: str = "tune_") -> list[Path]:
    """Predicted (dashed) against simulated (solid) joint errors (mrad) of every verification case."""
    traces = result.traces
    if not traces:
        return []
    path = Path(out_dir) / f"{prefix}verify.png"
    if not figures_on():
        return [path]
    cases = []
    for name, t, e_sim, e_pred, joints in traces:
        t = np.asarray(t, float)
        sim = [decimate(t, 1e3 * e_sim[:, j]) for j in joints]
        pred = None if e_pred is None else [decimate(t[:len(e_pred)], 1e3 * e_pred[:len(t), j]) for j in joints]
        cases.append((name, list(joints), sim, pred))
    return [render_figure(draw_verification, cases, path)]


def draw_verification(cases: list):
    """Figure: one panel per verification case, simulated (solid) and predicted (dashed) errors (mrad):
    joint errors theta - theta_ref, or Euler-angle errors psi - psi_ref for a case named a task-space
    error (the computed-torque law's); the joints' legend under the title, a task-space panel's beside it."""
    from matplotlib.transforms import offset_copy
    n, cols = len(cases), 3
    rows = (n + cols - 1) // cols
    h = 3.0 * rows + 1.2
    fig, ax = new_figure(rows, cols, figsize=(15, h), top=1.05, right=1.6, wspace=0.8)
    colors = ("tab:blue", "tab:orange", "tab:green")
    handles = {}
    for k, (name, joints, sim, pred) in enumerate(cases):
        a = ax[k // cols, k % cols]
        task = "task-space" in name
        for i, j in enumerate(joints):
            what = AXES[j] if task else f"joint {j + 1}"
            line, = a.plot(*sim[i], color=colors[j], lw=1.2, label=f"{what} simulated")
            if not task:
                handles.setdefault(line.get_label(), line)
            if pred is not None:
                line, = a.plot(*pred[i], color=colors[j], lw=1.0, ls="--", label=f"{what} predicted")
                if not task:
                    handles.setdefault(line.get_label(), line)
        a.set_title(name, fontsize=8)
        a.set(xlabel="time t (s)",
              ylabel="Euler-angle error psi - psi_ref (mrad)" if task else "joint error theta - theta_ref (mrad)")
        a.grid(alpha=0.3)
        if task:
            legend_outside(a, fontsize=7)
    for k in range(n, rows * cols):
        ax[k // cols, k % cols].axis("off")
    fig.suptitle("Verification: tracking errors, simulated (solid) against predicted by the linear "
                 "model (dashed)", fontsize=10)
    if handles:
        order = sorted(handles, key=lambda s: (s.split()[1], s.split()[2] != "simulated"))
        fig.legend([handles[k] for k in order], order, loc="upper center", ncol=len(order), fontsize=7,
                   bbox_to_anchor=(0.5, 1.0), borderaxespad=0.0,
                   bbox_transform=offset_copy(fig.transFigure, fig, y=-0.45, units="inches"))
    return fig

