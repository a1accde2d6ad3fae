"""Design spaces: what a design is, the named spaces of each task, and the registry of names.

:mod:`.design_space` says what a design is, :mod:`.airplane` and :mod:`.gripper` hold each task's
spaces, and :mod:`.named` picks one by name::

    from optimizer.spaces import get_space
    space = get_space("airplane5")
"""

from optimizer.spaces.design_space import Constraint, DesignError, DesignSpace
from optimizer.spaces.named import SPACES, available_spaces, get_space

__all__ = ["SPACES", "Constraint", "DesignError", "DesignSpace", "available_spaces", "get_space"]
