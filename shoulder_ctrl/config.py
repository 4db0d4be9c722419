"""Validated reading of TOML files (problems, scenarios, catalogues).

A :class:`Node` wraps one TOML table and hands out typed, checked values. Every failure is a
:class:`~shoulder_ctrl.errors.ProblemFileError` with a one-line message naming the file, the
key path, the value and the rule, e.g.::

    problems/a.toml: actuators.max_torque[1] = -1.5: must be > 0

Keys that were never read are reported by :meth:`Node.finish` as unknown, so a typo is an
error instead of a silently ignored setting.
"""

from __future__ import annotations

import csv
import math
import re
import tomllib
from pathlib import Path
from typing import Any, Iterable

import numpy as np

from .errors import ProblemFileError

_MISSING = object()
#: a key with list indices (``max_torque[1]``, ``inertia[0][2]``), shown as it is in key paths
_INDEXED = re.compile(r"[A-Za-z0-9_-]{1,64}(\[[0-9]{1,9}\])+")


#: the longest value text repeated in a message; longer ones are cut
MAX_SHOWN = 80
#: the largest TOML or CSV file read, bytes
MAX_FILE_BYTES = 100_000_000
#: the most data rows of a CSV table (motion or reference)
MAX_CSV_ROWS = 1_000_000
#: the longest display name (``name`` of a problem or scenario), characters
MAX_NAME_CHARS = 200
#: the longest file stem derived from a name, characters
MAX_STEM_CHARS = 64
#: the most grid points of a planner's grid or a motion sampled at load
MAX_GRID_POINTS = 100_000
#: the most integration steps of one simulation (ticks x substeps)
MAX_INTEGRATION_STEPS = 20_000_000
#: the most samples of one time series (a duty cycle, a trajectory written out)
MAX_SAMPLES = 10_000_000
#: the fastest control or sampling rate, Hz
MAX_CONTROL_RATE_HZ = 1e5
#: the slowest sampling rate of a written trajectory, Hz
MIN_SAMPLING_RATE_HZ = 1.0


def _fmt_inner(value: Any, depth: int) -> str:
    if isinstance(value, str):
        return repr(value)
    if isinstance(value, float):
        return f"{value:g}"
    if isinstance(value, (list, tuple)):
        if depth > 3:
            return "[...]"
        return "[" + ", ".join(_fmt_inner(v, depth + 1) for v in value[:20]) + (", ..." if len(value) > 20 else "") + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(_key_text(str(k)) for k in list(value)[:20]) + "}"
    return str(value)


def _fmt(value: Any) -> str:
    """``value`` as shown in a message: one line, at most about :data:`MAX_SHOWN` characters."""
    text = _fmt_inner(value, 0)
    if len(text) <= MAX_SHOWN:
        return text
    if isinstance(value, str):
        return f"{text[:MAX_SHOWN - 20]}...' ({len(value)} characters)"
    if isinstance(value, (list, tuple, dict)):
        return f"{text[:MAX_SHOWN - 20]}... ({len(value)} entries)"
    return f"{text[:MAX_SHOWN - 20]}... ({len(text)} characters)"


def _key_text(key: str) -> str:
    """A key as shown in a key path: bare when it is a plain TOML key, else quoted and cut."""
    if key and len(key) <= 64 and all(ch.isalnum() or ch in "_-" for ch in key) and key.isascii():
        return key
    return _fmt(key)


def safe_stem(name: str) -> str:
    """A file-name stem made from a display name.

    Parameters
    ----------
    name : str
        Any text (a scenario's or problem's ``name``).

    Returns
    -------
    str
        Only ``[A-Za-z0-9._-]`` (every other character becomes ``_``), no leading dot,
        at most :data:`MAX_STEM_CHARS` characters, never empty (``"unnamed"``), so it can
        never name a folder, a parent folder or an absolute path.
    """
    stem = "".join(ch if (ch.isascii() and ch.isalnum()) or ch in "._-" else "_" for ch in str(name))
    stem = stem.lstrip(".")[:MAX_STEM_CHARS].rstrip(".")
    return stem or "unnamed"


def unknown_key_error(where: str, key: Any, known: Iterable[str], what: str = "") -> ProblemFileError:
    """``where: unknown key (did you mean 'x'? known here: a, b, c)``.

    Parameters
    ----------
    where : str
        The start of the message (file and key path).
    key : str
        The unknown key.
    known : iterable of str
        Every key allowed there (the table's schema); all are listed, the nearest suggested.
    what : str, optional
        The kind of table (``"motor"``: ``unknown motor key``).
    """
    import difflib
    known = [str(k) for k in known]
    close = difflib.get_close_matches(str(key), known, n=1, cutoff=0.6)
    hint = f"did you mean {close[0]!r}? " if close else ""
    listed = ", ".join(sorted(known)) or "none"
    return ProblemFileError(f"{where}: unknown {what + ' ' if what else ''}key ({hint}known here: {listed})")


def _toml_error(path: Path, text: str, exc: tomllib.TOMLDecodeError) -> ProblemFileError:
    """One line for a TOML syntax error, naming a key defined twice."""
    msg = str(exc).splitlines()[0][:200]
    m = re.search(r"at line (\d+)", msg)
    if "overwrite" in msg and m:
        line = text.splitlines()[int(m.group(1)) - 1] if int(m.group(1)) <= len(text.splitlines()) else ""
        head = line.split("#", 1)[0].strip()
        if head.startswith("["):        # a table header over a key of the same name (e.g. timing = 3)
            key = head.strip("[]").strip()
        else:
            key = line.split("=", 1)[0].strip() if "=" in line else ""
        if key:
            return ProblemFileError(f"{path}: not valid TOML: key {_fmt(key)} is defined twice ({msg})")
    return ProblemFileError(f"{path}: not valid TOML: {msg}")


def read_toml(path: str | Path) -> "Node":
    """Parse a TOML file and return its root :class:`Node`.

    Raises
    ------
    ProblemFileError
        If the file is missing or is not valid TOML.
    """
    path = Path(path)
    try:
        found = path.is_file()
    except OSError as exc:               # a name too long for the file system
        raise ProblemFileError(f"{_fmt(str(path))}: cannot name a file ({exc.strerror})") from None
    if not found:
        raise ProblemFileError(f"{path}: file not found")
    try:
        size = path.stat().st_size
        if size > MAX_FILE_BYTES:
            raise ProblemFileError(f"{path}: file is {size} bytes: must be at most {MAX_FILE_BYTES} bytes")
        text = path.read_bytes().decode("utf-8")
    except OSError as exc:
        raise ProblemFileError(f"{path}: cannot be read ({exc.strerror or type(exc).__name__})") from None
    except UnicodeDecodeError as exc:
        raise ProblemFileError(f"{path}: not valid TOML: byte {exc.start} is not UTF-8") from None
    text = text.removeprefix("\ufeff")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise _toml_error(path, text, exc) from None
    except RecursionError:
        raise ProblemFileError(f"{path}: not valid TOML here: arrays or tables nested too deeply") from None
    return Node(data, str(path), "")


def resolve_inside(node: "Node", key: str, base: Path, value: str | None = None) -> Path:
    """The file named by the string ``node[key]``, relative to the folder ``base``.

    The one confinement rule of every file a problem or scenario names (a CSV motion or
    reference, a catalogue, a duty cycle): relative, and inside the naming file's folder after
    symbolic links are followed.

    Parameters
    ----------
    node, key : Node and str
        The table and the key that name the file (``key`` may carry an index, ``cycles[1]``).
    base : Path
        The folder of the file that names it.
    value : str, optional
        The text naming the file when it is not ``node[key]`` itself (an entry of a list).

    Raises
    ------
    ProblemFileError
        If the value is absolute, or resolves (after symbolic links) outside ``base``, or the
        file does not exist.
    """
    rel = node.str(key) if value is None else value
    if not rel or len(rel) > 4096 or any(not ch.isprintable() for ch in rel):
        raise node.error(key, rel, "must name a file relative to this file's folder (at most 4096 printable "
                         "characters)")
    if Path(rel).is_absolute():
        raise node.error(key, rel, "must be a path relative to this file's folder, not an absolute path")
    try:
        base = Path(base).resolve()
        target = (base / rel).resolve()
        if not target.is_relative_to(base):
            raise node.error(key, rel, f"must name a file inside this file's folder ({_fmt(str(base))})")
        found = target.is_file()
    except OSError as exc:               # a name too long for the file system, a loop of links
        raise node.error(key, rel, f"cannot name a file ({exc.strerror or type(exc).__name__})") from None
    if not found:
        raise node.error(key, rel, "file not found")
    return target


def read_utf8(path: str | Path, where: str, max_bytes: int, error=ProblemFileError) -> str:
    """The text of a CSV file, one ``error`` line else (never quoting its content): too big
    (``max_bytes``), unreadable, or not UTF-8 (a byte-order mark is dropped)."""
    try:
        size = Path(path).stat().st_size
        if size > max_bytes:
            raise error(f"{where}: the file is {size} bytes: must be at most {max_bytes} bytes")
        return Path(path).read_bytes().decode("utf-8-sig")
    except OSError as exc:
        raise error(f"{where}: cannot be read ({exc.strerror or type(exc).__name__})") from None
    except UnicodeDecodeError as exc:
        raise error(f"{where}: byte {exc.start} is not UTF-8 (a CSV file must be UTF-8 text)") from None


def read_csv_table(path: Path, required: list[str], groups: tuple = (), *, where: str | None = None,
                   ) -> tuple[list[str], np.ndarray]:
    """Read a numeric CSV table with a header line.

    Parameters
    ----------
    path : Path
        The CSV file.
    required : list of str
        Columns that must be present.
    groups : tuple of list of str
        Optional groups of columns, each taken only when all of its columns are present and
        every earlier group was taken.
    where : str, optional
        The text that starts messages (default: the path).

    Returns
    -------
    columns : list of str
        The columns read, in order.
    data : ndarray, shape (N, len(columns))
        Finite values.

    Raises
    ------
    ProblemFileError
        One line, never quoting the file's content: unreadable, not UTF-8, too big, no
        header, a non-number or non-finite value (naming the line), too many rows.
    """
    where = where or str(path)
    text = read_utf8(path, where, MAX_FILE_BYTES)
    lines = text.splitlines()
    try:
        reader = csv.reader(lines)
        header = [h.strip() for h in next(reader, [])]
        if any(c not in header for c in required):
            raise ProblemFileError(f"{where}: line 1 is not a header naming the columns {', '.join(required)} "
                                   f"(a CSV table must have columns {', '.join(required)})")
        columns = list(required)
        for group in groups:
            if not all(c in header for c in group):
                break
            columns += list(group)
        index = [header.index(c) for c in columns]
        if len(lines) - 1 > MAX_CSV_ROWS:
            raise ProblemFileError(f"{where}: {len(lines) - 1} lines: a CSV table may have at most {MAX_CSV_ROWS} rows")
        rows = []
        for line, row in enumerate(reader, start=2):
            if not row:
                continue
            try:
                values = [float(row[i]) for i in index]
            except (IndexError, ValueError):
                raise ProblemFileError(f"{where}: line {line}: every value of {', '.join(columns)} "
                                       "must be a number") from None
            if not all(math.isfinite(v) for v in values):
                raise ProblemFileError(f"{where}: line {line}: every value must be finite")
            rows.append(values)
    except csv.Error as exc:
        raise ProblemFileError(f"{where}: not a valid CSV file ({str(exc)[:80]})") from None
    return columns, np.array(rows, float).reshape(-1, len(columns))


class Node:
    """One TOML table with typed, validated accessors.

    Parameters
    ----------
    data : dict
        The table's contents.
    file : str
        The file name used in messages.
    path : str
        The dotted key path of this table ('' for the root).
    """

    def __init__(self, data: dict, file: str, path: str):
        self.data = data
        self.file = file
        self.path = path
        self._used: set[str] = set()
        self._asked: list[str] = []

    # ------------------------------------------------------------------ helpers
    def key_path(self, key: str) -> str:
        """The dotted path of ``key`` in this table, as shown in messages."""
        shown = key if _INDEXED.fullmatch(str(key)) else _key_text(str(key))   # "max_torque[1]" as it is
        return f"{self.path}.{shown}" if self.path else shown

    def where(self, key: str) -> str:
        """The start of a message about the value of ``key``: ``file: key.path = value``."""
        return f"{self.file}: {self.key_path(key)} = {_fmt(self.data.get(key))}"

    def error(self, key: str, value: Any, rule: str) -> ProblemFileError:
        """Build the one-line error for ``key`` holding ``value`` that breaks ``rule``."""
        return ProblemFileError(f"{self.file}: {self.key_path(key)} = {_fmt(value)}: {rule}")

    def missing(self, key: str, what: str = "") -> ProblemFileError:
        """Build the one-line error for the required ``key`` that is absent (with a did-you-mean)."""
        import difflib
        extra = f" ({what})" if what else ""
        unread = [str(k) for k in self.data if k not in self._used]
        close = difflib.get_close_matches(key, unread, n=1)
        if close:
            extra += f"; did you mean {key!r}? (found {_fmt(close[0])})"
        return ProblemFileError(f"{self.file}: {self.key_path(key)}: required key is missing{extra}")

    def has(self, key: str) -> bool:
        """Whether ``key`` is present; asking counts it as a key of this table (for messages)."""
        if key not in self._asked:
            self._asked.append(key)
        return key in self.data

    def keys(self) -> list[str]:
        return list(self.data)

    def _get(self, key: str, default: Any):
        if key not in self._asked:
            self._asked.append(key)
        if key in self.data:
            self._used.add(key)
            return self.data[key]
        if default is _MISSING:
            raise self.missing(key)
        return default

    def unknown(self, key: str, known: Iterable[str], what: str = "") -> ProblemFileError:
        """The one-line error for the unknown ``key``: the nearest known key and every known one."""
        return unknown_key_error(f"{self.file}: {self.key_path(key)}", key, known, what)

    def finish(self, known: Iterable[str] | None = None) -> None:
        """Raise for the first key of this table that no accessor read.

        Parameters
        ----------
        known : iterable of str, optional
            Every key this table allows (its schema), listed in the message; default: the keys
            the loader asked for.
        """
        known = tuple(known) if known is not None else tuple(dict.fromkeys([*self._asked, *self._used]))
        for key in self.data:
            if key not in self._used:
                if key in known:         # a key of the table that this kind of table does not read
                    kind = self.data.get("kind")
                    with_ = f" with {self.key_path('kind')} = {_fmt(kind)}" if isinstance(kind, str) else \
                        " with the other keys given"
                    raise ProblemFileError(f"{self.file}: {self.key_path(key)}: this key is not used{with_}")
                raise self.unknown(key, known)

    def allow(self, *keys: str, what: str = "") -> None:
        """Raise at once for a key of this table that is not in ``keys`` (with a suggestion)."""
        for key in self.data:
            if key not in keys:
                raise self.unknown(key, keys, what)

    def ignore(self, *keys: str) -> None:
        """Mark keys as read without using them (e.g. comments, metadata)."""
        self._used.update(k for k in keys if k in self.data)

    # ---------------------------------------------------------------- scalars
    @staticmethod
    def _check_bounds(node: "Node", key: str, shown: Any, x: float, gt, ge, lt, le) -> None:
        if not math.isfinite(x):
            raise node.error(key, shown, "must be a finite number")
        if gt is not None and not x > gt:
            raise node.error(key, shown, f"must be > {gt:g}")
        if ge is not None and not x >= ge:
            raise node.error(key, shown, f"must be >= {ge:g}")
        if lt is not None and not x < lt:
            raise node.error(key, shown, f"must be < {lt:g}")
        if le is not None and not x <= le:
            raise node.error(key, shown, f"must be <= {le:g}")

    def float(self, key: str, default: Any = _MISSING, *, gt=None, ge=None, lt=None, le=None):
        """A real number (an integer is accepted), optionally bounded."""
        value = self._get(key, default)
        if value is default and default is not _MISSING:
            return default
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.error(key, value, f"must be a number, not {type(value).__name__}")
        self._check_bounds(self, key, value, float(value), gt, ge, lt, le)
        return float(value)

    def int(self, key: str, default: Any = _MISSING, *, gt=None, ge=None, lt=None, le=None):
        value = self._get(key, default)
        if value is default and default is not _MISSING:
            return default
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.error(key, value, f"must be an integer, not {type(value).__name__}")
        self._check_bounds(self, key, value, float(value), gt, ge, lt, le)
        return int(value)

    def bool(self, key: str, default: Any = _MISSING):
        value = self._get(key, default)
        if value is default and default is not _MISSING:
            return default
        if not isinstance(value, bool):
            raise self.error(key, value, "must be true or false")
        return value

    def str(self, key: str, default: Any = _MISSING, *, choices: Iterable[str] | None = None,
            allow_empty: bool = False):
        """A string, optionally one of ``choices``; empty only with ``allow_empty``."""
        value = self._get(key, default)
        if value is default and default is not _MISSING:
            return default
        if not isinstance(value, str):
            raise self.error(key, value, f"must be a string, not {type(value).__name__}")
        if choices is not None and value not in choices:
            raise self.error(key, value, "must be one of " + ", ".join(repr(c) for c in choices))
        if value == "" and not allow_empty:
            raise self.error(key, value, "must not be empty")
        return value

    def name(self, key: str, default: Any = _MISSING) -> str:
        """A display name: a non-empty string of at most :data:`MAX_NAME_CHARS` printable characters.

        Output files use :func:`safe_stem` of it, never the name itself.
        """
        value = self.str(key, default)
        if value is default and default is not _MISSING:
            return default
        if len(value) > MAX_NAME_CHARS:
            raise self.error(key, value, f"must be at most {MAX_NAME_CHARS} characters")
        if any(not ch.isprintable() for ch in value):
            raise self.error(key, value, "must not contain control characters (newline, tab, NUL, ...)")
        if not value.strip():
            raise self.error(key, value, "must not be blank")
        return value

    # ---------------------------------------------------------------- arrays
    def vector(self, key: str, n: int | None = None, default: Any = _MISSING, *,
               gt=None, ge=None, lt=None, le=None, broadcast: bool = False) -> np.ndarray:
        """A list of numbers of length ``n``; with ``broadcast`` a scalar is repeated ``n`` times."""
        value = self._get(key, default)
        if value is default and default is not _MISSING:
            return default
        if broadcast and isinstance(value, (int, float)) and not isinstance(value, bool):
            self._check_bounds(self, key, value, float(value), gt, ge, lt, le)
            return np.full(n, float(value))
        if not isinstance(value, list):
            rule = f"must be a list of {n} numbers" + (" or one number" if broadcast else "")
            raise self.error(key, value, rule)
        if n is not None and len(value) != n:
            raise self.error(key, value, f"must have {n} entries, not {len(value)}")
        out = np.empty(len(value))
        for i, v in enumerate(value):
            k = f"{key}[{i}]"
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise self.error(k, v, "must be a number")
            self._check_bounds(self, k, v, float(v), gt, ge, lt, le)
            out[i] = float(v)
        return out

    def matrix(self, key: str, shape: tuple[int, int], default: Any = _MISSING) -> np.ndarray:
        value = self._get(key, default)
        if value is default and default is not _MISSING:
            return default
        rows, cols = shape
        if (not isinstance(value, list) or len(value) != rows
                or not all(isinstance(r, list) and len(r) == cols for r in value)):
            raise self.error(key, value, f"must be a {rows}x{cols} list of lists of numbers")
        out = np.empty(shape)
        for i, r in enumerate(value):
            for j, v in enumerate(r):
                if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                    raise self.error(f"{key}[{i}][{j}]", v, "must be a finite number")
                out[i, j] = float(v)
        return out

    def strings(self, key: str, n: int | None = None, default: Any = _MISSING) -> list[str]:
        value = self._get(key, default)
        if value is default and default is not _MISSING:
            return default
        if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
            raise self.error(key, value, "must be a list of strings")
        if n is not None and len(value) != n:
            raise self.error(key, value, f"must have {n} entries, not {len(value)}")
        return list(value)

    # ---------------------------------------------------------------- tables
    def table(self, key: str, default: Any = _MISSING) -> "Node | Any":
        value = self._get(key, default)
        if value is default and default is not _MISSING:
            return default
        if not isinstance(value, dict):
            raise self.error(key, value, "must be a table")
        return Node(value, self.file, self.key_path(key))

    def tables(self, key: str, default: Any = _MISSING) -> "list[Node] | Any":
        """An array of tables (``[[key]]``)."""
        value = self._get(key, default)
        if value is default and default is not _MISSING:
            return default
        if not isinstance(value, list) or not all(isinstance(v, dict) for v in value):
            raise self.error(key, value, "must be an array of tables ([[...]])")
        return [Node(v, self.file, f"{self.key_path(key)}[{i}]") for i, v in enumerate(value)]
