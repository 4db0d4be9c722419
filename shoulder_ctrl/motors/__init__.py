"""Motor and gearhead selection for the three actuated joints, driven by the coupled dynamics.

The study runs in one direction::

    catalog = load_catalog()                       # validated [[motor]] / [[gearhead]] rows
    cycles = [duty_cycle(problem, "motion")]       # or "plan:topp", or a CSV file
    result = select(problem, catalog, cycles)      # -> SelectionResult (success, message, ...)
    result.table(0); result.summary()
    shoulder_ctrl.report.motors.write_selection(result, "out/motors")   # CSV, JSON, figures

Every candidate is a motor with a gearhead (its ratio) or driven directly (ratio 1). The load
of each joint comes from ONE batched evaluation of the model along each duty cycle; the checks
of all candidates are then vectorised numpy over (candidates x samples). Nothing here draws or
writes files: :mod:`shoulder_ctrl.report.motors` renders the results.

Modules, in the order the data flows:

* :mod:`.catalog`: the catalogue schema, :func:`load_catalog`, :func:`candidates` (motor x gearhead);
* :mod:`.loads`: :class:`DutyCycle` (:func:`duty_cycle`, :func:`read_cycle_csv`) and :func:`joint_loads`;
* :mod:`.options`: :class:`SizingOptions` (ambient, temperature coefficients, objective, ...);
* :mod:`.thermal`: the two-node thermal network, periodic steady state and cold-start transient;
* :mod:`.checks`: the physics of a candidate on a load and the vectorised checks (:func:`evaluate_chunk`);
* :mod:`.runner`: candidate blocks on local threads or a Dask cluster, the progress bar;
* :mod:`.selection`: :func:`select`, the worst case over the cycles, :func:`rank`, :class:`SelectionResult`;
* :mod:`.decision`: voltage-variant groups, the margin verdicts and the decision block of a selection;
* :mod:`.pareto`: co-design, each candidate with its own time-optimal cycle (:func:`codesign`, Pareto front);
* :mod:`.study`: ``[selection]`` settings and the one-call :func:`run_study` (and the main job's variant).
"""

from .catalog import (DEFAULT_CATALOG, DIRECT_DRIVE, GEAR_NUMBERS, MOTOR_NUMBERS, _PARAMS, CandidateSet, Catalog,
                      CatalogRow, GearheadSpec, MotorSpec, candidates, load_catalog)
from .checks import (CHECKS, FAIL, FEASIBLE, NA, PASS, REJECTED, SKIP, STATUS_NAMES, UNVERIFIED, VERDICTS,
                     _load_features, candidate_losses, evaluate_chunk, missing_keys, operating_points)
from .decision import MARGIN_CHECKS, VariantGroups, decision_entry, joint_verdicts, objective_note, variant_groups
from .loads import (MAX_CYCLE_SAMPLES, DutyCycle, JointLoad, check_cycle_size, cycle_from_motion, duty_cycle,
                    joint_loads, load_model, read_cycle_csv)
from .options import COPPER_COEFFICIENT, OBJECTIVES, REFERENCE_TEMPERATURE_C, SizingOptions
from .pareto import (CodesignOptions, CodesignPoint, CodesignResult, _planner_limits, codesign, codesign_one,
                     pareto_front)
from .runner import SCHEDULER_TIMEOUT_S
from .selection import CycleEvaluation, JointRanking, SelectionResult, rank, select
from .study import MIN_DT_S, StudySettings, default_cycles, run_study, stage_study, study_settings
from .thermal import ThermalSteadyState, periodic_thermal, thermal_matrices, thermal_transient

__all__ = [
    "DEFAULT_CATALOG", "DIRECT_DRIVE", "GEAR_NUMBERS", "MOTOR_NUMBERS", "CandidateSet", "Catalog", "CatalogRow",
    "GearheadSpec", "MotorSpec", "candidates", "load_catalog",
    "CHECKS", "FAIL", "FEASIBLE", "NA", "PASS", "REJECTED", "SKIP", "STATUS_NAMES", "UNVERIFIED", "VERDICTS",
    "candidate_losses", "evaluate_chunk", "missing_keys", "operating_points",
    "MARGIN_CHECKS", "VariantGroups", "decision_entry", "joint_verdicts", "objective_note", "variant_groups",
    "MAX_CYCLE_SAMPLES", "check_cycle_size", "DutyCycle", "JointLoad", "cycle_from_motion", "duty_cycle", "joint_loads", "load_model", "read_cycle_csv",
    "COPPER_COEFFICIENT", "OBJECTIVES", "REFERENCE_TEMPERATURE_C", "SizingOptions",
    "CodesignOptions", "CodesignPoint", "CodesignResult", "codesign", "codesign_one", "pareto_front",
    "SCHEDULER_TIMEOUT_S",
    "CycleEvaluation", "JointRanking", "SelectionResult", "rank", "select",
    "MIN_DT_S", "StudySettings", "default_cycles", "run_study", "stage_study", "study_settings",
    "ThermalSteadyState", "periodic_thermal", "thermal_matrices", "thermal_transient",
]
