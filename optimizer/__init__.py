"""Design optimisation: design spaces, strategies behind ``ask``/``tell``, and the trial store.

This layer knows nothing of cells, skills or trees (numpy, torch and sqlite only)::

    from optimizer import DesignSpace, make_optimizer
    space = DesignSpace.box(names=["a", "b"], low=[0, 0], high=[1, 1])
    opt = make_optimizer("random", space, seed=0)
    z = opt.ask()
    opt.tell(z, 1.0)
"""

from optimizer.base import Optimizer
from optimizer.registry import available_strategies, make_optimizer
from optimizer.spaces.design_space import Constraint, DesignError, DesignSpace

__all__ = ["Constraint", "DesignError", "DesignSpace", "Optimizer", "available_strategies", "make_optimizer"]
