"""MkDocs hook: the results tables rendered from the committed benchmark records at build time.

A page holds a line ``<!-- study-cells-table: results/A.json results/B.json -->`` (paths relative to
``docs/``); this hook replaces it with the table ``tests/benchmarks/study_cells.py --table-from``
prints for those results files (``--out`` writes them). The figures on the page are therefore
the records' own, never copied by hand: re-running the benchmark with ``--out`` into the file and
rebuilding the site is how the page changes.
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
DOCS = REPO / "docs"
STUDY_TABLE = re.compile(r"^<!-- study-cells-table: (.+?) -->$", re.M)


def render_study_table(paths: list[str]) -> str:
    """The study benchmark's table of the results files ``paths`` (relative to ``docs/``)."""
    if str(REPO) not in sys.path:
        sys.path.insert(0, str(REPO))
    from tests.benchmarks.study_cells import load_results, summary_table

    return summary_table(load_results([DOCS / path for path in paths]))


def on_page_markdown(markdown: str, page, config, files) -> str:  # noqa: ANN001 - MkDocs' hook signature
    """Replace each table marker of the page with the table of its records."""
    return STUDY_TABLE.sub(lambda found: render_study_table(found.group(1).split()), markdown)
