"""Jobs on both cores: this process and children forked from it, a static share each
(:func:`run_forked`; the selection's closed loop, :mod:`shoulder_ctrl.selection_loop`).

A forked child inherits the imported modules, the compiled CasADi Functions and the smooth planner's
continuation memory at no cost (a spawned process imports and loads them again: 2-3 s on 2 cores);
threads cannot share CasADi's Functions and IPOPT's work memory. Linux only (``os.fork``).

Test hooks: :func:`~shoulder_ctrl.interrupts.point` ``closed-loop:forked`` (in the parent, once its
child runs), and :data:`TEST_CHILD_EXIT_ENV` (a forked child dies before its first job).
"""

from __future__ import annotations

import os
import signal
import warnings

from .blas import BlasThreads

#: test hook: a forked child ends with ``os._exit(3)`` before its first job when this variable is "1"
TEST_CHILD_EXIT_ENV = "SHOULDER_CTRL_TEST_FORK_CHILD_EXIT"
#: exit codes of a forked child: its jobs done (each sent, the first failing one last); a result it could
#: not pickle; anything else that went wrong in it (the parent evaluates what it did not send)
_CHILD_DONE, _CHILD_UNPICKLABLE, _CHILD_BROKEN = 0, 4, 70


def run_forked(fn, problem, jobs: list, n: int) -> tuple:
    """``fn(problem, job)`` of every job on ``n`` processes: this one and ``n - 1`` children forked from it.

    The assignment is static: process k (0 = this one) evaluates jobs k, k + n, k + 2n, ... in that order
    on every run, so each process's state (the smooth planner's continuation memory, inherited at the
    fork) evolves as in a sequential run of its own share, whatever the machine's load. A child inherits
    the imported modules and the compiled CasADi Functions at no cost, evaluates its jobs and sends each
    result back pickled (a closed-loop candidate with its artifacts: :meth:`Problem.__getstate__
    <shoulder_ctrl.problem.Problem.__getstate__>` and the paths drop their compiled code; the pick's model
    is built again here on first use). An exception raised in a job comes back and is raised here, in
    job order, as the sequential run would raise it. A child that dies (or cannot pickle a result) is
    reaped and its missing jobs are evaluated here (the backend string says so). An interrupt (or any
    other exception here) kills and reaps every child before it goes on; while a child lives, the
    interrupt watchdog's clean-ups kill it too (:func:`~shoulder_ctrl.interrupts.on_abort`). While the
    processes run, every OpenBLAS build runs on one thread (:class:`~shoulder_ctrl.blas.BlasThreads`).

    Parameters
    ----------
    fn : callable
        ``fn(problem, job) -> result``, a module-level function; the results and its exceptions must pickle.
    problem : object
        Passed to every call (inherited by the children, never pickled).
    jobs : list
    n : int
        Processes, >= 2.

    Returns
    -------
    results : list
        ``fn(problem, job)`` per job, in order.
    backend : str
        ``"local (n processes, fork)"``, with a note when a child died and this process did its jobs.
    """
    from . import interrupts
    shares = [list(range(k, len(jobs), n)) for k in range(n)]
    results: dict[int, object] = {}
    errors: dict[int, BaseException] = {}
    children: list[_Child] = []
    blas = BlasThreads()
    try:
        blas.limit(1)                                # inherited by the children
        for k in range(1, n):
            _Child.fork(fn, problem, jobs, shares[k], children)
        interrupts.point("closed-loop:forked")
        for i in shares[0]:
            try:
                results[i] = fn(problem, jobs[i])
            except Exception as exc:                 # noqa: BLE001  (raised below, in job order)
                errors[i] = exc
                break
        for child in children:
            got, failed = child.collect()
            results.update(got)
            errors.update(failed)
    finally:
        with interrupts.deferred():                  # a further signal must not cut the reaping short
            for child in children:
                child.close()
            blas.restore()
    notes = [child.death() for child in children if child.death()]
    missing = 0
    out = []
    for i in range(len(jobs)):                       # in job order, as the sequential run
        if i in errors:
            raise errors[i]
        if i not in results:                         # a dead child's job
            missing += 1
            results[i] = fn(problem, jobs[i])
        out.append(results[i])
    backend = f"local ({n} processes, fork)"
    if notes:
        backend = (f"local ({n} processes, fork; {'; '.join(notes)}: its {missing} missing job"
                   f"{'s' if missing != 1 else ''} evaluated in this process)")
    return out, backend


class _Child:
    """A forked child evaluating its share of the jobs, seen from the parent (see :func:`run_forked`)."""

    def __init__(self, pid: int, fd: int, share: list):
        import threading

        from . import interrupts
        self.pid, self.fd, self.share = pid, fd, share
        self.status: int | None = None              # waitpid's status once reaped
        self._data = bytearray()
        self._reader = threading.Thread(target=self._drain, name=f"shoulder_ctrl-closed-loop-child-{pid}",
                                        daemon=True)
        self._broken = ""
        self._reader.start()
        self._key = interrupts.register(self._kill)  # last: a failure above leaves no clean-up behind

    @classmethod
    def fork(cls, fn, problem, jobs: list, share: list, siblings: list) -> None:
        """Fork a child for ``share`` and append it to ``siblings`` (before any signal can be handled
        here: SIGINT and SIGTERM are blocked in this thread around the fork)."""
        r, w = os.pipe()
        mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM})
        pid = None
        try:
            parent = os.getpid()
            with warnings.catch_warnings():
                # Python >= 3.12 warns at a fork of a process with threads. Ours are the interrupt
                # watchdog (waiting on its socket), the figure pool's feeders and earlier children's
                # readers (waiting on pipes): the child takes no lock they hold (it draws nothing and
                # touches neither the pool nor the watchdog), and logging re-creates its locks at a fork
                warnings.filterwarnings("ignore", message=r".*multi-threaded.*fork\(\)", category=DeprecationWarning)
                pid = os.fork()
            if pid == 0:                             # the child: never returns
                code = _CHILD_BROKEN
                try:
                    os.close(r)
                    for s in siblings:
                        os.close(s.fd)
                    code = _child_main(fn, problem, jobs, share, w, parent, mask)
                except BaseException:                # noqa: BLE001  (nothing printed: the parent evaluates)
                    pass
                finally:
                    os._exit(code)
            os.close(w)
            siblings.append(cls(pid, r, share))
        except BaseException:
            if pid:                                  # forked, not listed: killed and reaped here
                os.kill(pid, signal.SIGKILL)
                os.waitpid(pid, 0)
            for fd in (r, w):
                try:
                    os.close(fd)
                except OSError:
                    pass
            raise
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, mask)

    def _drain(self) -> None:
        """Reader thread: the child's stream into memory (a child is never held up by a full pipe)."""
        while True:
            try:
                chunk = os.read(self.fd, 1 << 20)
            except OSError:
                return
            if not chunk:
                return
            self._data += chunk

    def _kill(self) -> None:
        if self.status is None:
            try:
                os.kill(self.pid, signal.SIGKILL)
            except OSError:
                pass

    def collect(self) -> tuple:
        """Wait for the child's end; ``(results, errors)`` by job index, as far as it sent them whole."""
        import pickle
        self._reader.join()
        self._reap()
        got, failed = {}, {}
        data, pos = memoryview(bytes(self._data)), 0
        while pos + 8 <= len(data):
            size = int.from_bytes(data[pos:pos + 8], "little")
            if pos + 8 + size > len(data):
                break
            try:
                kind, i, value = pickle.loads(data[pos + 8:pos + 8 + size])
            except Exception as exc:                 # noqa: BLE001  (the rest is evaluated in the parent)
                self._broken = f"a result of the child could not be unpickled ({type(exc).__name__}: {exc})"
                break
            pos += 8 + size
            (got if kind == "ok" else failed)[i] = value
        return got, failed

    def _reap(self) -> None:
        while self.status is None:
            try:
                _, self.status = os.waitpid(self.pid, 0)
            except ChildProcessError:                # reaped elsewhere: unknown
                self.status = -1

    def close(self) -> None:
        """Kill (unless it ended), reap, stop reading; no longer an abort clean-up."""
        from . import interrupts
        self._kill()
        self._reap()
        self._reader.join()
        try:
            os.close(self.fd)
        except OSError:
            pass
        interrupts.unregister(self._key)

    def death(self) -> str:
        """'' when the child ended normally, else how it ended."""
        st = self.status
        if self._broken:
            return self._broken
        if st is None or (os.WIFEXITED(st) and os.WEXITSTATUS(st) == _CHILD_DONE):
            return ""
        if st == -1:
            return "the child was reaped elsewhere"
        if os.WIFSIGNALED(st):
            return f"the child was ended by {signal.Signals(os.WTERMSIG(st)).name}"
        code = os.WEXITSTATUS(st)
        return ("the child could not pickle a result" if code == _CHILD_UNPICKLABLE
                else f"the child ended with exit code {code}")


def _child_main(fn, problem, jobs: list, share: list, fd: int, parent: int, mask) -> int:
    """The forked child's work: its jobs with their artifacts, each result sent as soon as it is done
    (8 bytes of length, then the pickle of ``(kind, job index, result or exception)``); stops after a
    job that raises (as the sequential run would). Returns the exit code; never prints."""
    import pickle

    from . import interrupts
    signal.set_wakeup_fd(-1)                         # the parent's watchdog socket is the parent's
    signal.signal(signal.SIGINT, signal.SIG_IGN)     # Ctrl-C reaches the process group: the parent decides
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    os.environ.pop(interrupts.TEST_AT_ENV, None)     # the test hook signals the parent only
    _die_with(parent)
    signal.pthread_sigmask(signal.SIG_SETMASK, mask)
    # nothing a job computes draws (tests/test_architecture.py): the parent's figure pool is never touched
    for i in share:
        if os.environ.get(TEST_CHILD_EXIT_ENV) == "1":
            os._exit(3)
        try:
            msg = ("ok", i, fn(problem, jobs[i]))
        except Exception as exc:                 # noqa: BLE001  (raised by the parent, in job order)
            msg = ("error", i, _portable(exc))
        try:
            data = pickle.dumps(msg, protocol=pickle.HIGHEST_PROTOCOL)
        except Exception:                        # noqa: BLE001  (the parent evaluates it itself)
            return _CHILD_UNPICKLABLE
        view = memoryview(len(data).to_bytes(8, "little") + data)
        while view:
            view = view[os.write(fd, view):]
        if msg[0] == "error":
            break
    os.close(fd)
    return _CHILD_DONE


def _die_with(parent: int) -> None:
    """SIGKILL this (forked) process when its parent ends (Linux ``PR_SET_PDEATHSIG``; elsewhere nothing)."""
    try:
        import ctypes
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, int(signal.SIGKILL), 0, 0, 0)   # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass
    if os.getppid() != parent:                       # the parent ended before the call
        os._exit(_CHILD_BROKEN)


def _portable(exc: BaseException) -> BaseException:
    """``exc`` if it survives a pickle round trip with its type and message, else a RuntimeError naming both."""
    import pickle
    try:
        back = pickle.loads(pickle.dumps(exc, protocol=pickle.HIGHEST_PROTOCOL))
        if type(back) is type(exc) and str(back) == str(exc):
            return exc
    except Exception:                                # noqa: BLE001
        pass
    return RuntimeError(f"{type(exc).__name__}: {exc}")
