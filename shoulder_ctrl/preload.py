"""The modules the selection's closed loop imports, imported beside the sizing (:func:`start`) and
before the fork (:func:`finish`), so that a forked child inherits them instead of importing them again.

python-control pulls in matplotlib and scipy.signal: with the job's own modules 0.6-0.8 s of imports
(2 cores), the same whatever the sizing finds. The main job's select-motors stage calls :func:`start`
before its sizing: the sizing's time is mostly IPOPT's smooth plan, and CasADi releases the GIL while a
Function runs, so a thread imports on the otherwise idle second core. :func:`finish` (the closed loop,
before it forks) waits for that thread, then imports whatever is still missing; no thread of ours is
importing at the fork.
"""

from __future__ import annotations

import importlib
import sys
import threading

#: the thread of :func:`start` until :func:`finish` joins it
_THREAD: threading.Thread | None = None
#: the interpreter's thread switch interval while that thread imports, s (the default is 5 ms)
SWITCH_INTERVAL = 2e-4
#: this package's modules a closed-loop job imports on first use
JOB_MODULES = ("decision", "simulation", "simulation.stage", "timing", "tuning")


def _import_all() -> None:
    from .imports import python_control
    for name in JOB_MODULES:
        importlib.import_module(f"{__package__}.{name}")
    python_control()


def start() -> None:
    """Begin the imports in a thread (a no-op when it runs already or python-control is loaded).

    IPOPT's iteration callback needs the GIL once per iteration: while the thread runs, the switch
    interval is :data:`SWITCH_INTERVAL` (with the 5 ms default the callback waited and the sizing took
    longer than importing after it). toppra is imported here first: the only deferring import the
    sizing makes (:func:`~shoulder_ctrl.imports.import_deferring` also holds a lock, so two never see
    each other's stand-ins).
    """
    global _THREAD
    if _THREAD is not None or "control" in sys.modules:
        return
    from .timing.reachability import _toppra
    _toppra()
    previous = sys.getswitchinterval()
    sys.setswitchinterval(min(previous, SWITCH_INTERVAL))
    ours = sys.getswitchinterval()                   # as the interpreter stores it (2e-4 reads 1.9999e-4)

    def work():
        try:
            _import_all()
        except Exception:        # noqa: BLE001  (finish imports them again and raises there)
            pass
        finally:
            if sys.getswitchinterval() == ours:      # unless someone else changed it since
                sys.setswitchinterval(previous)

    _THREAD = threading.Thread(target=work, name="shoulder_ctrl-preload", daemon=True)
    _THREAD.start()


def finish() -> None:
    """Wait for :func:`start`'s thread (if any), then import what is still missing (an import error is
    raised here)."""
    global _THREAD
    thread, _THREAD = _THREAD, None
    if thread is not None:
        thread.join()
    _import_all()
