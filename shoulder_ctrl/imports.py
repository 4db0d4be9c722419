"""Importing a dependency without the heavy modules it imports but does not use at import time.

toppra imports ``matplotlib.pyplot`` for its plotting helpers (about 1 s) and python-control
imports SciPy's signal package, whose peak finder imports ``scipy.stats`` for one function
(about 0.3 s of generated distribution docstrings): neither is needed by what this package calls.
:func:`import_deferring` imports such a dependency with stand-in modules in ``sys.modules`` for
the heavy ones; the stand-ins leave ``sys.modules`` right after, and whatever the dependency kept
of them loads the real module at its first use. If the dependency needs more of a stand-in at
import time than it offers, it is imported plainly instead (the same module, only slower).
"""

from __future__ import annotations

import importlib
import sys
import threading
import types

#: held while stand-ins are in ``sys.modules``: two deferring imports (e.g. toppra's in this thread and
#: python-control's in :func:`shoulder_ctrl.preload.start`'s thread) never see each other's stand-ins
_STAND_IN_LOCK = threading.RLock()


class OnUse(types.ModuleType):
    """Stand-in for a module: the first attribute read imports the real module and reads it there."""

    def __getattr__(self, attr):
        if sys.modules.get(self.__name__) is self:
            del sys.modules[self.__name__]
        return getattr(importlib.import_module(self.__name__), attr)


class LazyFunctions(types.ModuleType):
    """Stand-in for a module whose functions are only imported by name (``from m import f``): each
    name read is a function that imports the real module when it is called."""

    def __getattr__(self, attr):
        if attr.startswith("__"):
            raise AttributeError(attr)
        name = self.__name__

        def call(*args, **kwargs):
            return getattr(importlib.import_module(name), attr)(*args, **kwargs)

        call.__name__ = call.__qualname__ = attr
        return call


def import_deferring(name: str, stand_ins: dict[str, type]) -> types.ModuleType:
    """``import name`` with ``stand_ins`` (module name -> :class:`OnUse` or :class:`LazyFunctions`)
    standing in for those modules that are not loaded yet.

    Parameters
    ----------
    name : str
        The module to import (e.g. ``"toppra"``).
    stand_ins : dict of str to type
        Modules to defer during the import and the kind of stand-in for each.

    Returns
    -------
    module
        ``name``, imported (plainly when it is loaded already or needs more of a stand-in).
    """
    done = _loaded(name)
    if done is not None:
        return done
    if name in sys.modules:              # another thread still initialises it: import_module waits for it
        return importlib.import_module(name)
    with _STAND_IN_LOCK:
        if name in sys.modules:
            return importlib.import_module(name)
        return _import_with(name, stand_ins)


def _loaded(name: str) -> types.ModuleType | None:
    """``sys.modules[name]`` once its import has finished (in any thread), else None."""
    mod = sys.modules.get(name)
    if mod is None or getattr(getattr(mod, "__spec__", None), "_initializing", False):
        return None
    return mod


def _import_with(name: str, stand_ins: dict[str, type]) -> types.ModuleType:
    """:func:`import_deferring`'s import, under :data:`_STAND_IN_LOCK`."""
    stubs = {m: kind(m) for m, kind in stand_ins.items() if m not in sys.modules}
    for m, stub in stubs.items():           # a stand-in package's submodule stand-in is its attribute
        parent, _, child = m.rpartition(".")
        if parent in stubs:
            setattr(stubs[parent], child, stub)
    sys.modules.update(stubs)
    try:
        return importlib.import_module(name)
    except Exception:        # noqa: BLE001  (it needs more of a stand-in at import: import it plainly)
        for m in [m for m in sys.modules if m == name or m.startswith(name + ".")]:
            del sys.modules[m]
    finally:
        for m, stub in stubs.items():
            if sys.modules.get(m) is stub:
                del sys.modules[m]
    return importlib.import_module(name)


def python_control() -> types.ModuleType:
    """``import control`` (python-control) with ``scipy.stats`` deferred (SciPy's peak finder keeps a
    function that imports it when called)."""
    return import_deferring("control", {"scipy.stats": LazyFunctions})
