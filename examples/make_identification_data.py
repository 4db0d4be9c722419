"""Example identification data: the "built" shoulder simulated, standing in for the real machine.

The truth is the problem's nominal shoulder with every body's density changed by -30 .. +30 % and joint
friction added (shoulder_ctrl.identification.simulated.true_parameters); the nominal model's PD +
feed-forward law tracks the excitation on it in the package's closed-loop simulator at 1 kHz; the joint
angles are rounded to 14-bit encoder counts and the torques get 2 mN*m of Gaussian noise. Writes into
--out (nothing else):

* identification.csv: the excitation (from ``shoulder-ctrl excite``'s excitation.json, or designed here),
  three periods;
* validation.csv: the problem's [motion] (the paper's Eq. 27 motion for the shipped problems), another
  motion than the excitation;
* truth.json: the true parameter vector p and the density factors and friction used.

Usage (the README's bring-up workflow)::

    shoulder-ctrl excite problems/shoulder_waypoints.toml --out out/excite
    python examples/make_identification_data.py problems/shoulder_waypoints.toml \
        --excitation out/excite/excitation.json --out out/identification_data
    shoulder-ctrl identify problems/shoulder_waypoints.toml out/identification_data/identification.csv \
        --validate out/identification_data/validation.csv --out out/identify
    shoulder-ctrl run out/identify/identified.toml --out out/run_identified
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("problem", nargs="?", default="problems/shoulder_waypoints.toml")
    ap.add_argument("--excitation", type=Path, help="excitation.json of shoulder-ctrl excite (default: design one)")
    ap.add_argument("--periods", type=int, default=3, help="periods of the excitation recorded")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=Path("out/identification_data"))
    args = ap.parse_args(argv)

    from shoulder_ctrl.identification import ExcitationSettings, design_excitation
    from shoulder_ctrl.identification.excitation import excitation_from_dict
    from shoulder_ctrl.identification.simulated import DENSITY_FACTORS, simulate_measurements, true_parameters
    from shoulder_ctrl.problem import load_problem
    from shoulder_ctrl.report.writers import write_csv, write_json

    problem = load_problem(args.problem)
    model = problem.model
    model.compile()
    if args.excitation is not None:
        coefficients = json.loads(args.excitation.read_text())["coefficients"]
        excitation = excitation_from_dict(coefficients, model, args.periods)
    else:
        excitation = design_excitation(model, ExcitationSettings(starts=2)).trajectory.repeated(args.periods)
    p_true = true_parameters(model)
    truth = model.with_parameters(p_true)
    args.out.mkdir(parents=True, exist_ok=True)
    cols = simulate_measurements(model, truth, excitation, seed=args.seed)
    write_csv(args.out / "identification.csv", cols, fmt="%.10g")
    if problem.motion is not None:
        validation = problem.motion
    else:
        validation = design_excitation(model, ExcitationSettings(starts=1, seed=args.seed + 1, period=6.0)).trajectory
    write_csv(args.out / "validation.csv", simulate_measurements(model, truth, validation, seed=args.seed + 1),
              fmt="%.10g")
    write_json(args.out / "truth.json", {"p": p_true, "density_factors": list(DENSITY_FACTORS),
                                         "viscous_friction_added": p_true[-6:-3], "coulomb_friction_added": p_true[-3:]})
    print(f"wrote {args.out}/identification.csv, validation.csv, truth.json")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
