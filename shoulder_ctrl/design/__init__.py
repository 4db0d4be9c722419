"""Design of the shoulder for a task (issue 23): geometry and mass model chosen together under
workspace, singularity, dexterity, clearance and drive constraints, by a multi-objective optimiser.

Modules: :mod:`.settings` (the ``[design]`` table), :mod:`.family` (design variables -> axes, arcs'
mass model, parameter vector p; the plain :class:`~shoulder_ctrl.mechanism.Mechanism`), :mod:`.free_family`
and :mod:`.free_settings` (the free-axes family, ``[design] family = "free"``: per-limb axes and link angles),
:mod:`.evaluate` (a population's metrics in one batch through the parametric model; the plain
per-design path), :mod:`.study` (NSGA-II, the runner local / Dask, the re-check, the chosen designs),
:mod:`.refine` (gradient refinement), :mod:`.recommended` (the main job on the recommended design;
``report.design.write_study`` writes the study's files, then runs it). ``report.design`` writes the results.
"""

from .evaluate import METRICS, Context, Samples, evaluate_block, plain_metrics, plain_metrics_of, samples
from .family import VARIABLES, Family, arc_body, arc_parameters, family_frame, family_members, symmetric_axes
from .settings import DESIGN_KEYS, OBJECTIVES, DesignSettings, design_settings
from .recommended import MainJobSummary, run_main_job
from .study import DesignPoint, DesignStudyResult, make_family, run_design

__all__ = ["METRICS", "Context", "Samples", "evaluate_block", "plain_metrics", "plain_metrics_of", "samples",
           "VARIABLES", "Family", "arc_body", "arc_parameters", "family_frame", "family_members", "symmetric_axes",
           "DESIGN_KEYS", "OBJECTIVES", "DesignSettings", "design_settings", "DesignPoint", "DesignStudyResult",
           "make_family", "run_design", "MainJobSummary", "run_main_job"]
