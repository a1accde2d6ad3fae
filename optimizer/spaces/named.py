"""Registry of the named design spaces: ``get_space("airplane5")``.

Use it wherever a space is chosen by name (the CLI's ``--space``, a run's stored
configuration), so that a run records a name and gets the same space back on resume.
"""

from __future__ import annotations

from collections.abc import Callable

from optimizer.spaces.airplane import airplane3, airplane5
from optimizer.spaces.design_space import DesignSpace
from optimizer.spaces.gripper import gripper4

SPACES: dict[str, Callable[[], DesignSpace]] = {
    "airplane5": airplane5,
    "airplane3": airplane3,
    "gripper4": gripper4,
}


def available_spaces() -> list[str]:
    """Names :func:`get_space` knows, sorted."""
    return sorted(SPACES)


def get_space(name: str) -> DesignSpace:
    """The design space called ``name``; ``ValueError`` naming the known spaces otherwise."""
    try:
        factory = SPACES[name]
    except KeyError:
        raise ValueError(
            f"unknown design space {name!r}; known spaces: {', '.join(available_spaces())}"
        ) from None
    return factory()
