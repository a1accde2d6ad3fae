"""Skills from other packages: the ``paperbot.skills`` entry points, checked like the built-in skills.

A lab adds a node a tree file may use without editing this package: its package declares an
entry point whose name is the XML tag and whose object is the skill class::

    [project.entry-points."paperbot.skills"]
    LogPose = "paperbot_dryrun:LogPose"

Each class must be a :class:`skills.base.Skill` (so it is a py_trees behaviour with ports and the
run context) and may serve only known tasks. Anything wrong is one line naming the package and
the entry point (:class:`SkillPluginError`), raised before a tree using it is built.
"""

from __future__ import annotations

from importlib import metadata

from cell.tasks import TASKS
from skills.base import Skill

ENTRY_POINT_GROUP = "paperbot.skills"
"""The entry-point group through which other packages add skills."""


class SkillPluginError(ValueError):
    """A plug-in skill that cannot be used; the message is one line."""


def _origin(entry_point: metadata.EntryPoint) -> str:
    package = entry_point.dist.name if entry_point.dist is not None else "an unknown package"
    return f"plug-in {package}, entry point {entry_point.name!r} ({ENTRY_POINT_GROUP})"


def plugin_skills(taken: set[str] | frozenset[str] = frozenset()) -> dict[str, type[Skill]]:
    """Every installed plug-in skill by tag, loaded and checked; ``taken`` are the tags already in use."""
    found: dict[str, type[Skill]] = {}
    origins: dict[str, str] = {}
    for entry_point in metadata.entry_points(group=ENTRY_POINT_GROUP):
        origin = _origin(entry_point)
        tag = entry_point.name
        if not tag.isidentifier():
            raise SkillPluginError(f"{origin}: the tag {tag!r} is not an XML element name for a tree file")
        if tag in taken:
            raise SkillPluginError(f"{origin}: the tag {tag!r} is already a built-in node")
        if tag in found:
            raise SkillPluginError(f"{origin}: the tag {tag!r} is also offered by {origins[tag]}")
        try:
            node_class = entry_point.load()
        except Exception as exc:  # noqa: BLE001 - any failure of a third-party import is its own one line
            raise SkillPluginError(f"{origin}: cannot be loaded: {type(exc).__name__}: {exc}") from None
        if not (isinstance(node_class, type) and issubclass(node_class, Skill)):
            raise SkillPluginError(f"{origin}: {node_class!r} is not a subclass of skills.base.Skill")
        unknown = sorted(set(getattr(node_class, "TASKS", ())) - set(TASKS))
        if unknown:
            raise SkillPluginError(
                f"{origin}: TASKS names unknown tasks {', '.join(unknown)} (known: {', '.join(TASKS)})"
            )
        found[tag], origins[tag] = node_class, origin
    return found
