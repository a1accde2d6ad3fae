"""The documentation site against the code: commands that parse, a CLI reference that covers the parser.

Every ``paperbot`` command line shown in a code block of README.md or of a page under ``docs/``
must parse with the real argument parser (:func:`cell.runtime.cli.build_parser`), so that a page
showing an option that does not exist, or a value of the wrong type, fails here. The rule that
picks and reads those lines:

- a line of a fenced code block is a command line when, after an optional ``$ `` prompt and an
  optional ``nohup``, it starts with ``paperbot``; blocks marked ```` ```text ```` are usage
  synopses or output (``paperbot run {airplane|gripper|TREE.xml} [--cell ...]``), not commands,
  and are left out. Also a command line: a line outside code blocks that is one inline code span holding a
  command (`` `paperbot bench ...` ``, as the results pages give each table's command);
- the command ends at a shell comment (`` #``) or operator (``|``, ``&``, ``;``, ``>``, ``2>``);
  the rest is split as a shell would (:func:`shlex.split`);
- a placeholder, a word in capitals, digits and underscores with an optional file extension
  (``RUN_DIR``, ``N``, ``TREE.xml``, ``CELL.yaml``), is replaced by ``1``, which every argument
  here accepts (a path, a name, a count, a rate);
- ``--help`` lines must exit 0; every other line must parse.

The CLI reference page is rendered by the MkDocs hook ``docs/hooks/cli_reference.py``; its
render function must name every command and subcommand of the parser and every option of each.
"""

from __future__ import annotations

import argparse
import importlib.util
import re
import shlex
from pathlib import Path

import pytest

from cell.runtime.cli import build_parser
from cell.runtime.status import STATUS_KEYS

REPO = Path(__file__).resolve().parents[1]
PAGES = sorted([REPO / "README.md", *(REPO / "docs").rglob("*.md")])
_PROMPT = re.compile(r"^(?:\$ )?(?:nohup )?(paperbot(?: .*)?)$")
_INLINE = re.compile(r"^`(paperbot [^`]*)`$")
_END = re.compile(r"\s(?:#|\||&|;|\d*>)")
_PLACEHOLDER = re.compile(r"^[A-Z][A-Z0-9_]*(?:\.[a-z]+)?$")


def code_blocks(text: str) -> list[tuple[str, list[str]]]:
    """The fenced code blocks of ``text``, indented ones (in a list or a note) included: (language, lines)."""
    found = re.findall(r"^( *)```(\w*)\n(.*?)^\1```", text, flags=re.S | re.M)
    return [(lang, [line.removeprefix(indent) for line in body.splitlines()]) for indent, lang, body in found]


def command_lines() -> list[tuple[str, str]]:
    """(``page:line``, command) for every paperbot command line of the pages, by the module's rule."""
    commands = []
    for page in PAGES:
        for lang, lines in code_blocks(page.read_text()):
            if lang == "text":
                continue
            for line in lines:
                match = _PROMPT.match(line.strip())
                if match:
                    commands.append((f"{page.relative_to(REPO)}: {line.strip()}", match.group(1)))
        for line in page.read_text().splitlines():
            if (match := _INLINE.match(line.strip())) and "```" not in line:
                commands.append((f"{page.relative_to(REPO)}: {line.strip()}", match.group(1)))
    return commands


def arguments(command: str) -> list[str]:
    """The command's arguments after ``paperbot``, cut at a comment or an operator, placeholders filled in."""
    end = _END.search(command)
    words = shlex.split(command[: end.start()] if end else command)[1:]
    return ["1" if _PLACEHOLDER.match(word) else word for word in words]


COMMANDS = command_lines()


def test_the_pages_show_commands_to_check():
    assert len(COMMANDS) >= 40, COMMANDS
    shown = {words[0] for _, command in COMMANDS if (words := arguments(command))}
    assert {"run", "resume", "status", "log", "report", "tree", "cell", "emulate", "bench"} <= shown


@pytest.mark.parametrize(("where", "command"), COMMANDS, ids=[where for where, _ in COMMANDS])
def test_every_command_in_the_docs_parses(where, command, capsys):
    args = arguments(command)
    try:
        build_parser().parse_args(args)
    except SystemExit as exc:
        if "--help" in args or "-h" in args:
            assert exc.code == 0
            return
        raise AssertionError(f"{where}\n{capsys.readouterr().err}") from None


def test_the_rule_catches_a_wrong_option_and_a_wrong_value():
    for bad in (
        "paperbot run airplane --trails 5",
        "paperbot log RUN_DIR --trial two",
        "paperbot tree TREE.xml",
    ):
        with pytest.raises(SystemExit):
            build_parser().parse_args(arguments(bad))
    assert arguments("$ paperbot log RUN_DIR --trial N | grep x  # y"[2:]) == ["log", "1", "--trial", "1"]


def _hook():
    spec = importlib.util.spec_from_file_location(
        "cli_reference", REPO / "docs" / "hooks" / "cli_reference.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _subcommands(
    parser: argparse.ArgumentParser, prog: str = "paperbot"
) -> dict[str, argparse.ArgumentParser]:
    """Every command that runs something, ``paperbot tree check`` -> its parser, found independently of the hook."""
    subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    if not subs:
        return {prog: parser}
    found = {}
    for name, child in subs[0].choices.items():
        found.update(_subcommands(child, f"{prog} {name}"))
    return found


def test_the_cli_reference_names_every_command_and_option():
    hook = _hook()
    page = hook.render()
    commands = _subcommands(build_parser())
    assert len(commands) >= 12
    for prog, parser in commands.items():
        section = page.split(f"## {prog}\n", 1)
        assert len(section) == 2, f"{prog} has no section in the CLI reference"
        own = section[1].split("\n## ", 1)[0]
        for action in parser._actions:
            for option in action.option_strings:
                if option not in ("-h", "--help"):
                    assert f"`{option}" in own, f"{prog}: {option} is not in its section"
    page_source = (REPO / "docs" / "cli.md").read_text()
    assert hook.MARKER in page_source
    assert hook.on_page_markdown(page_source, None, None, None).count("\n## paperbot ") == len(commands)


def test_the_api_page_shows_sphinx_roles_as_code():
    hook = _hook()
    rendered = hook.on_page_content(
        "the :meth:<code>~optimizer.spaces.design_space.DesignSpace.validate</code> of :class:<code>DesignSpace</code>",
        None,
        None,
        None,
    )
    assert rendered == "the <code>validate</code> of <code>DesignSpace</code>"


def test_the_interfaces_page_gets_both_schemas_and_every_status_key():
    hook = _hook()
    source = (REPO / "docs" / "architecture" / "interfaces.md").read_text()
    rendered = hook.on_page_markdown(source, None, None, None)
    assert hook.SQLITE_MARKER not in rendered and hook.STUDY_MARKER not in rendered
    assert "CREATE TABLE IF NOT EXISTS trials" in rendered and "CREATE TABLE paperbot_study" in rendered
    for key in STATUS_KEYS:
        assert f'"{key}"' in source or f"`{key}`" in source, f"status key {key} is not on the interfaces page"


def test_the_readme_links_into_the_docs_resolve():
    readme = (REPO / "README.md").read_text()
    links = re.findall(r"\]\(((?:docs/|LICENSE)[^)#]*)(?:#[^)]*)?\)", readme)
    assert len(links) >= 10
    for link in links:
        assert (REPO / link).exists(), link


def test_the_cell_file_of_the_cells_page_and_its_error_are_what_cell_check_says(tmp_path, capsys):
    from cell.runtime.cli import main

    page = (REPO / "docs" / "cells.md").read_text()
    yaml = next(lines for lang, lines in code_blocks(page) if lang == "yaml")
    path = tmp_path / "lab.yaml"
    path.write_text("\n".join(yaml) + "\n")
    assert main(["cell", "check", str(path)]) == 0
    path.write_text("\n".join(yaml).replace("{type: sim_feeder}", "{type: laser_feeder}") + "\n")
    capsys.readouterr()
    assert main(["cell", "check", str(path)]) == 2
    shown = re.search(r"`(lab\.yaml:\d+: devices\.feeder: [^`]*)`", page).group(1)
    assert capsys.readouterr().err.strip() == f"paperbot: {path}{shown.removeprefix('lab.yaml')}"


def test_every_file_the_pages_name_exists():
    """A path of the repository in backticks (`cell/devices/safety.py`, `tests/benchmarks/`) names a file that is there."""
    named = 0
    for page in PAGES:
        for path in re.findall(
            r"`((?:cell|skills|trees|optimizer|tests|docs|\.ci)/[\w./-]*)`", page.read_text()
        ):
            named += 1
            assert (REPO / path.rstrip("/")).exists(), (
                f"{page.relative_to(REPO)} names {path}, which is not there"
            )
    assert named >= 50


def _bench_tables_hook():
    spec = importlib.util.spec_from_file_location("bench_tables", REPO / "docs" / "hooks" / "bench_tables.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_a_bench_table_marker_is_the_table_the_bench_wrote_made_again_from_its_records(tmp_path, monkeypatch):
    from cell.runtime.bench import bench

    out = tmp_path / "results" / "tiny"
    bench(
        ["random", "grid"],
        ["airplane5"],
        [0, 1],
        trials=4,
        workers=1,
        out_dir=out,
        command="paperbot bench (tiny)",
    )
    hook = _bench_tables_hook()
    monkeypatch.setattr(hook, "DOCS", tmp_path)
    page = "Before.\n\n<!-- bench-table: cell results/tiny/curves.json -->\n\nAfter.\n"
    rendered = hook.on_page_markdown(page, None, None, None)
    assert rendered == f"Before.\n\n{(out / 'table.md').read_text().strip()}\n\nAfter.\n"
    assert "| airplane5 | grid | 2 |" in rendered


def test_a_bench_table_of_two_records_is_the_table_of_both_benches_runs_under_both_commands(
    tmp_path, monkeypatch
):
    from cell.runtime.bench import bench

    for name, strategy in (("a", "random"), ("b", "grid")):
        bench(
            [strategy],
            ["airplane5"],
            [0],
            trials=3,
            workers=1,
            out_dir=tmp_path / "results" / name,
            command=name,
        )
    bench(
        ["random", "grid"], ["airplane5"], [0], trials=3, workers=1, out_dir=tmp_path / "both", command="both"
    )
    hook = _bench_tables_hook()
    monkeypatch.setattr(hook, "DOCS", tmp_path)
    rendered = hook.on_page_markdown(
        "<!-- bench-table: cell results/a/curves.json results/b/curves.json -->", 0, 0, 0
    )
    together = (tmp_path / "both" / "table.md").read_text().strip()

    def figures(table: str) -> list[str]:  # the rows less their last column, the measured think time
        return [line.rsplit(" | ", 1)[0] for line in table.split("\n")[1:]]

    assert rendered.startswith("`a` and `b`\n") and figures(rendered) == figures(together)
    with pytest.raises(ValueError, match="more than one"):
        hook.on_page_markdown(
            "<!-- bench-table: cell results/a/curves.json results/a/curves.json -->", 0, 0, 0
        )


def test_every_table_marker_in_the_docs_names_committed_records_and_renders():
    hook = _bench_tables_hook()
    markers = 0
    for page in sorted((REPO / "docs").rglob("*.md")):
        text = page.read_text()
        for found in [*hook.STUDY_TABLE.finditer(text), *hook.BENCH_TABLE.finditer(text)]:
            markers += 1
            paths = (found.group(1) if found.re is hook.STUDY_TABLE else found.group(2)).split()
            for path in paths:
                assert (REPO / "docs" / path).is_file(), f"{page.name}: {path} is not committed"
        rendered = hook.on_page_markdown(text, None, None, None)
        assert "<!-- study-cells-table" not in rendered and "<!-- bench-table" not in rendered
        for table_line in (line for line in rendered.splitlines() if line.startswith("| ")):
            assert "nan" not in table_line.split(" | "), f"{page.name}: {table_line}"
    assert markers >= 1  # the study page's table at least


#: the site's preview command, as docs/index.md shows it (its comment gives the address)
SERVE_LINE = re.compile(r"^mkdocs serve\s+# (http://[\d.]+:\d+), rebuilt on every edit$")


@pytest.mark.netns
@pytest.mark.slow(seconds=30)
def test_mkdocs_serve_serves_the_site_at_the_address_the_index_and_readme_give(tmp_path):
    """``mkdocs serve`` from the repository root, as the index page's block and the README say, serves the site there.

    In a network namespace of the test's own, so that the pages' 127.0.0.1:8000 is nobody else's.
    """
    import signal
    import subprocess
    import sys
    import urllib.error
    import urllib.request

    from tests.helpers import WAIT_S, killed_if_left, unavailable, wait_until
    from tests.network_namespace import private_network

    index = (REPO / "docs" / "index.md").read_text()
    (url,) = [found.group(1) for line in index.splitlines() if (found := SERVE_LINE.match(line))]
    readme = " ".join((REPO / "README.md").read_text().split())
    assert f"`mkdocs serve` (at {url})" in readme, url
    mkdocs = Path(sys.executable).parent / "mkdocs"
    if not mkdocs.exists():
        unavailable("MkDocs is not installed (pip install -e '.[docs]')")

    def page(path: str) -> str | None:
        try:
            with urllib.request.urlopen(url + path, timeout=10) as answer:
                return answer.read().decode()
        except (urllib.error.URLError, ConnectionError):
            return None

    log = tmp_path / "serve.log"
    with private_network(), log.open("w") as sink:
        serving = subprocess.Popen([mkdocs, "serve"], cwd=REPO, stdout=sink, stderr=subprocess.STDOUT)
        with killed_if_left(serving):
            try:
                home = wait_until(lambda: page("/") or serving.poll() is not None, "the site to be served")
                assert serving.poll() is None, log.read_text()
                assert "<title>PaperBot cell controller</title>" in home, home[:500]
                started = page("/getting-started/")
                assert started is not None and "Getting started" in started, log.read_text()
            finally:
                serving.send_signal(signal.SIGINT)  # as Ctrl-C: it removes its temporary build
                serving.wait(timeout=WAIT_S)
