"""Markdown helpers shared by the report pages."""

from __future__ import annotations

from typing import Any

import numpy as np


def markdown_table(header: list[str], rows: list[list[Any]]) -> str:
    """A GitHub-flavoured Markdown table; floats shown with 4 significant digits, NaN as "-"."""
    def cell(v):
        if isinstance(v, (float, np.floating)):
            return f"{v:.4g}" if not np.isnan(v) else "-"
        return str(v)

    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(cell(v) for v in r) + " |" for r in rows]
    return "\n".join(lines)


def verdict_table(verdicts) -> str:
    """The verdict table: criterion, value, threshold, rule, status, detail (one row per
    :class:`~shoulder_ctrl.criteria.Verdict`; a number that could not be computed reads "n/a")."""
    def num(x):
        return "n/a" if x is None or not np.isfinite(x) else f"{x:.4g}"
    return markdown_table(["criterion", "value", "threshold", "rule", "status", "detail"],
                          [[v.name, num(v.value), num(v.threshold), v.rule, v.status, v.detail] for v in verdicts])
