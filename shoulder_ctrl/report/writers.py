"""Atomic writers: text, JSON and CSV files.

Every file is written to a temporary name in its folder and renamed into place, so an
interrupted or failed run never leaves a half-written file and never clobbers a good one.
Files are created with mode 0644 (readable by everyone, as ``open`` would make them under the
usual umask), not the 0600 that :func:`tempfile.mkstemp` gives.
"""

from __future__ import annotations

import functools
import json
import os
import shutil
import tempfile
from contextlib import contextmanager
from contextvars import ContextVar
from pathlib import Path
from typing import Any, Callable

import numpy as np

from .. import interrupts

#: mode of every file written by this package
FILE_MODE = 0o644


#: the open :func:`all_or_nothing` block's written files: [(.part path, final path)], or None
_BATCH: ContextVar[list | None] = ContextVar("shoulder_ctrl_write_batch", default=None)


def _atomic_write(path: Path, write: Callable[[Path], None]) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    interrupts.point(f"write:{path.name}")
    tmp = None
    batch = _BATCH.get()
    key = None
    try:
        with interrupts.deferred():     # a signal cannot fall between creating the .part file and naming it
            fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".part")
            os.close(fd)
            key = interrupts.register(functools.partial(_unlink, tmp))   # a process ended while stuck
            if batch is not None:
                batch.append((tmp, path))
        os.chmod(tmp, FILE_MODE)
        write(Path(tmp))
        if batch is None:
            os.replace(tmp, path)
    except BaseException:
        if tmp is not None and os.path.exists(tmp):
            os.unlink(tmp)
        if batch is not None and tmp is not None:
            batch.remove((tmp, path))
        raise
    finally:
        if key is not None:
            interrupts.unregister(key)  # a batch's .part files are all_or_nothing's own clean-up
    return path


def _unlink(path) -> None:
    try:
        os.unlink(path)
    except OSError:
        pass


@contextmanager
def all_or_nothing(keep: tuple = ()):
    """Within the block, the files this module writes stay under their hidden ``.part`` names; at the
    block's end they are renamed into place together (a signal meanwhile waits), so an output folder
    holds either all the new files or the earlier ones: an exception (an interrupt, a full disk)
    removes them instead. An exception of a type in ``keep`` (e.g. the command line's exit with
    code 1 after a complete output) still puts them in place. A file is not readable under its
    final name before the block ends."""
    batch: list = []
    token = _BATCH.set(batch)
    commit = False
    # a process ended while stuck in native code (interrupts.on_abort): the batch's .part files removed
    key = interrupts.register(lambda: [_unlink(tmp) for tmp, _ in list(batch)])
    try:
        yield
        commit = True
    except BaseException as exc:
        commit = isinstance(exc, keep) if keep else False
        raise
    finally:
        _BATCH.reset(token)
        try:
            with interrupts.deferred():
                if commit and interrupts.requested() is None:
                    for tmp, path in batch:
                        os.replace(tmp, path)
                else:
                    for tmp, _ in batch:
                        _unlink(tmp)
        finally:
            interrupts.unregister(key)


def to_jsonable(obj: Any) -> Any:
    """Convert numpy values (arrays, scalars) inside ``obj`` to plain Python for JSON."""
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, (np.floating, float)):
        v = float(obj)
        return v if np.isfinite(v) else None
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj


def write_text(path: Path, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path``, atomically."""
    return _atomic_write(path, lambda p: p.write_text(text, encoding="utf-8"))


def write_json(path: Path, data: Any) -> Path:
    """Write ``data`` (numpy values allowed) as indented JSON, atomically."""
    return write_text(path, json.dumps(to_jsonable(data), indent=2) + "\n")


def write_csv(path: Path, columns: dict[str, np.ndarray], *, fmt: str = "%.10g") -> Path:
    """Write equal-length 1-D columns as CSV with a header line, atomically (``fmt``: the numbers'
    printf format; "%.17g" reads back as the same doubles)."""
    names = list(columns)
    data = np.column_stack([np.asarray(columns[n], float).reshape(-1) for n in names])

    def w(p: Path):
        np.savetxt(p, data, delimiter=",", header=",".join(names), comments="", fmt=fmt)

    return _atomic_write(path, w)


def check_output_file(path: Path, option: str = "--json") -> Path:
    """Refuse, before any work, an output file path that cannot be written.

    Raises
    ------
    InputError
        When ``path`` is a folder, or its folder cannot be created or written (naming ``option``).
    """
    from ..errors import InputError
    path = Path(path)
    if path.is_dir():
        raise InputError(f"{option} {path}: is a folder; give a file name")
    parent = path.parent if str(path.parent) else Path(".")
    check_output_folder(parent, option, must_be_report=False)
    return path


def check_output_folder(path: Path, option: str = "--out", *, must_be_report: bool = False) -> Path:
    """Refuse, before any work, an output folder that cannot be used.

    Parameters
    ----------
    path : Path
        The folder (created later if absent).
    option : str
        The option that named it, for the message.
    must_be_report : bool
        Also refuse an existing non-empty folder that holds no earlier report (``index.md`` or
        ``summary.json``), since the main job replaces the folder whole.

    Raises
    ------
    InputError
        Naming ``option``, the path and the rule.
    """
    from ..errors import InputError
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise InputError(f"{option} {path}: exists and is not a folder")
    created = []                          # create it and write a probe file (the only sure test),
    probe_dir = path.absolute()           # then remove what was created: bad input writes nothing
    while not probe_dir.exists() and probe_dir.parent != probe_dir:
        created.append(probe_dir)
        probe_dir = probe_dir.parent
    try:
        path.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(dir=path, prefix=".probe.", suffix=".part")
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise InputError(f"{option} {path}: cannot write there ({exc.strerror or exc})") from None
    finally:
        for d in created:
            try:
                d.rmdir()
            except OSError:
                pass
    if must_be_report and path.is_dir() and any(path.iterdir()) and not (
            (path / "index.md").exists() or (path / "summary.json").exists()):
        raise InputError(f"{option} {path}: folder holds other files and no earlier report "
                         "(index.md); give a new or empty folder, or an earlier report folder to replace")
    return path


class StagedFolder:
    """Build a folder under a hidden temporary name beside it and put it in place at the end.

    ``with StagedFolder(out) as tmp: ...`` writes into ``tmp``; on a normal exit the earlier
    ``out`` (if any) is replaced whole by ``tmp``, so no stale file of an earlier run survives
    beside the new ones; on an exception (or an interruption) ``tmp`` is removed and ``out`` is
    left as it was. Hidden leftovers of killed runs older than an hour are removed on entry.
    """

    def __init__(self, out_dir: Path):
        self.out = Path(out_dir).absolute()
        self.tmp: Path | None = None
        self._old: Path | None = None       # the earlier folder's hidden holder during the swap
        self._abort_key: int | None = None

    def __enter__(self) -> Path:
        import time
        parent = self.out.parent
        parent.mkdir(parents=True, exist_ok=True)
        for old in parent.glob(f".{self.out.name}.*.tmp"):
            try:
                if time.time() - old.stat().st_mtime > 3600:
                    import shutil
                    shutil.rmtree(old, ignore_errors=True)
            except OSError:
                pass
        try:
            with interrupts.deferred():   # a signal cannot fall between creating the folder and naming it
                self.tmp = Path(tempfile.mkdtemp(prefix=f".{self.out.name}.", suffix=".tmp", dir=parent))
                self._abort_key = interrupts.register(self._abort)
            os.chmod(self.tmp, 0o755)
        except BaseException:             # __exit__ is not called when __enter__ raises
            if self.tmp is not None:
                shutil.rmtree(self.tmp, ignore_errors=True)
            interrupts.unregister(self._abort_key)
            raise
        self._batch = _BATCH.set(None)    # the folder is all or nothing already: files go in at once
        return self.tmp

    def __exit__(self, exc_type, exc, tb) -> bool:
        _BATCH.reset(self._batch)
        # a signal during the renames and removals waits for their end (never no report at all, no
        # half-removed hidden folder); one received before keeps the earlier report
        try:
            with interrupts.deferred():
                if exc_type is not None or interrupts.requested() is not None:
                    shutil.rmtree(self.tmp, ignore_errors=True)
                    return False
                if self.out.exists():
                    self._old = Path(tempfile.mkdtemp(prefix=f".{self.out.name}.", suffix=".tmp",
                                                      dir=self.out.parent))
                    os.replace(self.out, self._old / "previous")
                os.replace(self.tmp, self.out)
                if self._old is not None:
                    shutil.rmtree(self._old, ignore_errors=True)
        finally:
            interrupts.unregister(self._abort_key)
        return False

    def _abort(self) -> None:
        """The clean-up of a process ended while stuck in native code (:func:`interrupts.on_abort`):
        the staged folder removed; cut between the swap's two renames (only if the watchdog's wait
        for the swap ran out), the earlier folder put back."""
        if self.tmp is not None:
            shutil.rmtree(self.tmp, ignore_errors=True)
        old = self._old
        if old is not None:
            if not self.out.exists() and (old / "previous").exists():
                os.replace(old / "previous", self.out)
            shutil.rmtree(old, ignore_errors=True)
