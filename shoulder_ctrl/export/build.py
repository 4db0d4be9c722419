"""Compile an export with the system's C compiler and call it through ctypes (tests, benchmarks).

``build_shared_library(result)`` compiles the export's sources into ``lib<prefix>.so`` in its
folder; ``ExportedLibrary(result, path)`` loads it and offers ``init``, ``reset``, ``step``,
``step_state`` and ``reference`` on numpy arrays, one context per object.
"""

from __future__ import annotations

import ctypes
import os
import shutil
from pathlib import Path

import numpy as np

from .. import interrupts
from ..errors import InputError, ShoulderCtrlError

#: flags of the shared library built here (as the Makefile's defaults)
CFLAGS = ["-std=c99", "-O2", "-fPIC", "-fno-math-errno"]


class BuildError(ShoulderCtrlError, RuntimeError):
    """The C compiler rejected an export (the compiler's first error line is in the message)."""

    exit_code = 1


def find_compiler() -> str | None:
    """The system C compiler (``$CC``, else ``cc``), or None when there is none."""
    cc = os.environ.get("CC", "cc")
    return shutil.which(cc) or shutil.which("cc")


def build_shared_library(result, cc: str | None = None) -> Path:
    """Compile ``result``'s sources (an :class:`~.exporter.ExportResult`) into ``lib<prefix>.so``.

    Returns
    -------
    Path
        The shared library, in ``result.out_dir``.

    Raises
    ------
    InputError
        No C compiler found.
    BuildError
        The compiler failed.
    """
    cc = cc or find_compiler()
    if cc is None:
        raise InputError("C compiler: none found ($CC or cc on PATH): cannot build the export")
    out = Path(result.out_dir)
    lib = out / f"lib{result.prefix}.so"
    cmd = [cc, *CFLAGS, "-shared", *[f"-I{d}" for d in result.include_dirs], *result.sources, "-o", lib.name, "-lm"]
    proc = interrupts.run(cmd, cwd=out, text=True)      # killed whole at Ctrl-C
    if proc.returncode != 0:
        first = next((ln for ln in proc.stderr.splitlines() if "error" in ln), proc.stderr.strip()[:300])
        raise BuildError(f"{cc}: building {lib.name} failed (exit {proc.returncode}): {first}")
    return lib


_D3 = ctypes.c_double * 3


class ContextHead(ctypes.Structure):
    """The leading fields of ``<prefix>_ctx`` (the header's order), up to the counters: read-only view."""

    _fields_ = [("psi_est", _D3), ("dpsi_est", _D3), ("theta_prev", _D3), ("dtheta_f", _D3), ("tau_cmd", _D3),
                ("tau_out", _D3), ("psi_ref", ctypes.c_double * 9), ("fk_residual", ctypes.c_double),
                ("psi_good", _D3), ("dpsi_good", _D3), ("primed", ctypes.c_int), ("qp_fresh", ctypes.c_int),
                ("status", ctypes.c_int), ("qp_iterations", ctypes.c_int), ("since_good", ctypes.c_int),
                ("latched", ctypes.c_int), ("good_run", ctypes.c_int), ("ticks", ctypes.c_longlong),
                ("faults", ctypes.c_longlong), ("qp_failures", ctypes.c_longlong), ("rejected", ctypes.c_longlong)]


class ExportedLibrary:
    """One context of a compiled export, called through ctypes.

    Parameters
    ----------
    result : ExportResult
    library : path
        The compiled shared library (:func:`build_shared_library`).
    """

    def __init__(self, result, library):
        self.result = result
        self.prefix = p = result.prefix
        self.lib = lib = ctypes.CDLL(str(Path(library).resolve()))
        lib[f"{p}_ctx_size"].restype = ctypes.c_size_t
        size = lib[f"{p}_ctx_size"]()
        self._ctx = (ctypes.c_double * (size // 8 + 1))()        # 8-byte aligned
        ptr = ctypes.POINTER(ctypes.c_double)
        self._init = lib[f"{p}_init"]
        self._reset = lib[f"{p}_reset"]
        self._step = lib[f"{p}_step"]
        self._step_state = lib[f"{p}_step_state"]
        self._reference = lib[f"{p}_reference"]
        self._reset.argtypes = [ctypes.c_void_p, ptr, ptr, ptr]
        self._step.argtypes = [ctypes.c_void_p, ctypes.c_double, ptr, ptr]
        self._step_state.argtypes = [ctypes.c_void_p, ctypes.c_double, ptr, ptr, ptr]
        self._reference.argtypes = [ctypes.c_void_p, ctypes.c_double, ptr, ptr, ptr]
        self._reference.restype = None
        self._tau = _D3()
        self._in = (_D3(), _D3(), _D3())
        self._init(self._ctx)

    def _vec(self, k: int, v) -> ctypes.Array:
        buf = self._in[k]
        a = np.asarray(v, float).reshape(3)
        buf[0], buf[1], buf[2] = float(a[0]), float(a[1]), float(a[2])
        return buf

    def reset(self, psi_guess=None, theta_prev=None, dtheta_prev=None) -> int:
        """``<prefix>_reset``; None passes NULL (see the header). Returns 0."""
        args = [None if v is None else self._vec(k, v) for k, v in enumerate((psi_guess, theta_prev, dtheta_prev))]
        return int(self._reset(self._ctx, *args))

    def step(self, t: float, theta) -> tuple[int, np.ndarray]:
        """``<prefix>_step`` on encoder angles theta (3,) rad at time t s: (status, tau (3,) N*m)."""
        st = self._step(self._ctx, float(t), self._vec(0, theta), self._tau)
        return int(st), np.array(self._tau[:])

    def step_state(self, t: float, psi, dpsi) -> tuple[int, np.ndarray]:
        """``<prefix>_step_state`` on a known state psi (rad), dpsi (rad/s): (status, tau (3,) N*m)."""
        st = self._step_state(self._ctx, float(t), self._vec(0, psi), self._vec(1, dpsi), self._tau)
        return int(st), np.array(self._tau[:])

    def reference(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """psi_ref (rad), dpsi_ref (rad/s), ddpsi_ref (rad/s^2) at t, each (3,)."""
        out = (_D3(), _D3(), _D3())
        self._reference(self._ctx, float(t), *out)
        return tuple(np.array(o[:]) for o in out)

    def state(self) -> dict:
        """The context's estimator and fault fields (:class:`ContextHead`): arrays (3,) and ints."""
        head = ContextHead.from_buffer(self._ctx)
        return {name: (np.array(getattr(head, name)[:]) if isinstance(getattr(head, name), ctypes.Array)
                       else int(getattr(head, name))) for name, _ in ContextHead._fields_}

    def last_command(self) -> np.ndarray:
        """The last command before saturation (the context's ``tau_cmd``), (3,) N*m."""
        # tau_cmd follows psi_est, dpsi_est, theta_prev, dtheta_f (4 x 3 doubles) in the struct
        return np.array(self._ctx[12:15])
