"""Rendering results: the only place that draws figures or writes Markdown.

Computation modules return immutable result objects; the modules here turn them into files:

* :mod:`.writers`: atomic text / JSON / CSV writers (mode 0644, never half-written);
* :mod:`.figures`: the matplotlib figure factory and PNG writer;
* :mod:`.markdown`: Markdown tables;
* :mod:`.index`: :class:`StageReport` and the summary page ``index.md`` with ``summary.json``;
* one module per stage (its page and figures), e.g. ``report.timing``.
"""

from .figures import new_figure, save_figure
from .index import StageReport, write_report
from .markdown import markdown_table
from .writers import FILE_MODE, to_jsonable, write_csv, write_json, write_text

__all__ = ["new_figure", "save_figure", "StageReport", "write_report", "markdown_table", "FILE_MODE",
           "to_jsonable", "write_csv", "write_json", "write_text"]
