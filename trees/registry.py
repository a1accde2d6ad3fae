"""The cell's own nodes a tree file may use, by XML tag, and the task trees shipped with the package.

Other packages add skills through entry points (:mod:`skills.plugins`). The loader (:mod:`trees.loader`) adds BT.CPP's built-ins (:mod:`trees.builtins`) and binds the
run context into every node; without a context (``paperbot tree check`` / ``show``) the nodes
are built offline and touch no device.
"""

from __future__ import annotations

from pathlib import Path

from cell.tasks import TASKS
from skills import SKILLS
from skills.plugins import plugin_skills
from trees.builtins import BUILTIN_NODES

TASK_TREES: dict[str, Path] = {name: task.tree_file for name, task in TASKS.items()}
"""Each task's packaged tree file (:attr:`cell.tasks.Task.tree_file`), by task name."""


def skill_nodes() -> dict[str, type]:
    """The cell's skills by tag, with the installed plug-ins' (``paperbot.skills``, :mod:`skills.plugins`).

    A skill may not shadow a BT.CPP built-in; a plug-in may shadow neither (a bad plug-in raises
    :class:`~skills.plugins.SkillPluginError`, one line naming its package and entry point).
    """
    clash = sorted(set(BUILTIN_NODES) & set(SKILLS))
    if clash:
        raise RuntimeError(f"skills shadow BT.CPP built-in nodes: {clash}")
    return {**SKILLS, **plugin_skills(taken=set(BUILTIN_NODES) | set(SKILLS))}


def resolve_tree_file(task_or_path: str | Path) -> Path:
    """``"airplane"`` -> the packaged tree; otherwise an existing XML file path."""
    if str(task_or_path) in TASK_TREES:
        return TASK_TREES[str(task_or_path)]
    path = Path(task_or_path)
    if not path.is_file():
        known = ", ".join(sorted(TASK_TREES))
        raise FileNotFoundError(f"{path}: no such tree file (tasks: {known}, or the path of a .xml tree)")
    return path
