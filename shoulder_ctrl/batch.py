"""Low-overhead numpy evaluation of CasADi Functions: batched (:class:`BatchFunction`, N samples
through ``Function.map``) and single calls (:class:`FastCall`, through the buffer interface)."""

from __future__ import annotations

import numpy as np


class BatchFunction:
    """Evaluate a CasADi Function over N samples through ``Function.map`` with numpy buffers.

    Inputs are numpy arrays of shape (N, n_i) (or (N,) for scalar inputs); outputs come back
    as arrays of shape (N, m_j) (column vectors only). The mapped Function and its zero-copy
    buffer are cached per N, so repeated calls pay no conversion to and from ``casadi.DM``.
    Not thread-safe (one buffer per N).

    Parameters
    ----------
    fun : casadi.Function
        Column-vector inputs and outputs; compile it first (see :mod:`shoulder_ctrl.codegen`).
    """

    def __init__(self, fun):
        self.fun = fun
        self._cache: dict[int, tuple] = {}
        self._rows = [fun.size1_out(i) for i in range(fun.n_out())]

    def __call__(self, *args):
        args = [np.ascontiguousarray(a, dtype=float) for a in args]
        n = len(args[0])
        entry = self._cache.get(n)
        if entry is None:
            if len(self._cache) > 16:
                self._cache.clear()
            fmap = self.fun.map(n)
            buf, trigger = fmap.buffer()
            entry = self._cache[n] = (fmap, buf, trigger)
        _, buf, trigger = entry
        outs = [np.empty((n, r)) for r in self._rows]
        for i, a in enumerate(args):
            buf.set_arg(i, memoryview(a))
        for i, o in enumerate(outs):
            buf.set_res(i, memoryview(o))
        trigger()
        return outs


class FastCall:
    """Low-overhead numpy calls of a ``casadi.Function`` through its buffer interface.

    ``FastCall(fun)(a, b, ...)`` copies the arguments into preallocated float arrays, evaluates
    and returns the list of output arrays (each flat, column-major nonzeros, dense outputs
    assumed). The output arrays are reused by the next call: copy what you keep. About 5 us a
    call instead of about 100 us for ``fun(a, b, ...)`` on numpy arguments.

    Parameters
    ----------
    fun : casadi.Function
        Dense inputs and outputs; compile it first for speed (see :mod:`shoulder_ctrl.codegen`).
    """

    def __init__(self, fun):
        self.fun = fun
        self._buf, self._eval = fun.buffer()
        self._args = [np.zeros(fun.nnz_in(i)) for i in range(fun.n_in())]
        self._res = [np.zeros(fun.nnz_out(i)) for i in range(fun.n_out())]
        for i, a in enumerate(self._args):
            self._buf.set_arg(i, memoryview(a))
        for i, r in enumerate(self._res):
            self._buf.set_res(i, memoryview(r))

    def __call__(self, *args) -> list[np.ndarray]:
        for a, v in zip(self._args, args):
            a[:] = v
        self._eval()
        return self._res
