"""Interrupts: SIGINT and SIGTERM stop every command promptly, and cleanly.

The command line calls :func:`install`: both signals then set one process-wide flag (the first
signal's number, :func:`requested`) and raise :class:`Interrupted` (a ``KeyboardInterrupt``) in
the main thread, so ``finally`` blocks and context managers clean up (the staged report folder,
the figure workers, ``.part`` files) on the way out. Native code cannot be unwound that way, so:

* every CasADi NLP solver is made by :func:`nlpsol`: an iteration callback stops IPOPT at its next
  iteration once the flag is set (in any thread), and the call raises :class:`Interrupted` instead
  of returning IPOPT's ``User_Requested_Stop`` as a solver failure (which the planners would
  otherwise answer with a fallback start). While the main thread is inside such a solve the
  signal handler only sets the flag, so CasADi never sees a Python exception in its own interrupt
  check (it would print ``WARNING("KeyboardInterruptException")`` and carry on);
* child processes started through :func:`run` (the C compilers) are killed by the handler, and a
  child killed by a signal raises :class:`Interrupted`, not a compiler failure;
* :func:`check` raises :class:`Interrupted` when the flag is set: called between solves, in
  worker threads (which a signal never reaches) and before work is handed on;
* :func:`deferred` holds the exception back over a few lines that must not be cut in half
  (swapping a report folder into place).

Only the first signal raises; later ones within :data:`RAISE_AGAIN_S` set nothing new, so the
clean-up they would interrupt is not cut short (SIGKILL still ends the process at once).

A long native call. Python runs a handler only when the main thread is back in bytecode, and one
call into native code can last a minute (a MUMPS factorisation in IPOPT's restoration phase: the
iteration callback comes too late). So the command line (``install(watchdog=True)``) also starts a
daemon thread, ``shoulder_ctrl-interrupt-watchdog``, blocked on a socket that is the process's
:func:`signal.set_wakeup_fd`: Python's C-level handler writes the signal's number there at once,
whatever the main thread is doing, and CasADi releases the GIL during its calls. From that byte the
watchdog gives the process :data:`ABORT_AFTER_S` to end through the path above (it takes 0.04-0.8 s)
and to say so (:func:`uninstall`, in ``cli.main``'s ``finally``, before its own last line). If it has
not, the main thread is stuck: the watchdog waits for an open :func:`deferred` block (at most
:data:`DEFERRED_WAIT_S`: a report's swap is two renames), runs the clean-ups registered with
:func:`on_abort` (the staged report folder, the ``.part`` files being written, the figure workers, the
compiler's private folders, the co-design's worker processes), kills the children of :func:`run`,
flushes stdout, writes ``error: interrupted by SIGINT`` (or ``SIGTERM``) to fd 2 with ``os.write``
(no stream lock the stuck thread may hold) and calls ``os._exit(128 + signum)``. Skipping the
interpreter's own exit is safe there: nothing this package writes gets its final name except by a
rename (a staged folder swapped in, a ``.part`` file renamed), the temporary files, folders and
child processes are those clean-ups' (the selection loop's forked child among them,
:mod:`shoulder_ctrl.forked`; all but the spawned process pool of
:func:`~shoulder_ctrl.selection_loop.closed_loop_selection` where ``fork`` does not exist), and the
swap's renames are waited for, so the earlier output stays whole. A library caller that catches :class:`Interrupted` and carries on keeps the default
``watchdog=False``.

For tests, ``SHOULDER_CTRL_TEST_SIGNAL_AT=PATTERN`` (an ``fnmatch`` pattern) makes the process
send itself ``SHOULDER_CTRL_TEST_SIGNAL`` (``INT``, the default, or ``TERM``) once, at the first
:func:`point` whose name matches (to its whole process group when it leads one, as a terminal's
Ctrl-C does): ``ipopt:<solver>`` (inside an IPOPT iteration), ``toppra``, ``ruckig`` (before a
solve), ``compile`` (a C compiler running), ``stage:<name>`` (a stage of the main job starting),
``figures`` (a figure worker just started, still importing), ``sizing`` (a candidate block in a
worker thread), ``dask`` (blocks submitted to a Dask scheduler), ``closed-loop:forked`` (the
selection loop's child just forked), ``tune:<step>``,
``simulate:progress``, ``write:<file name>`` (a file about to be written). It prints
``test: SIGINT at <point>`` on stderr first. With ``SHOULDER_CTRL_TEST_NATIVE_HANG=1`` as well, the
thread that sent the signal then blocks for good in native code, the GIL released and deaf to
signals (a default pthread mutex locked twice through ctypes), as a never-ending MUMPS factorisation
would, at any point (in the main thread the handler then only sets the flag, as inside a solve; in
a worker thread only that thread hangs): only the watchdog can end the process.
"""

from __future__ import annotations

import contextlib
import itertools
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from fnmatch import fnmatchcase
from typing import Callable

#: the signals :func:`install` handles
SIGNALS = (signal.SIGINT, signal.SIGTERM)
#: environment variables of the test hook (:func:`point`)
TEST_AT_ENV, TEST_SIGNAL_ENV = "SHOULDER_CTRL_TEST_SIGNAL_AT", "SHOULDER_CTRL_TEST_SIGNAL"
#: environment variable of the test hook that hangs the signalled thread in native code (:func:`point`)
TEST_HANG_ENV = "SHOULDER_CTRL_TEST_NATIVE_HANG"
#: seconds the watchdog gives the process, from the signal, to end through its own clean-up before
#: it ends it (a stuck native call); the Python path takes 0.04-0.8 s (docs/outputs.md)
ABORT_AFTER_S = 1.5
#: seconds more the watchdog waits, at most, for an open :func:`deferred` block to end: a report's swap
#: (two renames, then the earlier folder removed) or a batch's renames take milliseconds; other blocks
#: hold a thread pool's join, which a thread stuck in native code would hold for good
DEFERRED_WAIT_S = 2.0


class Interrupted(KeyboardInterrupt):
    """The process received SIGINT or SIGTERM (``signum``); the command line exits with 128 + signum."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = int(signum)

    @property
    def exit_code(self) -> int:
        return 128 + self.signum

    def __str__(self) -> str:
        return f"interrupted by {signal.Signals(self.signum).name}"


_signum: int | None = None          # the first signal received (the flag)
_raised = False                     # Interrupted has been raised for it
_native = 0                         # depth of main-thread native solves (the handler only sets the flag)
_deferred = 0                       # depth of deferred() blocks
_children: set[subprocess.Popen] = set()     # started by run() and still running
_armed = False                      # the handler may raise


def requested() -> int | None:
    """The number of the first SIGINT / SIGTERM received since :func:`install`, or None."""
    return _signum


def exit_code(default: int = signal.SIGINT) -> int:
    """128 + the signal received (130 for SIGINT, 143 for SIGTERM); ``default`` when none was."""
    return 128 + (_signum or default)


def _in_main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


#: seconds after which a further signal raises again: the first exception was lost (e.g. raised in a
#: destructor, where Python prints and drops it), since the clean-up it started takes well under this
RAISE_AGAIN_S = 2.0
_raised_at = 0.0


def _handler(signum, frame) -> None:
    global _signum, _raised, _raised_at
    if _signum is None:
        _signum = signum
    _kill_children()
    if _armed and not _native and not _deferred and (
            not _raised or time.monotonic() - _raised_at > RAISE_AGAIN_S):
        _raised, _raised_at = True, time.monotonic()
        raise Interrupted(_signum)


def install(*, armed: bool = True, watchdog: bool = False) -> None:
    """Handle SIGINT and SIGTERM as described in the module docstring (main thread only: elsewhere,
    e.g. an embedding application's worker thread, signals are left alone).

    ``armed=False`` only records a signal (the command line installs the handlers before its
    slower imports, where an exception would be a traceback); a later ``install()`` arms them and
    raises for a signal already received.

    ``watchdog=True`` (the command line) also starts the watchdog thread, which ends the process
    :data:`ABORT_AFTER_S` after a signal if it has not ended by then (see the module docstring);
    :func:`uninstall` stops it. Calling ``install`` again keeps the one watchdog. A library caller
    that catches :class:`Interrupted` and carries on leaves it off.
    """
    global _armed
    if not _in_main_thread():
        return
    for sig in SIGNALS:
        signal.signal(sig, _handler)
    if watchdog:
        _start_watchdog()
    _armed = armed
    if armed:
        check()


def uninstall() -> None:
    """The process is ending normally (the command line's ``main`` returns): stop the watchdog and put
    back the wakeup fd found by :func:`install`, so an in-process caller of ``main`` is left as it
    was (the handlers stay: they only act on a signal). From here the caller prints its own line.
    Blocks for good if the watchdog is already ending the process (it then exits meanwhile)."""
    global _watchdog
    if not _in_main_thread():
        return
    while True:                              # held for good by a watchdog that is ending the process
        try:
            _exit_lock.acquire()
            break
        except KeyboardInterrupt:            # a further signal meanwhile: the watchdog exits anyway
            continue
    try:
        _finished.set()
        wd, _watchdog = _watchdog, None
    finally:
        _exit_lock.release()
    with _deferred_done:
        _deferred_done.notify_all()
    if wd is None:
        return
    thread, reader, writer, previous = wd
    try:
        signal.set_wakeup_fd(previous)
    except (ValueError, OSError):            # an invalid earlier fd (closed meanwhile): none
        signal.set_wakeup_fd(-1)
    try:
        writer.send(b"\0")                  # wakes its recv (a close would not); it sees _finished
    except OSError:                          # full: it has a byte to read already
        pass
    thread.join(1.0)
    writer.close()
    reader.close()


def _start_watchdog() -> None:
    global _watchdog
    previous = None
    if _watchdog is not None:
        if _watchdog[0].is_alive():
            return
        _, old_reader, old_writer, previous = _watchdog      # ended (cannot happen before uninstall)
        old_reader.close()
        old_writer.close()
    _finished.clear()
    reader, writer = socket.socketpair()
    reader.setblocking(True)
    writer.setblocking(False)                # the C handler must never block
    found = signal.set_wakeup_fd(writer.fileno(), warn_on_full_buffer=False)
    previous = found if previous is None else previous
    thread = threading.Thread(target=_watch, args=(reader,), name="shoulder_ctrl-interrupt-watchdog",
                              daemon=True)
    _watchdog = (thread, reader, writer, previous)
    thread.start()


def _watch(reader: socket.socket) -> None:
    """The watchdog thread: the first SIGINT / SIGTERM byte on the wakeup socket, then the grace
    period, then (the process still running) :func:`_abort`."""
    signum = None
    while signum is None:
        try:
            data = reader.recv(64)
        except OSError:                      # closed by uninstall()
            return
        if not data or _finished.is_set():
            return
        signum = next((b for b in data if b in SIGNALS), None)
    if _finished.wait(ABORT_AFTER_S):
        return
    with _deferred_done:                     # two renames of a report swap: let them end (bounded)
        _deferred_done.wait_for(lambda: _deferred == 0 or _finished.is_set(), DEFERRED_WAIT_S)
    _exit_lock.acquire()                     # never released: the process ends below
    if _finished.is_set():                   # main() got there first: it prints its own line
        _exit_lock.release()
        return
    _abort(signum)


def _abort(signum: int) -> None:
    """End the process whose main thread is stuck: the registered clean-ups (:func:`on_abort`), the
    children of :func:`run` killed, one line on stderr, exit 128 + ``signum``."""
    global _signum
    if _signum is None:
        _signum = signum
    for fn in _abort_actions():
        try:
            fn()
        except BaseException:                # noqa: BLE001  (one failing clean-up must not stop the others)
            pass
    _kill_children()
    flush = threading.Thread(target=_flush_std, daemon=True)     # its lock may be the stuck thread's:
    flush.start()                                                # waited for a little, not for good
    flush.join(0.5)
    try:
        os.write(2, f"error: {Interrupted(_signum)}\n".encode())
    except OSError:
        pass
    os._exit(128 + _signum)


def _flush_std() -> None:
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except BaseException:                # noqa: BLE001  (closed, a broken pipe: nothing to keep)
            pass


@contextlib.contextmanager
def on_abort(fn: Callable[[], object]):
    """A context manager: while its block runs, ``fn()`` is among the clean-ups the watchdog runs
    before it ends a stuck process (remove a staging folder or a ``.part`` file, kill a worker
    process). ``fn`` must be quick, must not take locks the main thread may hold, and may run
    while the main thread is still busy with the same files (``ignore_errors`` style). Thread-safe;
    :func:`register` / :func:`unregister` are the same without a block."""
    key = register(fn)
    try:
        yield
    finally:
        unregister(key)


def register(fn: Callable[[], object]) -> int:
    """Add ``fn`` to the abort clean-ups (see :func:`on_abort`); returns the key for :func:`unregister`."""
    key = next(_abort_keys)
    with _abort_registry_lock:
        _abort_registry[key] = fn
    return key


def unregister(key: int) -> None:
    """Remove the abort clean-up ``key`` (none: nothing)."""
    with _abort_registry_lock:
        _abort_registry.pop(key, None)


def _abort_actions() -> list:
    with _abort_registry_lock:
        return list(reversed(_abort_registry.values()))     # the newest first, as unwinding would


_watchdog: tuple | None = None      # (thread, reader, writer, the wakeup fd found)
_finished = threading.Event()       # the process ends normally (uninstall): the watchdog stands down
_exit_lock = threading.Lock()       # the watchdog's abort against main()'s own last line
_deferred_done = threading.Condition()
_abort_registry: dict[int, Callable] = {}
_abort_registry_lock = threading.Lock()
_abort_keys = itertools.count()


def reset() -> None:
    """Forget a received signal (tests calling the command line in-process several times)."""
    global _signum, _raised, _fired
    _signum, _raised, _fired = None, False, False


def check() -> None:
    """Raise :class:`Interrupted` if a signal was received (in any thread)."""
    global _raised, _raised_at
    if _signum is not None:
        if _in_main_thread() and not _raised:
            _raised, _raised_at = True, time.monotonic()
        raise Interrupted(_signum)


@contextlib.contextmanager
def native():
    """Around a call into native code that checks for interrupts itself (CasADi's solvers): in the
    main thread the handler only sets the flag meanwhile; :func:`check` runs on the way out."""
    global _native
    main = _in_main_thread()
    if main:
        _native += 1
    try:
        yield
    finally:
        if main:
            _native -= 1
    check()


@contextlib.contextmanager
def deferred():
    """Hold a signal received within the block back until its end (keep the block short)."""
    global _deferred
    main = _in_main_thread()
    if main:
        _deferred += 1
    try:
        yield
    finally:
        if main:
            with _deferred_done:
                _deferred -= 1
                _deferred_done.notify_all()
    if main and _deferred == 0 and not _raised:
        check()


# ---------------------------------------------------------------------------------- solvers
def nlpsol(name: str, plugin: str, nlp: dict, opts: dict | None = None) -> "Solver":
    """``casadi.nlpsol(name, plugin, nlp, opts)`` that stops at an interrupt (see :class:`Solver`)."""
    return Solver(name, plugin, nlp, opts)


class Solver:
    """A CasADi NLP solver whose call raises :class:`Interrupted` when a signal arrives during it.

    An iteration callback (``iteration_callback``) asks IPOPT to stop at its next iteration once
    the flag is set; the call then raises instead of returning IPOPT's ``User_Requested_Stop``.
    Calls and :meth:`stats` are those of the CasADi Function (``solver(x0=..., lbg=...)``).
    """

    def __init__(self, name: str, plugin: str, nlp: dict, opts: dict | None = None):
        import casadi as ca
        x = nlp["x"]
        nx = x.numel()
        ng = nlp["g"].numel() if "g" in nlp else 0
        self._callback = _IterationCheck(name, nx, ng)      # kept alive as long as the solver
        self.function = ca.nlpsol(name, plugin, nlp, {**(opts or {}), "iteration_callback": self._callback})

    def __call__(self, **kwargs):
        check()
        with native():
            return self.function(**kwargs)

    def stats(self) -> dict:
        return self.function.stats()


def _iteration_check_class():
    import casadi as ca

    class IterationCheck(ca.Callback):
        """IPOPT's iteration callback: 1 (stop) once an interrupt is requested."""

        def __init__(self, name: str, nx: int, ng: int):
            ca.Callback.__init__(self)
            self.solver_name, self.nx, self.ng = name, nx, ng
            self.construct(f"{name}_interrupt_check", {})

        def get_n_in(self):
            return ca.nlpsol_n_out()

        def get_n_out(self):
            return 1

        def get_name_in(self, i):
            return ca.nlpsol_out(i)

        def get_name_out(self, i):
            return "stop"

        def get_sparsity_in(self, i):
            n = {"x": self.nx, "lam_x": self.nx, "g": self.ng, "lam_g": self.ng, "f": 1}.get(ca.nlpsol_out(i))
            return ca.Sparsity.dense(n, 1) if n is not None else ca.Sparsity(0, 0)

        def eval(self, arg):
            point(f"ipopt:{self.solver_name}")
            return [1.0 if _signum is not None else 0.0]

    return IterationCheck


_IterationCheckClass = None


def _IterationCheck(name: str, nx: int, ng: int):
    global _IterationCheckClass
    if _IterationCheckClass is None:
        _IterationCheckClass = _iteration_check_class()
    return _IterationCheckClass(name, nx, ng)


# ---------------------------------------------------------------------------- child processes
def run(cmd, **kwargs) -> subprocess.CompletedProcess:
    """``subprocess.run(cmd, capture_output=True, **kwargs)`` whose child is killed at an interrupt.

    Raises
    ------
    Interrupted
        When a signal was received, or the child was ended by SIGINT, SIGTERM or SIGKILL.
    """
    check()
    data = kwargs.pop("input", None)
    # a process group of its own, killed whole: the compiler driver's own children (cc1, as, ld)
    # must not outlive it
    proc = None
    try:
        with deferred():                 # a signal while the child starts waits until it is listed
            proc = subprocess.Popen(cmd, stdin=subprocess.PIPE if data is not None else subprocess.DEVNULL,
                                    stdout=subprocess.PIPE, stderr=subprocess.PIPE, process_group=0, **kwargs)
            _children.add(proc)
        if _signum is not None:          # the handler ran before the child was listed
            _kill(proc)
        point("compile")
        out, err = proc.communicate(data)
    except BaseException:
        if proc is not None:
            _kill(proc)
            proc.wait()
        raise
    finally:
        if proc is not None:
            _children.discard(proc)
    check()
    if proc.returncode in (-signal.SIGINT, -signal.SIGTERM, -signal.SIGKILL):
        raise Interrupted(_signum or -proc.returncode)
    return subprocess.CompletedProcess(cmd, proc.returncode, out, err)


def _kill_children() -> None:
    for proc in list(_children):         # a copy under the GIL: threads may add and remove meanwhile
        _kill(proc)


def _kill(proc: subprocess.Popen) -> None:
    """SIGKILL to ``proc``'s process group (its pid), unless it was reaped (no stray signal to a reused id)."""
    if proc.returncode is not None:
        return
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except OSError:                      # already gone
        pass


# ------------------------------------------------------------------------------- test hook
_fired = False


def point(name: str) -> None:
    """A named moment where a test may have this process signal itself (see the module docstring)."""
    global _fired
    pattern = os.environ.get(TEST_AT_ENV)
    if not pattern or _fired or not fnmatchcase(name, pattern):
        return
    _fired = True
    sig = {"INT": signal.SIGINT, "TERM": signal.SIGTERM}[os.environ.get(TEST_SIGNAL_ENV, "INT").upper()]
    print(f"test: SIG{sig.name[3:]} at {name}", file=sys.stderr, flush=True)   # the test's time mark
    hang = os.environ.get(TEST_HANG_ENV) == "1"
    with native() if hang else contextlib.nullcontext():    # hung: as if inside a native call already
        if os.getpgrp() == os.getpid():  # leading its own process group, as a shell's job: the whole
            os.killpg(0, sig)            # group, as a terminal's Ctrl-C (children in it get it too)
        else:
            os.kill(os.getpid(), sig)
        if hang:
            _hang_natively()


def _hang_natively() -> None:
    """Block this thread for good in native code, the GIL released, deaf to signals (a MUMPS
    factorisation that never returns): a default pthread mutex locked twice through ctypes (a
    zeroed ``pthread_mutex_t`` is ``PTHREAD_MUTEX_INITIALIZER`` on glibc; ctypes releases the GIL)."""
    import ctypes
    libc = ctypes.CDLL(None)
    mutex = ctypes.create_string_buffer(64)
    libc.pthread_mutex_lock(mutex)
    libc.pthread_mutex_lock(mutex)


def gather(client, futures, progress=None) -> list:
    """``client.gather(futures)`` (Dask) that an interrupt stops: the futures are cancelled on the
    scheduler before the exception goes on, so no block keeps running for a run that ended.
    ``progress(1)`` is called as each future completes, when given."""
    try:
        point("dask")
        if progress is not None:
            from distributed import as_completed
            for _ in as_completed(futures):
                progress(1)
        return client.gather(futures)
    except BaseException:
        client.cancel(futures)
        raise
