"""Linear GP's names as they were before the split: the code lives in :mod:`gp_torchrl.linear`
(program, mutation, reference, batch, export, algorithm); this module re-exports its public API
(its ``__all__``, listed once there) so that ``from gp_torchrl.lineargp import ...`` keeps working.
"""

from gp_torchrl.linear import *  # noqa: F403
from gp_torchrl.linear import __all__  # noqa: F401
