"""MkDocs hook: the results tables rendered from the committed benchmark records at build time.

Two markers, each on a line of its own, paths relative to ``docs/``:

- ``<!-- study-cells-table: results/A.json results/B.json -->``: the table
  ``tests/benchmarks/study_cells.py --table-from`` prints for those results files (its ``--out``
  writes them);
- ``<!-- bench-table: SUITE results/DIR/curves.json -->``: the ``table.md`` that ``paperbot bench
  --suite SUITE --out results/DIR`` writes, made again from the ``curves.json`` it wrote beside it
  (every run's record and the command). Several ``curves.json`` files make one table of all their
  runs, under all their commands (strategies benched apart, compared in one table).

The figures on a page are therefore the records' own, never copied by hand: re-running the
benchmark into the file and rebuilding the site is how the page changes.
"""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
DOCS = REPO / "docs"
STUDY_TABLE = re.compile(r"^<!-- study-cells-table: (.+?) -->$", re.M)
BENCH_TABLE = re.compile(r"^<!-- bench-table: (\w+) (\S+(?: \S+)*) -->$", re.M)


def _importable() -> None:
    if str(REPO) not in sys.path:
        sys.path.insert(0, str(REPO))


def render_study_table(paths: list[str]) -> str:
    """The study benchmark's table of the results files ``paths`` (relative to ``docs/``)."""
    _importable()
    from tests.benchmarks.study_cells import load_results, summary_table

    return summary_table(load_results([DOCS / path for path in paths]))


def render_bench_table(suite: str, *paths: str) -> str:
    """The ``table.md`` of a ``paperbot bench`` of ``suite``, from the ``curves.json`` at ``paths`` (relative to ``docs/``).

    With one file, exactly the table the bench wrote; with several, one table of all their runs,
    headed by each file's command (a run in two files is the same record twice: refused).
    """
    _importable()
    from cell.runtime.bench import get_suite

    records = [json.loads((DOCS / path).read_text()) for path in paths]
    runs = [run for curves in records for run in curves["runs"]]
    keys = [(run["optimizer"], run["space"], run["seed"], run.get("confirm", 0)) for run in runs]
    if len(set(keys)) != len(keys):
        raise ValueError(f"bench-table {' '.join(paths)}: a run is in more than one of these records")
    chosen = get_suite(suite)
    placeholder = "\x00"
    table = chosen.format_table(chosen.summarise(runs), placeholder).strip()
    commands = " and ".join(f"`{curves['command']}`" for curves in records)
    return table.replace(f"`{placeholder}`", commands, 1)


def on_page_markdown(markdown: str, page, config, files) -> str:  # noqa: ANN001 - MkDocs' hook signature
    """Replace each table marker of the page with the table of its records."""
    markdown = STUDY_TABLE.sub(lambda found: render_study_table(found.group(1).split()), markdown)
    return BENCH_TABLE.sub(
        lambda found: render_bench_table(found.group(1), *found.group(2).split()), markdown
    )
