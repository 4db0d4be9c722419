"""Low-overhead numpy evaluation of CasADi Functions: batched (:class:`BatchFunction`, N samples
through ``Function.map``; :class:`BlockMap`, N samples through one compiled map of a fixed block,
the loop over samples in C) and single calls (:class:`FastCall`, through the buffer interface)."""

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


class BlockMap:
    """Evaluate N samples through a Function mapped over a fixed block of samples in C.

    ``Function.map(n)`` of a compiled Function loops over the samples in CasADi's C++ (about
    200 ns a sample around a kernel of about 140 ns); a map code-generated *with* its kernel
    loops in C. ``BlockMap`` takes such a compiled map of ``block`` samples, runs it over the
    whole blocks of a batch in place (the rows of C-ordered (N, k) arrays are CasADi's
    column-major k x N matrices) and the last partial block through a padded scratch copy.
    Results are those of the per-sample Function, bit for bit (the same generated code).
    Not thread-safe (one buffer).

    Parameters
    ----------
    block_fun : casadi.Function
        ``fun.map(name, "serial", block, [], [])`` of a Function with dense column-vector (or
        column-major matrix) inputs and outputs, compiled (see :mod:`shoulder_ctrl.codegen`).
    block : int
        Its number of samples.
    """

    def __init__(self, block_fun, block: int):
        self.fun = block_fun
        self.block = int(block)
        self._buf, self._eval = block_fun.buffer()
        self._n_in = [block_fun.nnz_in(i) // self.block for i in range(block_fun.n_in())]
        self._n_out = [block_fun.nnz_out(i) // self.block for i in range(block_fun.n_out())]
        self._scratch_in = [np.zeros((self.block, k)) for k in self._n_in]
        self._scratch_out = [np.zeros((self.block, k)) for k in self._n_out]

    def __call__(self, *args) -> list[np.ndarray]:
        """Outputs (N, m_j) of inputs ``args``, C-ordered float arrays (N, n_i) with a common N >= 1."""
        n, b = len(args[0]), self.block
        outs = [np.empty((n, k)) for k in self._n_out]
        buf, evaluate = self._buf, self._eval
        full = n - n % b
        for s in range(0, full, b):
            for i, a in enumerate(args):
                buf.set_arg(i, memoryview(a[s:s + b]))
            for i, o in enumerate(outs):
                buf.set_res(i, memoryview(o[s:s + b]))
            evaluate()
        if full < n:
            tail = n - full
            for i, (a, sc) in enumerate(zip(args, self._scratch_in)):
                sc[:tail] = a[full:]
                sc[tail:] = a[n - 1]         # padding: the last sample again (finite, discarded)
                buf.set_arg(i, memoryview(sc))
            for i, sc in enumerate(self._scratch_out):
                buf.set_res(i, memoryview(sc))
            evaluate()
            for o, sc in zip(outs, self._scratch_out):
                o[full:] = sc[:tail]
        return outs
