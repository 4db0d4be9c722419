"""Draw docs/figures/limb.png: one limb of the general spherical 3-RRR (docs/model.md, "Geometry and conventions").

Limb 1 of problems/spm_symmetric.toml at the home posture: the base axis U, the platform axis V, the
cones of half-angle alpha1 about U and alpha2 about V, their two intersections (the middle axis W of
each working mode, m = sign(W . (U x V))), the links as great-circle arcs U -> W and W -> V, and the body
frames of the frame link (U, e2, e3) and the connecting link (W, f2, f3). The middle axis is computed
with the model's own function, so the figure shows what the code does.

    python docs/figures/make_limb_figure.py            # writes docs/figures/limb.png
"""

from __future__ import annotations

from pathlib import Path

import casadi as ca
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from shoulder_ctrl.kinematics import middle_axis  # noqa: E402

HERE = Path(__file__).resolve().parent
ALPHA1, ALPHA2 = np.radians(65.0), np.radians(80.0)
U = np.array([0.816496580927726, 0.0, 0.5773502691896258])
V = np.array([0.40824829046386313, 0.7071067811865475, 0.5773502691896258])


def unit(v):
    return v / np.linalg.norm(v)


def circle(axis, half_angle, n=200):
    """Points of the cone of half-angle ``half_angle`` about ``axis`` on the unit sphere, (n, 3)."""
    a = unit(axis)
    p = unit(np.cross(a, [0.0, 0.0, 1.0]) if abs(a[2]) < 0.9 else np.cross(a, [1.0, 0.0, 0.0]))
    q = np.cross(a, p)
    t = np.linspace(0, 2 * np.pi, n)[:, None]
    return np.cos(half_angle) * a + np.sin(half_angle) * (np.cos(t) * p + np.sin(t) * q)


def arc(a, b, n=60):
    """The great-circle arc from unit a to unit b, (n, 3)."""
    ang = np.arccos(np.clip(a @ b, -1, 1))
    t = np.linspace(0, 1, n)[:, None]
    return (np.sin((1 - t) * ang) * a + np.sin(t * ang) * b) / np.sin(ang)


def main(out: Path = HERE / "limb.png") -> Path:
    W = {m: np.asarray(middle_axis(ca.DM(U), ca.DM(V), float(m), (ALPHA1, ALPHA2))).ravel() for m in (1, -1)}
    Wm = W[-1]                                        # spm_symmetric's working mode
    e2 = unit(Wm - (Wm @ U) * U)
    e3 = np.cross(U, e2)
    f2 = unit(V - (V @ Wm) * Wm)
    f3 = np.cross(Wm, f2)

    fig = plt.figure(figsize=(7.5, 7.0))
    ax = fig.add_subplot(projection="3d")
    # the unit sphere, faint
    uu, vv = np.meshgrid(np.linspace(0, 2 * np.pi, 40), np.linspace(0, np.pi, 20))
    ax.plot_wireframe(np.cos(uu) * np.sin(vv), np.sin(uu) * np.sin(vv), np.cos(vv), color="0.88", lw=0.4)
    # the two cones
    for axis, half, colour, name in ((U, ALPHA1, "tab:blue", "cone about U, half-angle alpha1"),
                                     (V, ALPHA2, "tab:red", "cone about V, half-angle alpha2")):
        c = circle(axis, half)
        ax.plot(*c.T, color=colour, lw=0.9, ls="--", label=name)
    # axes from O
    for vec, colour, label in ((U, "tab:blue", "U (base axis, actuated)"), (V, "tab:red", "V = R V0 (platform axis)"),
                               (Wm, "tab:green", "W (middle axis), working mode m = -1")):
        ax.quiver(0, 0, 0, *vec, color=colour, lw=2.2, arrow_length_ratio=0.08, label=label)
    ax.quiver(0, 0, 0, *W[1], color="tab:green", lw=1.0, ls=":", arrow_length_ratio=0.06,
              label="W of the other working mode, m = +1")
    # links as arcs, with their angles
    ax.plot(*arc(U, Wm).T, color="k", lw=3.0, label="frame link (arc U -> W)")
    ax.plot(*arc(Wm, V).T, color="0.45", lw=3.0, label="connecting link (arc W -> V)")
    mid1, mid2 = unit(U + Wm), unit(Wm + V)
    ax.text(*(1.3 * mid1 - 0.15 * e3), "alpha1", color="k", fontsize=10)
    ax.text(*(1.25 * mid2 + 0.1 * f3), "alpha2", color="0.35", fontsize=10)
    # intersections of the cones: the middle axis of either working mode
    for m, Wk in W.items():
        ax.scatter(*Wk, color="tab:green", s=30 if m == -1 else 14, depthshade=False)
    # body frames drawn at the middle of each link (axes as columns: frame link (U, e2, e3), connecting
    # link (W, f2, f3)), short arrows
    s = 0.32
    for base, vecs, colour, names in ((mid1, (U, e2, e3), "tab:purple", ("U", "e2", "e3")),
                                      (mid2, (Wm, f2, f3), "tab:olive", ("W", "f2", "f3"))):
        for vec, name in zip(vecs, names):
            ax.quiver(*base, *(s * vec), color=colour, lw=1.4, arrow_length_ratio=0.18)
            if name in ("e2", "e3", "f2", "f3"):
                ax.text(*(base + 1.15 * s * vec), name, color=colour, fontsize=9)
    # the fixed frame, grey
    for k, name in enumerate("XYZ"):
        e = np.eye(3)[k]
        ax.quiver(0, 0, 0, *(0.35 * e), color="0.6", lw=0.8, arrow_length_ratio=0.15)
        ax.text(*(0.4 * e), name, color="0.5", fontsize=8)
    for vec, name in ((U, "U"), (V, "V"), (Wm, "W")):
        ax.text(*(1.1 * vec), name, fontsize=12, fontweight="bold")
    ax.text(0, 0, -0.12, "O", fontsize=11)
    ax.plot([], [], color="tab:purple", lw=1.4, label="frame link frame (U, e2, e3), e2 = n(W - (W.U) U)")
    ax.plot([], [], color="tab:olive", lw=1.4, label="connecting link frame (W, f2, f3), f2 = n(V - (V.W) W)")
    ax.set_box_aspect((1, 1, 1), zoom=1.45)
    ax.set(xlim=(-0.9, 0.9), ylim=(-0.9, 0.9), zlim=(-0.9, 0.9))
    ax.set_axis_off()
    ax.view_init(elev=24, azim=35)
    ax.set_title("One limb: U, W, V through O, link angles alpha1 = angle(U, W), alpha2 = angle(W, V)\n"
                 "(limb 1 of problems/spm_symmetric.toml at home: alpha1 = 65 deg, alpha2 = 80 deg)", fontsize=10)
    fig.legend(loc="lower center", ncol=2, fontsize=7.5, frameon=False)
    fig.subplots_adjust(left=0.0, right=1.0, top=0.93, bottom=0.17)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


if __name__ == "__main__":
    print(main())
