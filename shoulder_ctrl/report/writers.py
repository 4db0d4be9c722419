"""Atomic writers: text, JSON and CSV files.

Every file is written to a temporary name in its folder and renamed into place, so an
interrupted or failed run never leaves a half-written file and never clobbers a good one.
Files are created with mode 0644 (readable by everyone, as ``open`` would make them under the
usual umask), not the 0600 that :func:`tempfile.mkstemp` gives.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any, Callable

import numpy as np

#: mode of every file written by this package
FILE_MODE = 0o644


def _atomic_write(path: Path, write: Callable[[Path], None]) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".part")
    os.close(fd)
    try:
        os.chmod(tmp, FILE_MODE)
        write(Path(tmp))
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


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


def write_csv(path: Path, columns: dict[str, np.ndarray]) -> Path:
    """Write equal-length 1-D columns as CSV with a header line, atomically."""
    names = list(columns)
    data = np.column_stack([np.asarray(columns[n], float).reshape(-1) for n in names])

    def w(p: Path):
        np.savetxt(p, data, delimiter=",", header=",".join(names), comments="", fmt="%.10g")

    return _atomic_write(path, w)
