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

    def __getstate__(self) -> dict:
        """Pickled without the mapped Functions and their buffers (native memory): mapped again per N
        on first use after unpickling. ``fun`` itself must pickle (an uncompiled CasADi Function does)."""
        return {"fun": self.fun, "_rows": list(self._rows)}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._cache = {}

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
    assumed). The output arrays are reused by the next call: copy what you keep. About 1-3 us
    a call instead of about 100 us for ``fun(a, b, ...)`` on numpy arguments.

    Arguments that are float64 arrays of exactly the input sizes (1-D, ``nnz_in(i)`` values)
    are copied by :meth:`load` (a ``memoryview`` assignment: no shape query, no casting);
    anything else (lists, scalars, other dtypes or shapes) is cast and broadcast by numpy
    into the same buffers. The results are the same bit for bit either way.

    Parameters
    ----------
    fun : casadi.Function
        Dense inputs and outputs; compile it first for speed (see :mod:`shoulder_ctrl.codegen`).

    Attributes
    ----------
    load : callable
        ``load(a, b, ...)`` copies float64 arrays of exactly the input sizes into the input
        buffers; raises ``TypeError`` or ``ValueError`` (before any evaluation) for anything
        else, including a wrong number of arguments.
    evaluate : callable
        ``evaluate()`` evaluates ``fun`` on the input buffers into the output arrays.
    outputs : list of ndarray
        The output arrays, shape (nnz_out(j),), overwritten by every evaluation.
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
        self.load = _loader([memoryview(a) for a in self._args])
        self.evaluate = self._eval
        self.outputs = self._res

    def __call__(self, *args) -> list[np.ndarray]:
        try:
            self.load(*args)
        except (TypeError, ValueError):             # not float64 arrays of the input sizes
            for a, v in zip(self._args, args):
                a[:] = v
        self._eval()
        return self._res


def _loader(views):
    """``load(*args)``: ``views[i][:] = args[i]`` for every input, unrolled for up to four inputs.

    A ``memoryview`` slice assignment copies a buffer of the same format and shape (float64,
    (n_i,)) and raises ``ValueError`` (other format or shape) or ``TypeError`` (no buffer:
    lists, scalars) otherwise; a wrong number of arguments raises ``TypeError``.
    """
    if len(views) == 1:
        (m0,) = views

        def load(a0):
            m0[:] = a0
    elif len(views) == 2:
        m0, m1 = views

        def load(a0, a1):
            m0[:] = a0
            m1[:] = a1
    elif len(views) == 3:
        m0, m1, m2 = views

        def load(a0, a1, a2):
            m0[:] = a0
            m1[:] = a1
            m2[:] = a2
    else:
        def load(*args):
            if len(args) != len(views):
                raise TypeError(f"{len(views)} arguments expected, got {len(args)}")
            for m, a in zip(views, args):
                m[:] = a
    return load


class BlockMap:
    """Evaluate N samples through a Function mapped over a fixed block of samples in C.

    ``Function.map(n)`` of a compiled Function loops over the samples in CasADi's C++ (about
    200 ns a sample around a kernel of about 140 ns); a map code-generated *with* its kernel
    loops in C. ``BlockMap`` takes such a compiled map of ``block`` samples and runs it over
    the whole blocks of a batch in place (the rows of C-ordered (N, k) arrays are CasADi's
    column-major k x N matrices): runs of ``GROUP`` blocks through one ``map`` of the block
    Function (CasADi's loop over blocks, built at the first batch that needs it), the blocks
    left one by one, the last partial block through a padded scratch copy. Each evaluation
    costs about 10 us of buffer set-up in Python, so a batch of 100,000 samples takes about
    ten instead of about two hundred. Results are those of the per-sample Function, bit for
    bit (the same generated code). Not thread-safe (one buffer per map).

    Parameters
    ----------
    block_fun : casadi.Function
        ``fun.map(name, "serial", block, [], [])`` of a Function with dense column-vector (or
        column-major matrix) inputs and outputs, compiled (see :mod:`shoulder_ctrl.codegen`).
    block : int
        Its number of samples.
    """

    #: blocks per evaluation of the group map (building a map of k blocks costs about k^2
    #: microseconds once: 16 blocks about 5 ms)
    GROUP = 16

    def __init__(self, block_fun, block: int):
        self.fun = block_fun
        self.block = int(block)
        self._buf, self._eval = block_fun.buffer()
        self._group = None                   # (map of GROUP blocks, its buffer, evaluate), built when needed
        self._n_in = [block_fun.nnz_in(i) // self.block for i in range(block_fun.n_in())]
        self._n_out = [block_fun.nnz_out(i) // self.block for i in range(block_fun.n_out())]
        self._scratch_in = [np.zeros((self.block, k)) for k in self._n_in]
        self._scratch_out = [np.zeros((self.block, k)) for k in self._n_out]

    def __call__(self, *args) -> list[np.ndarray]:
        """Outputs (N, m_j) of inputs ``args``, C-ordered float arrays (N, n_i) with a common N >= 1."""
        n, b = len(args[0]), self.block
        outs = [np.empty((n, k)) for k in self._n_out]
        s = 0
        g = self.GROUP * b
        if n >= g:
            if self._group is None:
                group = self.fun.map(self.GROUP)
                self._group = (group, *group.buffer())
            _, buf, evaluate = self._group
            s = self._run(buf, evaluate, args, outs, 0, n - n % g, g)
        full = n - n % b
        s = self._run(self._buf, self._eval, args, outs, s, full, b)
        if full < n:
            buf, tail = self._buf, n - full
            for i, (a, sc) in enumerate(zip(args, self._scratch_in)):
                sc[:tail] = a[full:]
                sc[tail:] = a[n - 1]         # padding: the last sample again (finite, discarded)
                buf.set_arg(i, memoryview(sc))
            for i, sc in enumerate(self._scratch_out):
                buf.set_res(i, memoryview(sc))
            self._eval()
            for o, sc in zip(outs, self._scratch_out):
                o[full:] = sc[:tail]
        return outs

    @staticmethod
    def _run(buf, evaluate, args, outs, start: int, stop: int, step: int) -> int:
        """Evaluate samples ``start:stop`` in runs of ``step`` through ``buf``; returns ``stop``."""
        for s in range(start, stop, step):
            for i, a in enumerate(args):
                buf.set_arg(i, memoryview(a[s:s + step]))
            for i, o in enumerate(outs):
                buf.set_res(i, memoryview(o[s:s + step]))
            evaluate()
        return stop
