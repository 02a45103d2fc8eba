"""GP trees: the representation, its batched torch module, variation and export.

* :mod:`.primitives`: the primitive sets (torch kernels' semantics, the protected operators).
* :mod:`.program`: compilation of a population's trees into one level-wise program (the
  (height, primitive) groups of a value buffer) and its forward and reverse sweep.
* :mod:`.forest`: :class:`~gp_torchrl.trees.forest.Forest`, that program as one batched,
  differentiable ``nn.Module`` (reverse sweep, compiled evaluator, state dict).
* :mod:`.trees`: :class:`~gp_torchrl.trees.trees.TreeGenome`, trees behind the Genome protocol.
* :mod:`.evolution`: DEAP toolboxes, variation and NSGA-II selection of tree individuals.
* :mod:`.population`: a population as one Forest (random forests, per-individual losses).
* :mod:`.export`: strings, the safe parser, sympy formulas and JSON files of trees.
"""
