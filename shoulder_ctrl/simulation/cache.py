"""The simulator's cache of built and compiled Functions, per model (weakly), and batch compilation.

* ``_cached(model, key, build)``: the entry, built on first use;
* ``_pending`` / ``_pending_cases``: entries still to compile, as :func:`compile_pending` takes them
  (several laws as one library: :class:`SwitchCase`);
* :func:`compile_pending`: compile several missing entries at once (concurrent C compilers) before
  the runs that need them;
* ``_law_key``: the hash of a controller's serialised law, the part of a key a law contributes.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass

import casadi as ca

from ..codegen import compiled_many
from ..controllers import Controller

_FUN_CACHE: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def _cached(model, key, build):
    store = _FUN_CACHE.setdefault(model, {})
    if key not in store:
        store[key] = build()
    return store[key]


def _pending(model, key, build, wrap=None) -> list:
    """The compilation of the cache entry ``(model, key)`` still to do: ``[(ident, build, install)]``, or [].

    ``build()`` gives the uncompiled Function; ``install(fun)`` stores ``wrap(fun)`` (default ``fun``),
    the compiled Function, as the entry :func:`_cached` returns.
    """
    store = _FUN_CACHE.setdefault(model, {})
    if key in store:
        return []

    def install(fun):
        store.setdefault(key, fun if wrap is None else wrap(fun))
    return [((id(model), key), build, install)]


@dataclass(frozen=True)
class SwitchCase:
    """One case of a compiled ``Function.conditional``: ``fun`` called with ``case`` as its first input.

    Attributes
    ----------
    fun : casadi.Function
        The compiled switch: inputs (case index, then the case's own inputs).
    case : int
        The index of this entry's Function among the switch's cases.
    """

    fun: ca.Function
    case: int


def _pending_cases(model, entries, name: str) -> list:
    """Cache entries ``[(key, build)]`` of ``model`` still to compile, as one library when several.

    The library is a ``Function.conditional`` whose case k is the k-th missing entry's Function (the
    Functions they share, e.g. the plant's RK4 step, are generated and compiled once); each entry is
    installed as ``SwitchCase(fun, k)``. The Functions must have the same inputs and outputs.
    """
    store = _FUN_CACHE.setdefault(model, {})
    missing = list({key: build for key, build in entries if key not in store}.items())
    if len(missing) < 2:
        return [p for key, build in missing for p in _pending(model, key, build)]

    def build():
        funs = [b() for _, b in missing]
        return ca.Function.conditional(name, funs, funs[0])

    def install(fun):
        for case, (key, _) in enumerate(missing):
            store.setdefault(key, SwitchCase(fun, case))
    return [((id(model), tuple(k for k, _ in missing)), build, install)]


def compile_pending(pending) -> None:
    """Build the pending Functions and compile them together (:func:`~shoulder_ctrl.codegen.compiled_many`).

    Parameters
    ----------
    pending : iterable of (ident, build, install)
        As ``_pending`` (and :func:`shoulder_ctrl.tuning.predict.linearisation_pending`) give them:
        ``build()`` -> the casadi.Function to compile, ``install(compiled)`` stores the result; an
        ``ident`` seen before is skipped. The C compilers run concurrently, in this order (list the
        longest first).
    """
    seen, todo = set(), []
    for ident, build, install in pending:
        if ident not in seen:
            seen.add(ident)
            todo.append((build(), install))
    for (_, install), fun in zip(todo, compiled_many([f for f, _ in todo])):
        install(fun)


_LAW_KEYS: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def _law_key(controller: Controller, parametric: bool = False) -> str:
    # the hash of the serialised law (about 1.4 ms), once per controller and law object;
    # ``parametric``: of ``law_p`` (the same for every gain of one kind and model)
    law = controller.law_p if parametric else controller.law
    hit = _LAW_KEYS.get(controller, {}).get(parametric)
    if hit is not None and hit[0] is law:
        return hit[1]
    import hashlib
    key = hashlib.sha256(law.serialize().encode()).hexdigest()[:16]
    _LAW_KEYS.setdefault(controller, {})[parametric] = (law, key)
    return key
