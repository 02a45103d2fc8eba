"""The algorithms ``experiment.run`` drives, one generation at a time (``algo=`` picks one).

* :mod:`.algorithm`: :class:`Algorithm` (the interface) and :class:`RunContext` (lanes, counters).
* ``algo=gpdqn``: :class:`~gp_torchrl.algorithms.gpdqn.GPDQN` (:mod:`.gpdqn`), DQN-trained trees.
* ``algo=treegp``: :class:`~gp_torchrl.algorithms.treegp.TreeGP` (:mod:`.treegp`).
* ``algo=lineargp``: :class:`~gp_torchrl.linear.LinearGP`, in :mod:`gp_torchrl.linear.algorithm`.
* ``algo=distill``: :class:`~gp_torchrl.algorithms.distill.Distill` (:mod:`.distill`).
* Shared steps: :mod:`.reevaluation` (Videau et al.'s re-evaluation loop, Tree GP and Linear GP)
  and :mod:`.constant_search` (the paired search on the fittest individuals' constants).
"""
