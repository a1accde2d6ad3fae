"""Reading a tree file: its XML elements, each with the line it starts on.

The validator (:mod:`trees.validator`) reports every problem at its ``file:line``, and
ElementTree does not keep line numbers, so the file is parsed here with expat driving an
ElementTree builder: the result is an ordinary :class:`xml.etree.ElementTree.Element` tree (the
form py_trees' parser builds from, :mod:`trees.py_trees_build`) plus the line of each element.
The file is read once; everything later (validation, inferring the cell a tree needs, building
it) works on this one :class:`TreeDocument`.

Two things are refused while reading, as a :class:`~trees.errors.TreeError` at their line:
nesting deeper than :data:`MAX_TREE_DEPTH`, and a DOCTYPE (whose entities could pull other files
or expand without bound). Malformed XML is refused with expat's reason and column.
"""

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from xml.parsers import expat

from trees.errors import TreeError

MAX_TREE_DEPTH = 200
"""Deeper nesting is refused when the file is read (py_trees builds and ticks trees recursively)."""


@dataclass(frozen=True)
class TreeDocument:
    """A parsed tree file and the line on which each of its elements starts."""

    path: str
    root: ET.Element
    lines: dict[ET.Element, int]

    def line(self, element: ET.Element) -> int:
        """The line *element* starts on (1 for an element not of this document)."""
        return self.lines.get(element, 1)

    def error(self, element: ET.Element | None, message: str) -> TreeError:
        """A problem at *element*'s line (line 1, the whole file, for None)."""
        return TreeError(self.path, 1 if element is None else self.line(element), message)


def read_tree_document(path: str) -> TreeDocument:
    """Read and parse *path* with expat, recording each element's line (ElementTree does not keep them).

    Raises:
        TreeError: the file cannot be read, is not well-formed XML, declares an unknown encoding,
            has a DOCTYPE, or nests deeper than :data:`MAX_TREE_DEPTH`.
    """
    try:
        with open(path, "rb") as handle:
            data = handle.read()
    except OSError as exc:
        raise TreeError(path, 1, f"cannot read the tree file: {exc.strerror or exc}") from exc
    builder = ET.TreeBuilder()
    lines: dict[ET.Element, int] = {}
    parser = expat.ParserCreate()
    parser.buffer_text = True
    depth = [0]

    def start(tag: str, attributes: dict[str, str]) -> None:
        depth[0] += 1
        if depth[0] > MAX_TREE_DEPTH:
            raise TreeError(
                path, parser.CurrentLineNumber, f"elements nested deeper than {MAX_TREE_DEPTH} levels"
            )
        lines[builder.start(tag, attributes)] = parser.CurrentLineNumber

    def end(tag: str) -> None:
        depth[0] -= 1
        builder.end(tag)

    def doctype(name: str, *_args: object) -> None:
        raise TreeError(
            path, parser.CurrentLineNumber, "a DOCTYPE (and its entities) is not allowed in a tree file"
        )

    parser.StartElementHandler = start
    parser.EndElementHandler = end
    parser.CharacterDataHandler = builder.data
    parser.StartDoctypeDeclHandler = doctype
    try:
        parser.Parse(data, True)
    except expat.ExpatError as exc:
        reason = expat.ErrorString(exc.code)
        raise TreeError(path, exc.lineno, f"malformed XML: {reason} (column {exc.offset + 1})") from exc
    except LookupError as exc:  # expat asks Python for the declared encoding, which may not exist
        raise TreeError(
            path, 1, f"the XML declaration names an encoding Python does not know: {exc}"
        ) from exc
    return TreeDocument(path=path, root=builder.close(), lines=lines)
