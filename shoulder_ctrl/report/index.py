"""The report folder's summary page (``index.md``) and ``summary.json``."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from .writers import write_json, write_text


@dataclass(frozen=True)
class StageReport:
    """What one stage of the main job contributes to the report folder.

    Attributes
    ----------
    name : str
        Key of the stage in ``summary.json`` (e.g. ``"analysis"``).
    title : str
        Section heading on the summary page.
    summary : dict
        JSON-able figures of the stage.
    markdown : str
        The section's body (tables, links to figures relative to the report folder).
    success : bool
    """

    name: str
    title: str
    summary: dict
    markdown: str
    success: bool = True
    files: tuple = field(default_factory=tuple)


def write_report(out_dir: Path, title: str, stages: list[StageReport], preamble: str = "") -> Path:
    """Write ``index.md`` and ``summary.json`` for the given stages into ``out_dir``."""
    out_dir = Path(out_dir)
    parts = [f"# {title}", ""]
    if preamble:
        parts += [preamble, ""]
    parts += ["| stage | status |", "|---|---|"]
    parts += [f"| {s.title} | {'ok' if s.success else 'FAILED'} |" for s in stages]
    for s in stages:
        parts += ["", f"## {s.title}", "", s.markdown]
    write_text(out_dir / "index.md", "\n".join(parts) + "\n")
    summary = {s.name: dict(s.summary, success=s.success) for s in stages}
    summary["success"] = all(s.success for s in stages)
    write_json(out_dir / "summary.json", summary)
    return out_dir / "index.md"
