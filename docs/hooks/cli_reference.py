"""MkDocs hook: the pages that are rendered from the code at build time, so that they cannot drift.

``docs/cli.md`` holds the line ``<!-- cli-reference -->``; this hook replaces it with every command
and subcommand of :func:`cell.runtime.cli_parser.build_parser`: its usage, its description and a
table of its arguments (names, default, help text). The page therefore says what the parser says,
on every build. ``render()`` is what the hook inserts; the tests call it.

``docs/architecture/interfaces.md`` holds ``<!-- sqlite-schema -->`` and ``<!-- study-schema -->``,
replaced with the SQL the trial stores create their tables with (:mod:`optimizer.stores.sqlite`,
:mod:`optimizer.stores.postgres_schema`).

The docstrings that mkdocstrings renders on the Python API page use Sphinx's cross-reference roles
(``:meth:`~optimizer.spaces.design_space.DesignSpace.validate```); :func:`on_page_content` shows each as the
code it names (``validate``, the last part only after ``~``, as Sphinx does) instead of the raw role.
"""

from __future__ import annotations

import argparse
import html
import re
import sys
from collections import defaultdict
from pathlib import Path

MARKER = "<!-- cli-reference -->"
SQLITE_MARKER = "<!-- sqlite-schema -->"
STUDY_MARKER = "<!-- study-schema -->"
REPO = Path(__file__).resolve().parents[2]
_ROLE = re.compile(r":(?:py:)?(?:mod|func|class|meth|attr|data|exc|obj|const):<code>(~?)([^<]+)</code>")
WIDTH = 100  # usage lines wrapped at this width, whatever the terminal that builds the docs


def _importable() -> None:
    """The repository's packages importable, whether or not paperbot is installed."""
    if str(REPO) not in sys.path:
        sys.path.insert(0, str(REPO))


def _parser() -> argparse.ArgumentParser:
    """The real parser, with a handler that does nothing in place of each command's."""
    _importable()
    from cell.runtime.cli_parser import build_parser

    return build_parser(defaultdict(lambda: lambda args: 0))


def commands(parser: argparse.ArgumentParser | None = None) -> list[tuple[str, argparse.ArgumentParser, str]]:
    """Every command that runs something, as (``paperbot tree check``, its parser, its one-line help), in order."""
    parser = parser or _parser()
    found: list[tuple[str, argparse.ArgumentParser, str]] = []

    def walk(prog: str, node: argparse.ArgumentParser, summary: str) -> None:
        subs = [a for a in node._actions if isinstance(a, argparse._SubParsersAction)]
        if not subs:
            found.append((prog, node, summary))
            return
        helps = {choice.dest: choice.help or "" for choice in subs[0]._choices_actions}
        for name, child in subs[0].choices.items():
            walk(f"{prog} {name}", child, helps.get(name, ""))

    walk("paperbot", parser, parser.description or "")
    return found


def _cell(text: object) -> str:
    """Text safe inside a Markdown table cell."""
    return html.escape(str(text), quote=False).replace("|", "\\|").replace("\n", " ")


def _argument(action: argparse.Action) -> str:
    if not action.option_strings:
        return f"`{action.metavar or action.dest.upper()}`"
    if action.nargs == 0 or isinstance(action, argparse.BooleanOptionalAction):
        return ", ".join(f"`{option}`" for option in action.option_strings)
    metavar = action.metavar or action.dest.upper()
    if isinstance(metavar, tuple):
        metavar = " ".join(metavar)
    if action.nargs == "?":
        metavar = f"[{metavar}]"
    return ", ".join(f"`{option} {metavar}`" for option in action.option_strings)


def _default(action: argparse.Action) -> str:
    if not action.option_strings or action.required:
        return "required"
    if action.nargs == 0 or action.default is None or action.default is argparse.SUPPRESS:
        return ""
    if action.default is False or action.default == []:
        return ""
    return f"`{action.default}`"


def render() -> str:
    """The reference as Markdown: one section per command, its usage, description and arguments."""
    out: list[str] = []
    for prog, parser, summary in commands():
        parser.formatter_class = lambda prog: argparse.HelpFormatter(prog, width=WIDTH)
        usage = parser.format_usage().strip()
        out.append(f"## {prog}\n")
        if summary:
            summary = summary[0].upper() + summary[1:]
            out.append(_cell(summary if summary.endswith(".") else summary + ".") + "\n")
        if parser.description and parser.description != summary:
            out.append(f"{_cell(parser.description)}\n")
        out.append(f"```text\n{usage}\n```\n")
        rows = [a for a in parser._actions if not isinstance(a, argparse._HelpAction)]
        if rows:
            out.append("| argument | default | what it does |\n|---|---|---|")
            for action in rows:
                choices = f" (one of {', '.join(map(str, action.choices))})" if action.choices else ""
                out.append(
                    f"| {_argument(action)} | {_default(action)} | {_cell((action.help or '') + choices)} |"
                )
            out.append("")
    return "\n".join(out)


def render_schemas() -> dict[str, str]:
    """The stores' ``CREATE`` statements as SQL code blocks, by marker."""
    _importable()
    from optimizer.stores import postgres_schema, sqlite

    def block(sql: str) -> str:
        return "```sql\n" + sql.strip() + "\n```"

    return {SQLITE_MARKER: block(sqlite._SCHEMA), STUDY_MARKER: block(postgres_schema.SCHEMA_SQL)}


def on_page_markdown(markdown: str, page, config, files) -> str:  # noqa: ANN001 - MkDocs' hook signature
    """Put the rendered reference where the page has :data:`MARKER`, the schemas where theirs are."""
    if MARKER in markdown:
        markdown = markdown.replace(MARKER, render())
    if SQLITE_MARKER in markdown or STUDY_MARKER in markdown:
        for marker, text in render_schemas().items():
            markdown = markdown.replace(marker, text)
    return markdown


def on_page_content(html_text: str, page, config, files) -> str:  # noqa: ANN001 - MkDocs' hook signature
    """Sphinx roles of the rendered docstrings shown as the code they name."""
    return _ROLE.sub(
        lambda m: f"<code>{m.group(2).rsplit('.', 1)[-1] if m.group(1) else m.group(2)}</code>", html_text
    )
