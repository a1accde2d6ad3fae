"""A tree file's outline: every node's name, kind and ports, read from the XML alone.

``paperbot tree show`` draws a tree as its author wrote it: each node's own name, its kind (the
XML tag: ``Sequence``, ``Timeout``, ``Cut``...) and its attributes (ports such as
``design="{design}"``, parameters such as ``msec="90000"``), with every ``<SubTree>`` expanded
in place of its reference, as BehaviorTree.CPP and the py_trees loader build it. A node's path
is its parents' names joined by dots, a ``<SubTree>`` contributing its own ``name``: the path
the tick log and :func:`trees.loader.load_tree` use. Run :func:`trees.loader.validate_tree`
(``paperbot tree check``) first; the outline assumes a valid tree.
"""

from __future__ import annotations

import shutil
import subprocess
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path


@dataclass
class OutlineNode:
    """One node: its name, path, kind, attributes (other than ``name``) and children."""

    name: str
    path: str
    kind: str
    attributes: dict[str, str] = field(default_factory=dict)
    children: list[OutlineNode] = field(default_factory=list)
    subtree: str | None = None  #: the ``<SubTree>`` (its ``name``, ``ID``) this node's tree was inserted by

    def walk(self) -> list[OutlineNode]:
        """Every node from here down, parents first."""
        out = [self]
        for child in self.children:
            out.extend(child.walk())
        return out


def tree_outline(path: str | Path) -> OutlineNode:
    """The outline of the main tree of a BT.CPP v4 file (its ``main_tree_to_execute``, else its only tree)."""
    root = ET.parse(path).getroot()
    trees = {tree.get("ID", ""): tree for tree in root.findall("BehaviorTree")}
    main = root.get("main_tree_to_execute") or next(iter(trees))
    top = next(iter(trees[main]))
    return _outline(top, "", trees, None)


def _outline(element: ET.Element, parent: str, trees: dict[str, ET.Element], via: str | None) -> OutlineNode:
    name = element.get("name", "")
    path = f"{parent}.{name}" if parent else name
    if element.tag == "SubTree":  # the inserted tree's root takes its place, under the SubTree's name
        inserted = next(iter(trees[element.get("ID", "")]))
        remaps = [f"{k}={v}" for k, v in element.attrib.items() if k not in ("ID", "name")]
        return _outline(inserted, path, trees, f"{name} ({', '.join([element.get('ID', ''), *remaps])})")
    attributes = {k: v for k, v in element.attrib.items() if k != "name"}
    node = OutlineNode(name, path, element.tag, attributes, subtree=via)
    node.children = [_outline(child, path, trees, None) for child in element]
    return node


def render_outline(root: OutlineNode) -> str:
    """A unicode tree: each node's name, kind, and ports/parameters as ``key=value``."""
    lines: list[str] = []

    def draw(node: OutlineNode, prefix: str, connector: str, last: bool) -> None:
        text = f"{prefix}{connector}{node.name}  [{node.kind}]"
        if node.subtree:
            text += f"  <- SubTree {node.subtree}"
        if node.attributes:
            text += "  " + " ".join(f"{k}={v}" for k, v in node.attributes.items())
        lines.append(text)
        below = prefix + ("" if not connector else "    " if last else "\u2502   ")
        for i, child in enumerate(node.children):
            final = i == len(node.children) - 1
            draw(child, below, "\u2514\u2500\u2500 " if final else "\u251c\u2500\u2500 ", final)

    draw(root, "", "", True)
    return "\n".join(lines)


def to_dot(root: OutlineNode) -> str:
    """The tree as a Graphviz DOT graph, top to bottom: one box per node (name, kind, ports)."""

    def quote(text: str) -> str:
        return '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'

    lines = ["digraph tree {", "  rankdir=TB;", '  node [shape=box, fontname="Helvetica", fontsize=10];']
    ids = {id(node): f"n{k}" for k, node in enumerate(root.walk())}
    for node in root.walk():
        via = [f"SubTree {node.subtree}"] if node.subtree else []
        label = "\n".join(
            [node.name, f"[{node.kind}]", *via, *(f"{k}={v}" for k, v in node.attributes.items())]
        )
        style = ', style=filled, fillcolor="#e8eef7"' if node.children else ""
        lines.append(f"  {ids[id(node)]} [label={quote(label)}{style}];")
        for child in node.children:
            lines.append(f"  {ids[id(node)]} -> {ids[id(child)]};")
    lines.append("}")
    return "\n".join(lines) + "\n"


def write_png(root: OutlineNode, target: Path) -> None:
    """Draw the tree to ``target`` with Graphviz's ``dot``.

    Raises FileNotFoundError saying how to install Graphviz when ``dot`` is not on the PATH, and
    RuntimeError with dot's own message when it fails.
    """
    dot = shutil.which("dot")
    if dot is None:
        raise FileNotFoundError(
            "Graphviz's 'dot' is not installed (Debian/Ubuntu: apt install graphviz; macOS: brew install graphviz)"
        )
    result = subprocess.run(
        [dot, "-Tpng", "-o", str(target)], input=to_dot(root), capture_output=True, text=True, timeout=120
    )
    if result.returncode != 0:
        raise RuntimeError(f"dot failed: {result.stderr.strip() or result.returncode}")
