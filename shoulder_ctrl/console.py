"""The ``shoulder-ctrl`` console script: :func:`shoulder_ctrl.cli.main`, then the exit without the
interpreter's teardown."""

from __future__ import annotations

import os
import sys
from typing import Callable, Optional


def entry(main: Optional[Callable[[], int]] = None) -> None:
    """Run the command line (``main``, default :func:`shoulder_ctrl.cli.main`) and end the process
    with its exit code, skipping CPython's finalisation.

    After a command the process has nothing left to do but free what it built: the finalisation
    (every module, CasADi's Functions and loaded code, numpy's buffers) took 0.4-0.6 s after
    ``shoulder-ctrl run`` on the paper's problem, against 0.07 s for this exit (2 cores). The exit
    hooks registered with :mod:`atexit` still run (the figure workers are stopped there, and a
    library's own clean-ups), standard output and error are flushed, and every file the command
    wrote was closed by the command itself (:mod:`shoulder_ctrl.report.writers` writes atomically).
    A caller of :func:`~shoulder_ctrl.cli.main` in its own process keeps the normal exit. An
    exception out of ``main`` (a bug) leaves by the normal exit, with its traceback.
    """
    if main is None:
        from .cli import main
    code = main()
    import atexit
    try:
        atexit._run_exitfuncs()         # noqa: SLF001  (the registered hooks, before the fast exit)
    finally:
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except (OSError, ValueError):   # a closed pipe or stream: nothing more can be told
                code = code or 1
        os._exit(code)
