"""TOML text of the files the package writes for its own commands to read back (problem files of a
picked drive, an identified parameter set or a design; the deploy bundle's scenarios).

One writer: numbers in full precision (``repr``, non-finite as TOML's ``nan`` / ``inf``), strings as
TOML basic strings with every character TOML forbids raw escaped, tables after a table's scalars,
lists of tables as ``[[name]]`` with their own sub-tables. The reading side is
:func:`shoulder_ctrl.config.read_toml` (``tomllib``).
"""

from __future__ import annotations

import json
import math

import numpy as np


def toml_value(v) -> str:
    """One TOML value: bool, int, float, str, a list / tuple / ndarray of values, or an inline table."""
    if isinstance(v, (bool, np.bool_)):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        x = float(v)
        if math.isnan(x):
            return "nan"
        if math.isinf(x):
            return "inf" if x > 0 else "-inf"
        return repr(x)
    if isinstance(v, str):
        # JSON's escapes (\" \\ \n \t \b \f \r \uXXXX for the other control characters) are TOML's;
        # DEL, which TOML forbids raw and JSON leaves, escaped too; non-ASCII text kept as it is
        return json.dumps(v, ensure_ascii=False).replace("\x7f", "\\u007f")
    if isinstance(v, np.ndarray):
        return toml_value(v.tolist())
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{toml_key(k)} = {toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def toml_key(k: str) -> str:
    """A bare key when TOML allows one (letters, digits, ``_``, ``-``), else a quoted key."""
    return k if k and k.replace("_", "").replace("-", "").isalnum() and k.isascii() else toml_value(k)


def _is_tables(v) -> bool:
    return isinstance(v, list) and bool(v) and all(isinstance(x, dict) for x in v)


def toml_text(data: dict, prefix: str = "") -> str:
    """``data`` (nested dicts, lists of tables, values of :func:`toml_value`) as TOML text: a table's
    scalars first, then its sub-tables ``[prefix.key]`` and lists of tables ``[[prefix.key]]``."""
    lines, subs = [], []
    for k, v in data.items():
        if isinstance(v, dict):
            subs.append((k, v, False))
        elif _is_tables(v):
            subs.append((k, v, True))
        else:
            lines.append(f"{toml_key(k)} = {toml_value(v)}")
    text = "\n".join(lines) + ("\n" if lines else "")
    for k, v, many in subs:
        name = f"{prefix}.{toml_key(k)}" if prefix else toml_key(k)
        for table in (v if many else [v]):
            scalars = {a: b for a, b in table.items() if not (isinstance(b, dict) or _is_tables(b))}
            nested = {a: b for a, b in table.items() if a not in scalars}
            text += f"\n[[{name}]]\n" if many else f"\n[{name}]\n"
            text += toml_text(scalars, name)
            if nested:
                text += toml_text(nested, name)
    return text
