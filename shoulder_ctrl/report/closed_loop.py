"""The closed-loop selection's side-by-side table (Markdown and CSV) of the select-motors section.

Renders a :class:`~shoulder_ctrl.selection_loop.ClosedLoopSelection`: per configuration the cycle it
was planned with, the tracking error, saturation and backlash-induced error of its closed loop, its
smallest margin (rating / need, with the binding check), mass, cost and verdict.
"""

from __future__ import annotations

import csv
import io
import math

from .markdown import markdown_table

HEADER = ["rank", "drive", "cycle s", "max error deg", "rms error deg", "saturated", "gear deflection deg",
          "joint torque limit N*m", "reflected inertia kg*m^2", "min rating/need", "binding", "mass kg", "cost",
          "verdict", "why"]


def _n(x, fmt="{:.4g}") -> str:
    return "-" if x is None or not math.isfinite(float(x)) else fmt.format(float(x))


def rows(loop) -> list[list]:
    """One row per configuration, in the sizing's order (the pick marked)."""
    out = []
    for i, c in enumerate(loop.candidates):
        binding = ""
        if c.margins:
            j = min(range(len(c.margins)), key=lambda k: (c.margins[k].get("binding_margin") is None,
                                                          c.margins[k].get("binding_margin") or 0.0))
            binding = f"{c.margins[j].get('binding_check') or '-'} (joint {j + 1})"
        out.append([f"{c.rank + 1}{' (pick)' if i == loop.selected else ''}", c.label, _n(c.cycle_s),
                    _n(c.max_error_deg, "{:.3g}"), _n(c.rms_error_deg, "{:.3g}"), _n(c.saturated_fraction, "{:.3g}"),
                    _n(c.gear_deflection_deg, "{:.3g}"), "/".join(_n(x, "{:.3g}") for x in c.joint_max_torque_Nm),
                    "/".join(_n(x, "{:.3g}") for x in c.reflected_inertia_kgm2), _n(c.min_margin, "{:.3g}"), binding,
                    _n(c.mass_kg), _n(c.cost), c.status, c.reason or ""])
    return out


def closed_loop_markdown(loop) -> str:
    """The section's closed-loop part: the pick, the runner-up, the table."""
    lines = [f"**Closed loop** ({loop.backend}, {loop.elapsed_s:.1f} s): {loop.message}.", "",
             "Each configuration planned with its own drive limits and reflected inertia N^2 (J_m + J_g), the "
             "gains designed for it, PD + feedforward simulated with its efficiency, backlash and encoder; "
             "margins rating / need (>= 1 passes) of the sizing checks on its own cycle; gear deflection: the "
             "largest |theta_m - theta| across the gear (what a motor-side encoder does not see); mass and "
             "cost summed over the three joints.", "", markdown_table(HEADER[:-1], [r[:-1] for r in rows(loop)])]
    fails = [(c, r) for c, r in zip(loop.candidates, rows(loop)) if r[-1]]
    if fails:
        lines += [""] + [f"- rank {c.rank + 1}: {r[-1]}" for c, r in fails]
    return "\n".join(lines)


def closed_loop_csv(loop) -> str:
    """The table as CSV (``closed_loop.csv``), with the configuration's three drives and numbers."""
    buf = io.StringIO()
    wr = csv.writer(buf)
    wr.writerow(HEADER)
    for r in rows(loop):
        wr.writerow(r)
    return buf.getvalue()
