"""Figure worker processes: draw figures from pure data in a separate interpreter.

:class:`FigurePool` starts worker processes (``python -c`` running :func:`_serve`: a fresh
interpreter: nothing of the caller is inherited, no thread of its BLAS or CasADi, and, unlike
``multiprocessing``'s ``spawn``, the caller's ``__main__`` script is never re-run) and hands them
drawings one at a time over their stdin / stdout pipes (pickles). Drawings not yet handed to a
worker stay in the caller's queue, so :meth:`FigurePool.take_queued` can draw them in the caller
instead (the caller's core joins in once its computation is done).

Run as a module, this file is the worker: it imports matplotlib (Agg) and the stage renderers,
then loops ``(draw, data, path) -> None | error text`` until its stdin closes.
"""

from __future__ import annotations

import os
import pickle
import subprocess
import sys
import threading
from collections import deque
from concurrent.futures import Future
from pathlib import Path
from typing import Callable

from .. import interrupts


class WorkerDied(RuntimeError):
    """A figure worker process exited before it answered (its figure is drawn in the caller)."""


class DrawingError(RuntimeError):
    """A figure's drawing raised: ``drawing NAME.png failed in WHERE: Type: message``.

    Raised in this form whichever process drew the figure: which one does depends on timing (a
    worker still importing matplotlib leaves the queued drawings to the caller). ``error`` is the
    worker's answer (``Type: message``) or the caller's exception.
    """

    def __init__(self, path, error, where: str = "the figure worker"):
        text = error if isinstance(error, str) else f"{type(error).__name__}: {error}"
        super().__init__(f"drawing {Path(path).name} failed in {where}: {text}")


class FigurePool:
    """``n`` figure worker processes fed from one queue in the caller.

    Parameters
    ----------
    n : int
        Worker processes (>= 1), started at once (their imports overlap the caller's work).
    """

    def __init__(self, n: int):
        self._queue: deque = deque()
        self._lock = threading.Condition()
        self._closed = False
        self._procs: list[subprocess.Popen] = []
        self._threads: list[threading.Thread] = []
        # a process ended while stuck in native code (interrupts.on_abort): no worker outlives it
        self._abort_key = interrupts.register(self._kill_workers)
        try:
            with interrupts.deferred():  # a signal while a worker starts waits until it is in the list
                for k in range(n):
                    self._procs.append(self._start())
                    self._threads.append(threading.Thread(target=self._feed, args=(self._procs[-1],), daemon=True,
                                                          name=f"shoulder_ctrl-figures-{k}"))
                    self._threads[-1].start()
            interrupts.point("figures")
        except BaseException:            # interrupted while starting: no worker outlives the caller
            for p in self._procs:
                p.kill()
                p.wait()
            interrupts.unregister(self._abort_key)
            raise

    def _kill_workers(self) -> None:
        for p in list(self._procs):
            if p.returncode is None:     # not reaped: its pid is still its own
                try:
                    p.kill()
                except OSError:
                    pass

    @staticmethod
    def _start() -> subprocess.Popen:
        env = dict(os.environ, MPLBACKEND="Agg")
        root = str(Path(__file__).resolve().parents[2])      # the folder holding this shoulder_ctrl/
        boot = f"import sys; sys.path.insert(0, {root!r}); from shoulder_ctrl.report.worker import _serve; _serve()"
        # a process group of its own: a terminal's Ctrl-C reaches the caller only (even while the
        # worker is still starting), which stops and reaps the worker (close(cancel=True))
        return subprocess.Popen([sys.executable, "-c", boot], stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=env,
                                process_group=0)

    def submit(self, draw: Callable, data, path: Path) -> Future:
        """Queue ``draw(data)`` into the PNG ``path``; the Future's result is ``path``."""
        fut: Future = Future()
        with self._lock:
            if self._closed:
                raise RuntimeError("the figure pool is closed")
            self._queue.append((fut, draw, data, Path(path)))
            self._lock.notify()
        return fut

    def take_queued(self):
        """The newest drawing no worker has started, removed from the queue: ``(future, draw, data,
        path)`` (the caller draws it and sets the future), or None."""
        with self._lock:
            while self._queue:
                item = self._queue.pop()
                if item[0].set_running_or_notify_cancel():
                    return item
            return None

    def _feed(self, proc: subprocess.Popen) -> None:
        while True:
            with self._lock:
                while not self._queue and not self._closed:
                    self._lock.wait()
                if not self._queue:
                    return
                fut, draw, data, path = self._queue.popleft()
                if not fut.set_running_or_notify_cancel():
                    continue
            try:
                pickle.dump((draw, data, str(path)), proc.stdin, protocol=pickle.HIGHEST_PROTOCOL)
                proc.stdin.flush()
                error = pickle.load(proc.stdout)
            except Exception as exc:     # noqa: BLE001  (a dead or killed worker: its figure and later ones)
                fut.set_exception(WorkerDied(f"figure worker {proc.pid} exited ({type(exc).__name__}); "
                                             f"{path.name} is drawn in the caller"))
                self._fail_rest()
                return
            if error is None:
                fut.set_result(path)
            else:
                fut.set_exception(DrawingError(path, error))

    def _fail_rest(self) -> None:
        """With no worker left, hand every queued drawing back as failed (the caller redraws them)."""
        with self._lock:
            if any(t.is_alive() and t is not threading.current_thread() for t in self._threads):
                return
            while self._queue:
                fut = self._queue.popleft()[0]
                if fut.set_running_or_notify_cancel():
                    fut.set_exception(WorkerDied("no figure worker is left"))

    def close(self, cancel: bool = False) -> None:
        """Stop the workers: after their queue is drawn, or (``cancel``) at once, dropping the queue
        and killing any drawing in progress (so no file appears afterwards)."""
        with self._lock:
            self._closed = True
            if cancel:
                while self._queue:
                    self._queue.popleft()[0].cancel()
            self._lock.notify_all()
        if cancel:
            for p in self._procs:
                p.kill()
        for t in self._threads:
            t.join(None if not cancel else 5)
        for p in self._procs:
            try:
                p.stdin.close()
            except OSError:
                pass
            try:
                p.wait(5)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
            p.stdout.close()
        interrupts.unregister(self._abort_key)


def _serve() -> None:
    """Worker loop: read ``(draw, data, path)`` pickles from stdin, write None or an error text."""
    import signal
    signal.signal(signal.SIGINT, signal.SIG_IGN)     # the caller decides what an interrupt stops
    out = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)                                    # stray prints go to stderr, not into the pipe
    inp = sys.stdin.buffer
    from . import figures
    figures._warm_worker()
    while True:
        try:
            draw, data, path = pickle.load(inp)
        except EOFError:        # the caller closed the pipe: every answer is sent, every file on disk
            break
        try:
            figures.draw_figure(draw, data, Path(path))
            error = None
        except Exception as exc:     # noqa: BLE001  (reported to the caller, which raises it)
            error = f"{type(exc).__name__}: {exc}"
        pickle.dump(error, out)
        out.flush()
    # no interpreter teardown (matplotlib's and numpy's modules, 0.3 s of the caller's exit, which waits
    # for this process): nothing is left to flush or remove
    sys.stderr.flush()
    os._exit(0)


if __name__ == "__main__":
    _serve()
