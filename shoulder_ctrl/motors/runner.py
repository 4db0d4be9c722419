"""Execution of the checks on candidate blocks: local threads or a Dask cluster, and a progress bar.

The same blocks give the same results whichever backend runs them.
"""

from __future__ import annotations

import os
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from typing import Callable

import numpy as np

from .. import interrupts
from ..errors import InputError
from .catalog import CandidateSet
from .checks import evaluate_chunk
from .options import SizingOptions

#: seconds to wait for a Dask scheduler before giving up
SCHEDULER_TIMEOUT_S = 10
#: seconds between progress lines of a long step when stderr is not a terminal
PROGRESS_LINE_S = 10.0


def _chunks(n: int, size: int) -> list[slice]:
    return [slice(i, min(i + size, n)) for i in range(0, n, size)]


def _concat(parts: list[dict]) -> dict:
    return {k: np.concatenate([p[k] for p in parts], axis=0) for k in parts[0]}


class _Runner:
    """Runs :func:`evaluate_chunk` on candidate blocks, locally (threads) or on Dask."""

    def __init__(self, scheduler=None, workers: int | None = None):
        self.client = None
        self._own_client = False
        if scheduler is not None:
            try:
                from distributed import Client
            except ImportError as exc:  # pragma: no cover - dask is a dependency
                raise InputError(f"--scheduler {scheduler}: dask.distributed is not installed ({exc})") from None
            if isinstance(scheduler, Client):
                self.client = scheduler
            else:
                import asyncio

                from distributed.comm import connect
                timeout = SCHEDULER_TIMEOUT_S

                async def handshake():
                    # Client's own timeout covers only the TCP connect: a silent peer hangs its handshake
                    # read forever, an HTTP reply is read as a 3 EiB frame length. Bound the whole
                    # handshake first, on an event loop of its own (the caller may be running one).
                    comm = await asyncio.wait_for(connect(str(scheduler), timeout=timeout), timeout)
                    comm.abort()

                why = "cannot connect to a Dask scheduler"
                try:
                    _in_daemon_thread(lambda: asyncio.run(handshake()), timeout + 5)
                    self.client = Client(str(scheduler), timeout=f"{timeout}s")
                except (TimeoutError, asyncio.TimeoutError):
                    raise InputError(f"--scheduler {scheduler}: {why} (no Dask handshake within {timeout} s)") from None
                except (OSError, ValueError) as exc:
                    raise InputError(f"--scheduler {scheduler}: {why} ({str(exc)[:200]})".splitlines()[0]) from None
                except Exception as exc:  # MemoryError, garbage: the peer speaks another protocol
                    raise InputError(f"--scheduler {scheduler}: {why} (its reply is not a Dask handshake: "
                                     f"{type(exc).__name__})") from None
                self._own_client = True
        self.workers = workers or min(4, os.cpu_count() or 1)

    @property
    def backend(self) -> str:
        if self.client is not None:
            return f"dask ({self.client.scheduler.address}, {len(self.client.scheduler_info()['workers'])} workers)"
        return f"local ({self.workers} threads)"

    def close(self):
        if self._own_client:
            self.client.close()

    def run(self, features: dict, cand: CandidateSet, options: SizingOptions,
            progress: Callable[[int], None] | None = None) -> dict:
        blocks = _chunks(len(cand), options.chunk_size)
        params = [cand.take(b).params for b in blocks]
        if self.client is not None:
            feat = self.client.scatter(features, broadcast=True)
            futures = [self.client.submit(evaluate_chunk, feat, pr, options, pure=False) for pr in params]
            parts = interrupts.gather(self.client, futures, progress)   # an interrupt: the scheduler drops the blocks
        elif self.workers == 1 or len(blocks) == 1:
            parts = []
            for pr in params:
                parts.append(evaluate_chunk(features, pr, options))
                if progress:
                    progress(1)
        else:
            pool = ThreadPoolExecutor(self.workers)
            try:
                with interrupts.deferred():   # a thread being started is not yet the pool's to join
                    futures = [pool.submit(_evaluate_in_thread, features, pr, options) for pr in params]
                parts = []
                for f in futures:
                    parts.append(f.result())
                    if progress:
                        progress(1)
            finally:                      # an interrupt: queued blocks dropped, running ones stop at their start
                with interrupts.deferred():   # a signal now must not cut the join short (threads left)
                    pool.shutdown(wait=True, cancel_futures=True)
        return _concat(parts)


def _evaluate_in_thread(features: dict, params: dict, options: SizingOptions) -> dict:
    """:func:`evaluate_chunk` in a worker thread, which a signal never reaches: it checks the flag."""
    interrupts.check()
    interrupts.point("sizing")
    return evaluate_chunk(features, params, options)


def _in_daemon_thread(fn: Callable, timeout: float):
    """``fn()`` in a daemon thread, waited for ``timeout`` s (TimeoutError after): an interrupt of the
    caller leaves it behind without holding the process's exit (a pool's thread would)."""
    import threading
    box: dict = {}

    def target():
        try:
            box["value"] = fn()
        except BaseException as exc:       # noqa: BLE001  (handed to the caller)
            box["error"] = exc
    thread = threading.Thread(target=target, daemon=True, name="shoulder_ctrl-dask-handshake")
    thread.start()
    thread.join(timeout)
    if thread.is_alive():
        raise TimeoutError(f"no answer within {timeout:g} s")
    if "error" in box:
        raise box["error"]
    return box.get("value")


class _Progress:
    """Progress of one step over ``total`` units (candidate blocks, candidates).

    ``enabled`` True: a rich progress bar when stderr is a terminal, else one line on stderr when the
    step is complete (and one every :data:`PROGRESS_LINE_S` seconds while it runs), e.g.
    ``sizing 260 candidates x 2 cycle(s): 6/6 in 0.41 s``. A callable is called as
    ``progress(description, done, total, elapsed_s)`` after every unit. False: nothing.
    """

    def __init__(self, enabled, total: int, description: str):
        self.bar, self.callback, self.stream = None, None, None
        self.description, self.total, self.done = description, int(total), 0
        self.t0 = self.last = time.perf_counter()
        if callable(enabled) and not isinstance(enabled, bool):
            self.callback = enabled
        elif enabled and sys.stderr.isatty():
            from rich.console import Console
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
            self.bar = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                                TimeElapsedColumn(), console=Console(stderr=True), transient=True)
            self.bar.start()
            self.task = self.bar.add_task(description, total=total)
        elif enabled:
            self.stream = sys.stderr

    def _line(self, elapsed: float) -> None:
        print(f"{self.description}: {self.done}/{self.total} in {elapsed:.2f} s", file=self.stream, flush=True)

    def __call__(self, n: int = 1):
        self.done += n
        now = time.perf_counter()
        if self.bar is not None:
            self.bar.advance(self.task, n)
        if self.callback is not None:
            self.callback(self.description, self.done, self.total, now - self.t0)
        if self.stream is not None and self.done < self.total and now - self.last >= PROGRESS_LINE_S:
            self.last = now
            self._line(now - self.t0)

    def close(self):
        if self.bar is not None:
            self.bar.stop()
        if self.stream is not None and self.done == self.total:     # an interrupted step: its error says why
            self._line(time.perf_counter() - self.t0)
