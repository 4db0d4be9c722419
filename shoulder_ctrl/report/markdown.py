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
