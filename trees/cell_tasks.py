"""Which cells can run a tree: the tasks its skills serve.

A skill class may say which task's cell it needs in its ``TASKS`` class attribute (``Fold``:
the airplane cell; ``Cut``: the gripper cell); a skill that says nothing, or names every task
(bookkeeping such as ``ProposeDesign``), runs on any cell. A tree can run on a cell only if
every skill in it can, so a tree mixing skills of different cells runs on none: the loader
reports that as a problem at the first clashing skill (:func:`task_problems`), and ``paperbot
run`` infers from :func:`able_tasks` which task a tree file of any name runs.
"""

import xml.etree.ElementTree as ET
from collections.abc import Mapping, Sequence

from cell.tasks import TASKS
from trees.errors import TreeError
from trees.xml_source import TreeDocument

EVERY_TASK = frozenset(TASKS)
"""The tasks of the cells this package drives (:data:`cell.tasks.TASKS`); a skill serving all of them
constrains nothing."""

SkillUse = tuple[ET.Element, frozenset[str]]
"""A skill element of a tree, with the tasks its class serves."""


def skill_uses(document: TreeDocument, registry: Mapping[str, type]) -> list[SkillUse]:
    """Each skill element of the document with the tasks it serves, where it serves not all of them."""
    found = []
    for element in document.root.iter():
        node_class = registry.get(element.tag)
        tasks = getattr(node_class, "TASKS", None)
        if tasks is not None and tasks != EVERY_TASK:
            found.append((element, frozenset(tasks)))
    return found


def able_tasks(uses: Sequence[SkillUse]) -> frozenset[str]:
    """The tasks whose cell can run every skill used (empty: none can; no skill uses: every task)."""
    tasks: frozenset[str] | None = None
    for _, needs in uses:
        tasks = needs if tasks is None else tasks & needs
    return tasks if tasks is not None else EVERY_TASK


def task_problems(document: TreeDocument, uses: Sequence[SkillUse]) -> list[TreeError]:
    """A tree mixing skills of different cells (folding and cutting, say) runs on no cell: say where."""
    if not uses or frozenset.intersection(*(tasks for _, tasks in uses)):
        return []
    first = uses[0]
    clash = next((element, tasks) for element, tasks in uses if not tasks & first[1])
    return [
        document.error(
            clash[0],
            f"<{clash[0].tag}> is a skill of the {'/'.join(sorted(clash[1]))} cell, but the tree also uses "
            f"<{first[0].tag}> (line {document.line(first[0])}), a skill of the "
            f"{'/'.join(sorted(first[1]))} cell: no cell runs both",
        )
    ]
