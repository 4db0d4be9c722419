"""Measured identification data: CSV files read and checked, every error one line naming file, row and column.

Columns (a header line; any order; other columns ignored)::

    t                 s, strictly increasing, at a constant rate (to 1 % of the median step)
    theta1..theta3    rad, the joint angles as the encoders give them (quantised, noisy)
    tau1..tau3        N*m, the joint torques (current x torque constant x ratio)
    dtheta1..dtheta3  rad/s, optional: the drive's velocities (all three or none)

A header may carry units in parentheses ("t (s)", "theta1 (rad)"), as the package's own CSV files do.
Row numbers in messages are the file's line numbers (the header is line 1).
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass

import numpy as np

from ..config import read_utf8
from ..errors import InputError

REQUIRED = ("t", "theta1", "theta2", "theta3", "tau1", "tau2", "tau3")
OPTIONAL = ("dtheta1", "dtheta2", "dtheta3")
#: fewest rows a file must have (the filter's padding and the derivatives need them)
MIN_ROWS = 50
#: largest file read, bytes
MAX_BYTES = 200_000_000
#: largest relative deviation of a time step from the median step
RATE_TOL = 0.01


class DataFileError(InputError):
    """A measured data file that cannot be used (one line: file, row, column, rule)."""


@dataclass(frozen=True)
class Measurements:
    """One measured file.

    Attributes
    ----------
    path : str
    t : ndarray, shape (N,)
        s.
    theta : ndarray, shape (N, 3)
        rad.
    tau : ndarray, shape (N, 3)
        N*m.
    dtheta : ndarray, shape (N, 3) or None
        rad/s, when the file has the velocity columns.
    """

    path: str
    t: np.ndarray
    theta: np.ndarray
    tau: np.ndarray
    dtheta: np.ndarray | None = None

    @property
    def dt(self) -> float:
        """The sampling period, s (the mean step)."""
        return float((self.t[-1] - self.t[0]) / (len(self.t) - 1))

    @property
    def rate(self) -> float:
        """Hz."""
        return 1.0 / self.dt


def _name(header: str) -> str:
    """A header cell without its unit: "theta1 (rad)" -> "theta1"."""
    return header.split("(")[0].strip()


def read_measurements(path, *, min_rows: int = MIN_ROWS, where: str | None = None) -> Measurements:
    """Read one data file (see the module docstring).

    ``where`` starts every message (default: the path; e.g. ``--validate PATH`` for an option's file).
    Messages never quote the file's text (header or cells); a non-finite number is named (nan, inf).

    Raises
    ------
    DataFileError
        Unreadable or not UTF-8; a missing column; a value that is not a finite number (row and column);
        too few rows; time not strictly increasing (row) or not at a constant rate (row).
    """
    where = where or str(path)
    text = read_utf8(path, where, MAX_BYTES, DataFileError)
    lines = text.splitlines()
    if not lines:
        raise DataFileError(f"{where}: empty: a data file needs a header line naming {', '.join(REQUIRED)}")
    try:
        reader = csv.reader(lines)
        header = [_name(h) for h in next(reader)]
        missing = [c for c in REQUIRED if c not in header]
        if missing:
            raise DataFileError(f"{where}: row 1 (header): column {missing[0]!r} is missing "
                                f"(needed: {', '.join(REQUIRED)}; the header has {len(header)} columns)")
        optional = [c for c in OPTIONAL if c in header]
        if optional and len(optional) != len(OPTIONAL):
            absent = next(c for c in OPTIONAL if c not in header)
            raise DataFileError(f"{where}: row 1 (header): column {absent!r} is missing "
                                f"(the velocity columns {', '.join(OPTIONAL)} come all three or none)")
        columns = list(REQUIRED) + optional
        index = [header.index(c) for c in columns]
        rows = []
        for line, row in enumerate(reader, start=2):
            if not row or all(not c.strip() for c in row):
                continue
            values = []
            for c, i in zip(columns, index):
                cell = row[i].strip() if i < len(row) else ""
                try:
                    v = float(cell)
                except ValueError:
                    shown = "not a number" if cell else "empty: must be a number"     # the cell is not echoed
                    raise DataFileError(f"{where}: row {line}, column {c!r}: {shown}") from None
                if not math.isfinite(v):
                    raise DataFileError(f"{where}: row {line}, column {c!r}: {cell[:20]} is not a finite number")
                values.append(v)
            rows.append((line, values))
    except csv.Error as exc:
        raise DataFileError(f"{where}: not a valid CSV file ({str(exc)[:80]})") from None
    if len(rows) < min_rows:
        raise DataFileError(f"{where}: {len(rows)} data rows: too short, at least {min_rows} are needed")
    lineno = np.array([r[0] for r in rows])
    data = np.array([r[1] for r in rows], float)
    t = data[:, 0]
    dt = np.diff(t)
    bad = np.flatnonzero(~(dt > 0))
    if bad.size:
        k = int(bad[0]) + 1
        raise DataFileError(f"{where}: row {lineno[k]}, column 't': {t[k]:.9g} s after {t[k - 1]:.9g} s: "
                            "time must be strictly increasing")
    step = float(np.median(dt))
    off = np.flatnonzero(np.abs(dt - step) > RATE_TOL * step)
    if off.size:
        k = int(off[0]) + 1
        raise DataFileError(f"{where}: row {lineno[k]}, column 't': step {dt[k - 1]:.6g} s against the median "
                            f"{step:.6g} s: samples must come at a constant rate (within {RATE_TOL:.0%})")
    theta, tau = data[:, 1:4], data[:, 4:7]
    dtheta = data[:, 7:10] if optional else None
    return Measurements(str(path), t, theta, tau, dtheta)
