"""The algorithms ``experiment.run`` drives, one generation at a time (``algo=`` picks one).

* :mod:`.algorithm`: :class:`Algorithm` (the interface), :class:`RunContext` (lanes, counters),
  the settings every algorithm shares (``evolution``) and :class:`TreeLoop` (GP-DQN's
  (mu + lambda) loop of Q-trees, shared by its siblings).
* ``algo=gpdqn``: :class:`~gp_torchrl.algorithms.gpdqn.GPDQN` (:mod:`.gpdqn`), DQN-trained trees;
  its batched training: :mod:`.dqn_training`.
* ``algo=treegp``: :class:`~gp_torchrl.algorithms.treegp.TreeGP` (:mod:`.treegp`).
* ``algo=lineargp``: :class:`~gp_torchrl.algorithms.lineargp.LinearGP` (:mod:`.lineargp`).
* ``algo=distill``: :class:`~gp_torchrl.algorithms.distill.Distill` (:mod:`.distill`).
* ``algo=pg``: :class:`~gp_torchrl.algorithms.pg.PG` (:mod:`.pg`), policy-gradient-trained trees.
* Shared steps: :mod:`.reevaluation` (Videau et al.'s re-evaluation loop, Tree GP and Linear GP)
  and :mod:`.constant_search` (the paired search on the fittest individuals' constants).

:data:`ALGORITHMS` is the one registry: ``algo.name`` -> the class, whose ``schema`` is its
``algo`` node (and, in ``schema.top_groups``, the top-level groups only it reads). Adding an
algorithm: one module here (the class, its schema, its ``check_run``), one line below, and one
YAML file ``conf/algo/<name>.yaml`` (docs/design.md).
"""

from gp_torchrl.algorithms.algorithm import Algorithm
from gp_torchrl.algorithms.distill import Distill
from gp_torchrl.algorithms.gpdqn import GPDQN
from gp_torchrl.algorithms.lineargp import LinearGP
from gp_torchrl.algorithms.pg import PG
from gp_torchrl.algorithms.treegp import TreeGP

ALGORITHMS: dict[str, type[Algorithm]] = {cls.name: cls for cls in (GPDQN, TreeGP, LinearGP,
                                                                    Distill, PG)}

__all__ = ["ALGORITHMS", "PG", "Algorithm", "Distill", "GPDQN", "LinearGP", "TreeGP"]
