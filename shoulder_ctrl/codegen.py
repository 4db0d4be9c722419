"""Compile CasADi Functions to shared libraries, cached on disk and verified before loading.

``compiled(fun)`` generates C code for ``fun``, compiles it with the system's C compiler and
loads it back with ``casadi.external``. The library is cached under
``$SHOULDER_CTRL_CACHE`` (default ``~/.cache/shoulder_ctrl``; a leading ``~`` is expanded, a
relative path is refused with an :class:`~shoulder_ctrl.errors.InputError` naming the variable,
since it would put a cache in every working directory) keyed by a hash of the generated
code, the compiler flags and the CasADi version, so the one-time compile cost (seconds for
the dynamics) is paid once per machine.

Each entry is two files: ``NAME_KEY.so`` and the record ``NAME_KEY.json`` holding the library's
size in bytes and SHA-256, written after the library. Both are published atomically (written to
a uniquely named ``.part`` file in the cache folder, then ``os.replace``), so neither a
concurrent process nor an interrupted run ever leaves a half-written library under the final
name. Before loading, the library must be a regular file whose size and hash match its record;
anything else (truncated, empty, garbage, a folder, unreadable, missing record) is rebuilt. A
library is never handed to ``dlopen`` unverified: a truncated library mapped into the process
kills it with SIGBUS.

A third file, the index ``NAME_SKEY.key`` (SKEY a hash of the Function's serialization, the
flags and the CasADi version), holds KEY once the library is verified, so a later process finds
the entry without generating the code (several times the cost of serializing it); a missing,
unreadable or garbled index only means the code is generated and hashed as without it.

When the cache cannot be used at all (no C compiler, the cache path is a file or read-only, the
compiler fails, ...) the Function itself (CasADi's SX virtual machine, slower but exact) is
returned and one :class:`CacheWarning` is issued per process. With ``SHOULDER_CTRL_JIT=0`` the
virtual machine is used silently. No step depends on the working directory: code is generated,
and the compiler runs, in a private temporary folder named by its absolute path.

Concurrency (several processes, e.g. pytest-xdist workers or two runs, one cache folder). A
process crashes (SIGBUS, SIGSEGV) when a shared library it has mapped changes under it: the
kernel maps the file's pages, so bytes written into the mapped file, or a truncation, reach the
running code. The rules that exclude it:

* a file in the cache is never written in place: the compiler writes into the private folder,
  and every file is published by ``os.replace`` of a complete ``.part`` file, so a process that
  mapped the old library keeps the old inode (unlinked, alive while mapped) and a process that
  opens the name afterwards gets the complete new one; an in-place writer (``cp`` onto a cached
  library, a tool writing its output there) is what crashes running processes;
* a name always holds the same code: ``dlopen`` of a path a process has loaded before returns
  the library already mapped (it compares names, then inodes, never contents), so a name reused
  for other code would run the old code with the new one's expectations. Names carry the hash of
  the code, flags and CasADi version, and the compiler's output for one code is the same bytes,
  so an entry replaced by a concurrent writer is replaced by itself;
* one process builds an entry at a time: the builder holds ``NAME_KEY.lock`` (``flock``); a
  concurrent process wanting the same entry waits, then finds it verified and loads it instead
  of compiling it again (without the lock both compile and publish the same bytes: correct, but
  the work is done twice). The lock file is removed after the build, safely (a waiter that got a
  removed file's lock takes the new file's). Where no lock can be taken (read-only folder, a
  file system without ``flock``) the entry is built unlocked;
* clean-up never touches another process's work in progress: :func:`_remove_stale_parts` deletes
  ``.part`` files only after :data:`STALE_PART_SECONDS` (a publish takes milliseconds), and
  :func:`_clear_folder` only moves aside a *folder* standing where a library must go. A process
  that the interrupt watchdog ends while stuck in native code removes its own ``.part`` files and
  private compile folder first (:func:`shoulder_ctrl.interrupts.on_abort`); a process killed
  outright leaves them to this clean-up.
"""

from __future__ import annotations

import contextlib
import fcntl
import functools
import hashlib
import json
import os
import shutil
import stat
import tempfile
import time
import warnings
from pathlib import Path

import casadi as ca

from .errors import InputError, printable

from . import interrupts

#: compiler flags of every library. -O1, not -O2: the generated functions are long straight-line
#: code, which gcc compiles about a third faster at -O1 and which runs as fast (measured on the
#: inverse dynamics, the simulation chunks and the QP loop); without -ffast-math or an FMA target
#: both levels give the same results bit for bit
CFLAGS = ["-O1", "-shared", "-fPIC", "-fno-math-errno"]

#: one-time costs measured in this process: {function name: seconds spent compiling}
compile_seconds: dict[str, float] = {}

#: a ``.part`` file older than this (s) in the cache folder is a leftover of a killed run
STALE_PART_SECONDS = 3600.0

_warned = False  # one CacheWarning per process


class CacheWarning(RuntimeWarning):
    """The compiled-code cache could not be used; CasADi's virtual machine runs instead."""


class _CacheUnusable(Exception):
    """Internal: why this entry cannot be compiled or loaded (turned into one warning)."""


def cache_dir() -> Path:
    """Folder of the compiled libraries (``$SHOULDER_CTRL_CACHE`` or ``~/.cache/shoulder_ctrl``).

    Returns
    -------
    pathlib.Path
        The folder as configured, absolute (a leading ``~`` expanded); it may not exist yet.

    Raises
    ------
    InputError
        ``$SHOULDER_CTRL_CACHE`` is a relative path (it would create a cache in every working
        directory).
    """
    root = os.environ.get("SHOULDER_CTRL_CACHE")
    if not root:
        return Path.home() / ".cache" / "shoulder_ctrl"
    folder = Path(os.path.expanduser(root))
    if not folder.is_absolute():
        raise InputError(f"SHOULDER_CTRL_CACHE = {printable(repr(root), 200)}: must be an absolute folder path "
                         f"(a leading ~ is expanded); unset it for ~/.cache/shoulder_ctrl")
    return folder


def compiler() -> str | None:
    """The C compiler to use, or None when none is available or JIT is disabled.

    Returns
    -------
    str or None
        Absolute path of ``$CC`` (default ``gcc``) or ``cc``; None when ``SHOULDER_CTRL_JIT``
        is ``0``, ``false`` or ``no``, or when neither compiler is on ``PATH``.
    """
    if _jit_disabled():
        return None
    cc = os.environ.get("CC", "gcc")
    return shutil.which(cc) or shutil.which("cc")


def _jit_disabled() -> bool:
    return os.environ.get("SHOULDER_CTRL_JIT", "1") in ("0", "false", "no")


def compiled(fun: ca.Function) -> ca.Function:
    """Return a compiled equivalent of ``fun`` (or ``fun`` itself when the cache cannot be used).

    Parameters
    ----------
    fun : casadi.Function
        Any Function CasADi can generate C code for.

    Returns
    -------
    casadi.Function
        ``casadi.external`` of the verified cached library (rebuilt first when missing or
        corrupt), with the same inputs, outputs and shapes as ``fun``; or ``fun`` itself when
        ``SHOULDER_CTRL_JIT=0`` (silently) or when the cache cannot be used (one
        :class:`CacheWarning` per process).
    """
    return compiled_many([fun])[0]


def compiled_many(funs) -> list:
    """:func:`compiled` of several Functions, the missing libraries compiled concurrently.

    Parameters
    ----------
    funs : sequence of casadi.Function
        Distinct names are not required; equal code is compiled and loaded once.

    Returns
    -------
    list of casadi.Function
        One per input, in order, each as :func:`compiled` returns it (the Function itself where
        the cache cannot be used).

    Notes
    -----
    The C compiler runs in up to ``os.cpu_count()`` processes at once (one library per
    Function, so each entry is keyed and verified alone). A library already loaded in this
    process (same name and key) is returned without hashing or loading it again.
    """
    funs = list(funs)
    if _jit_disabled():
        return funs
    out: list = [None] * len(funs)
    cc = compiler()
    entries = {}
    for i, fun in enumerate(funs):
        try:
            if cc is None:
                raise _CacheUnusable(f"no C compiler found (CC={os.environ.get('CC', 'gcc')!r}, nor 'cc')")
            entries[i] = _entry(fun)
        except InputError:
            raise                   # SHOULDER_CTRL_CACHE misconfigured: refused, not worked around
        except _CacheUnusable as exc:
            out[i] = _fall_back(fun, str(exc))
        except (OSError, RuntimeError, ValueError) as exc:  # file system, home folder, code generation
            out[i] = _fall_back(fun, f"{type(exc).__name__}: {_first_line(str(exc))}")
    todo = {}
    for i, (name, lib, record) in entries.items():
        hit = _loaded.get(str(lib))
        if hit is not None:
            out[i] = hit
        else:
            todo.setdefault(str(lib), []).append(i)
    jobs = [(idx, funs[idx[0]], Path(lib)) for lib, idx in todo.items()]
    if len(jobs) > 1:
        from concurrent.futures import ThreadPoolExecutor
        pool = ThreadPoolExecutor(max_workers=min(len(jobs), os.cpu_count() or 1))
        try:
            with interrupts.deferred():      # a thread being started is not yet the pool's to join
                futures = [pool.submit(_load, fun, lib, cc) for _, fun, lib in jobs]
            loaded = [f.result() for f in futures]
        finally:      # an interrupt: the queued jobs are dropped, the running compilers were killed
            with interrupts.deferred():     # a signal now must not cut the join short (threads left)
                pool.shutdown(wait=True, cancel_futures=True)
    else:
        loaded = [_load(fun, lib, cc) for _, fun, lib in jobs]
    for (idx, _, _), f in zip(jobs, loaded):
        for i in idx:
            out[i] = f
    return out


#: libraries loaded in this process: {absolute library path: casadi.external Function}
_loaded: dict[str, ca.Function] = {}


def _load(fun: ca.Function, lib: Path, cc: str) -> ca.Function:
    """The external Function of ``fun``'s verified library ``lib`` (built first when needed)."""
    interrupts.check()       # a queued job after an interrupt: nothing more to build
    try:
        if not _verified(lib, lib.with_suffix(".json")):
            with _build_lock(lib):          # another process building it: wait, then find it verified
                _cached_library(fun, cc, lib)
        try:
            ext = ca.external(fun.name(), str(lib))
        except RuntimeError as exc:
            raise _CacheUnusable(f"cannot load {lib}: {_first_line(str(exc), 'Cannot load')}") from None
    except _CacheUnusable as exc:
        return _fall_back(fun, str(exc))
    except (OSError, RuntimeError, ValueError) as exc:  # file system, home folder, code generation
        return _fall_back(fun, f"{type(exc).__name__}: {_first_line(str(exc))}")
    _loaded[str(lib)] = ext
    index = _unindexed.pop(str(lib), None)
    if index is not None:          # the library is verified: later processes may skip code generation
        try:
            _publish(index, lib.name[len(fun.name()) + 1:-3].encode("ascii"))
        except OSError:
            pass
    return ext


def _fall_back(fun: ca.Function, reason: str) -> ca.Function:
    """Warn once per process that the virtual machine runs instead, and return ``fun``."""
    global _warned
    if not _warned:
        _warned = True
        warnings.warn(f"cannot use the compiled-code cache ({reason}): {fun.name()!r}, and any later "
                      f"Function that fails likewise in this process, runs in CasADi's virtual machine "
                      f"(exact, slower); point SHOULDER_CTRL_CACHE at a writable folder, or set "
                      f"SHOULDER_CTRL_JIT=0 to silence this warning", CacheWarning, stacklevel=3)
    return fun


def _entry(fun: ca.Function) -> tuple[str, Path, Path]:
    """(name, library path, record path) of ``fun``'s cache entry, keyed by its generated code."""
    name = fun.name()
    target_dir = Path(os.path.normpath(cache_dir()))   # absolute: the working directory is never used
    index = _index_path(fun, target_dir)
    key = _read_index(index)
    if key is None:
        cgen = ca.CodeGenerator(f"{name}.c", {"with_header": False})
        cgen.add(fun)
        code = cgen.dump().encode()      # the code in memory: no file until it must be compiled
        key = hashlib.sha256(code + " ".join(CFLAGS).encode() + ca.__version__.encode()).hexdigest()[:20]
        if index is not None:
            _unindexed[str(target_dir / f"{name}_{key}.so")] = index
    return name, target_dir / f"{name}_{key}.so", target_dir / f"{name}_{key}.json"


#: libraries whose index file is still to be written once they are verified: {library path: index path}
_unindexed: dict[str, Path] = {}


def _index_path(fun: ca.Function, target_dir: Path) -> Path | None:
    """``NAME_SKEY.key``: the index file naming the code key of ``fun``, SKEY a hash of its serialization.

    Generating the code only to hash it costs several times more than serializing the Function
    (8 ms against 2 ms for the inverse dynamics); the index keeps the key of the generated code
    (which names the library, as before) under a hash of the serialization, the compiler flags
    and the CasADi version. None when the Function cannot be serialized.
    """
    try:
        text = fun.serialize()
    except Exception:            # noqa: BLE001  (any Function CasADi cannot serialize: no index, as before)
        return None
    skey = hashlib.sha256(text.encode() + " ".join(CFLAGS).encode() + ca.__version__.encode()).hexdigest()[:20]
    return target_dir / f"{fun.name()}_{skey}.key"


def _read_index(index: Path | None) -> str | None:
    """The code key an index file holds (20 hex digits), or None (no index, unreadable, garbage)."""
    if index is None:
        return None
    try:
        key = index.read_text(encoding="ascii").strip()
    except (OSError, UnicodeDecodeError):
        return None
    return key if len(key) == 20 and all(c in "0123456789abcdef" for c in key) else None


def _cached_library(fun: ca.Function, cc: str, lib: Path | None = None) -> Path:
    """Absolute path of a verified library for ``fun``, compiled and published if needed
    (``lib``: its path from :func:`_entry`, when already known)."""
    if lib is None:
        name, lib, record = _entry(fun)
    else:
        name, record = fun.name(), lib.with_suffix(".json")
    target_dir = lib.parent
    if _verified(lib, record):
        return lib
    with tempfile.TemporaryDirectory(prefix="shoulder_ctrl_cc_") as tmp_name, \
            interrupts.on_abort(functools.partial(shutil.rmtree, tmp_name, ignore_errors=True)):
        tmp = Path(tmp_name).absolute()
        cgen = ca.CodeGenerator(f"{name}.c", {"with_header": False})
        cgen.add(fun)
        src = Path(cgen.generate(f"{tmp}{os.sep}"))
        try:
            target_dir.mkdir(parents=True, exist_ok=True)
        except (FileExistsError, NotADirectoryError):
            raise _CacheUnusable(f"cache path {target_dir} is not a folder") from None
        except OSError as exc:
            raise _CacheUnusable(f"cannot create cache folder {target_dir}: {exc.strerror or exc}") from None
        if not os.access(target_dir, os.W_OK | os.X_OK):
            raise _CacheUnusable(f"cache folder {target_dir} is not writable")
        t0 = time.perf_counter()
        out = tmp / "lib.so"
        try:
            # the compiler's own temporary files (cc*.s, cc*.o) in the private folder too: a compiler
            # killed at an interrupt cannot remove them, the folder's removal does
            proc = interrupts.run([cc, *CFLAGS, src.name, "-o", out.name, "-lm"], cwd=tmp, text=True,
                                  env=dict(os.environ, TMPDIR=str(tmp)))
        except OSError as exc:
            raise _CacheUnusable(f"cannot run the C compiler {cc}: {exc.strerror or exc}") from None
        if proc.returncode != 0:
            raise _CacheUnusable(f"{cc} failed on {name} (exit {proc.returncode}): "
                                 f"{_first_line(proc.stderr) or 'no message'}")
        data = out.read_bytes()
        _remove_stale_parts(target_dir)
        _publish(lib, data)  # library first, then its record: a record never vouches for a missing file
        _publish(record, json.dumps({"size": len(data), "sha256": hashlib.sha256(data).hexdigest(),
                                     "casadi": ca.__version__}).encode())
        compile_seconds[name] = time.perf_counter() - t0
    return lib


@contextlib.contextmanager
def _build_lock(lib: Path):
    """Hold ``NAME_KEY.lock`` (``flock``, exclusive) over building ``lib``; removed afterwards.

    A concurrent holder makes this wait until its build is published. A lock file removed by its
    holder while this process waited is stale (its lock excludes no one): the new file is taken.
    Where no lock can be had (cannot create the folder or the file, no ``flock``) nothing is held.
    """
    path = lib.with_suffix(".lock")
    fd = None
    try:
        lib.parent.mkdir(parents=True, exist_ok=True)
        while fd is None:
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
            fcntl.flock(fd, fcntl.LOCK_EX)
            try:
                current = os.stat(path).st_ino == os.fstat(fd).st_ino
            except FileNotFoundError:
                current = False
            if not current:                  # removed by the holder we waited for: lock the new one
                os.close(fd)
                fd = None
    except BaseException as exc:             # no lock to be had (or interrupted while waiting)
        if fd is not None:
            os.close(fd)
        fd = None
        if not isinstance(exc, OSError):
            raise
    try:
        yield
    finally:
        if fd is not None:
            try:
                os.unlink(path)              # still holding it: a waiter sees it removed and retries
            except OSError:
                pass
            os.close(fd)


def _verified(lib: Path, record: Path) -> bool:
    """True when ``lib`` is a regular file whose size and SHA-256 match ``record``."""
    try:
        expected = json.loads(record.read_text(encoding="utf-8"))
        size, digest = int(expected["size"]), str(expected["sha256"])
        st = os.stat(lib)
        if not stat.S_ISREG(st.st_mode) or st.st_size != size or size == 0:
            return False
        return hashlib.sha256(lib.read_bytes()).hexdigest() == digest
    except (OSError, ValueError, KeyError, TypeError):  # missing, unreadable, folder, garbage
        return False


def _publish(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically: a uniquely named ``.part`` file, then ``os.replace``."""
    _clear_folder(path)
    fd, part = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".part")
    key = interrupts.register(functools.partial(_unlink_quietly, part))   # removed if the watchdog ends us
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        os.chmod(part, 0o644)
        os.replace(part, path)
    except BaseException:
        _unlink_quietly(part)
        raise
    finally:
        interrupts.unregister(key)


def _unlink_quietly(path) -> None:
    try:
        os.unlink(path)
    except OSError:
        pass


def _clear_folder(path: Path) -> None:
    """Remove a folder standing where a file must go (``os.replace`` cannot overwrite it)."""
    if path.is_dir() and not path.is_symlink():
        aside = Path(tempfile.mkdtemp(dir=path.parent, prefix=f".{path.name}.", suffix=".stale"))
        try:
            os.replace(path, aside / "old")  # atomic; a concurrent process may have done it already
        except FileNotFoundError:
            pass
        shutil.rmtree(aside, ignore_errors=True)


def _remove_stale_parts(folder: Path) -> None:
    """Delete ``.part`` files left by killed runs (older than :data:`STALE_PART_SECONDS`)."""
    now = time.time()
    for part in folder.glob(".*.part"):
        try:
            if now - part.lstat().st_mtime > STALE_PART_SECONDS:
                part.unlink()
        except OSError:
            pass


def _first_line(text: str, prefer: str = "", limit: int = 200) -> str:
    """The first non-blank line of ``text`` (the first containing ``prefer`` if any), cut to ``limit``."""
    lines = [s.strip() for s in text.splitlines() if s.strip()]
    line = next((s for s in lines if prefer and prefer in s), lines[0] if lines else "")
    return line if len(line) <= limit else line[:limit] + "..."
