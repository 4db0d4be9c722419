"""The thread counts of the OpenBLAS builds loaded in this process, limited for a while and put back
(:class:`BlasThreads`, :func:`limited`)."""

from __future__ import annotations

from contextlib import contextmanager


class BlasThreads:
    """The thread counts of the OpenBLAS builds loaded in this process (CasADi's own, which MUMPS uses
    inside IPOPT; NumPy's; SciPy's), limited for a while and put back.

    Why: each build keeps a worker thread per further core and hands it parts of the factorisations;
    on IPOPT's small sparse systems that hand-over costs more than it gains, and with two processes on
    two cores (:func:`shoulder_ctrl.forked.run_forked`) four such threads contend with the two that do
    the work (measured on the paper's problem under a load average of 1.0-1.4, interleaved, medians of
    4: the forked loop 3.73 s wall and 6.8 s CPU with one thread per build, 4.76 s and 8.8 s with the
    default; one process 5.08 s and 7.0 s). The numbers are unchanged (tests/test_selection_fork.py:
    equal to one process's). A build found without these functions is left alone. Limiting the whole
    main job instead (every stage, with figures) gave no measured gain: 9.2 against 9.1 s with figures,
    7.2 against 6.6 s without (bench_run.py against the tree without it, interleaved, medians of 4,
    2026-12-25).
    """

    #: (get, set) function names per OpenBLAS build (symbol prefixes of CasADi's, NumPy's, SciPy's wheels)
    NAMES = (("openblas_get_num_threads", "openblas_set_num_threads"),
             ("scipy_openblas_get_num_threads64_", "scipy_openblas_set_num_threads64_"),
             ("scipy_openblas_get_num_threads", "scipy_openblas_set_num_threads"))

    def __init__(self):
        self._saved: list = []

    def limit(self, n: int) -> None:
        """At most ``n`` threads in every build found (their counts kept for :meth:`restore`)."""
        import ctypes
        try:
            with open("/proc/self/maps") as fh:
                paths = sorted({line.split()[-1] for line in fh if "openblas" in line.lower()
                                and line.split()[-1].startswith("/")})
        except OSError:                              # not Linux: nothing to find
            return
        for path in paths:
            try:
                lib = ctypes.CDLL(path)
            except OSError:
                continue
            for get, put in self.NAMES:
                if hasattr(lib, get) and hasattr(lib, put):
                    getter, setter = getattr(lib, get), getattr(lib, put)
                    getter.restype, setter.restype = ctypes.c_int, None
                    setter.argtypes = (ctypes.c_int,)
                    count = int(getter())
                    if count > n:
                        self._saved.append((setter, count))
                        setter(n)
                    break

    def restore(self) -> None:
        """Put back the counts :meth:`limit` changed."""
        while self._saved:
            setter, count = self._saved.pop()
            setter(count)


@contextmanager
def limited(n: int = 1):
    """Within the block every OpenBLAS build loaded (:class:`BlasThreads`) runs on at most ``n`` threads;
    the counts are put back at its end. A build loaded inside the block keeps its own count."""
    blas = BlasThreads()
    blas.limit(n)
    try:
        yield blas
    finally:
        blas.restore()
