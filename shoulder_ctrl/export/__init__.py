"""Export a designed controller as a dependency-free C99 library, checked against the simulator.

``export_controller(scenario, out_dir) -> ExportResult`` writes ``<prefix>.h``, ``<prefix>.c``,
``<prefix>_casadi.c`` (CasADi-generated numerics; OSQP's generated solver in ``osqp/`` for the
QP law), a Makefile and a README; ``build_shared_library`` compiles it and
:class:`ExportedLibrary` calls it through ctypes. See ``docs/export.md``.
"""

from .build import BuildError, ExportedLibrary, build_shared_library, find_compiler
from .exporter import CSpec, ExportResult, export_controller
from .functions import WorkSizes
from .reference import ReferenceSpec, reference_spec

__all__ = ["BuildError", "CSpec", "ExportResult", "ExportedLibrary", "ReferenceSpec", "WorkSizes",
           "build_shared_library", "export_controller", "find_compiler", "reference_spec"]
