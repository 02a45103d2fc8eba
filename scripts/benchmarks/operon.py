"""The pyoperon adapter of the forest benchmark: Operon's tree evaluator (C++) on trees of the
lengths of ours (``pip install pyoperon``, the ``bench`` extra; without it the comparison is
skipped)."""

from __future__ import annotations

import numpy as np


def pyoperon_setup(tree_lengths: list[int], obs: np.ndarray, seed: int):
    """pyoperon trees of the same lengths as ours (add, sub, mul, div, sin) over the same rows.

    Returns ``(run, node_count, note)``; ``run`` is None when pyoperon cannot do it.
    """
    try:
        import pyoperon as op
    except ImportError as e:
        return None, 0, f"pyoperon not importable ({e}); comparison skipped"
    try:
        x = np.asfortranarray(obs.astype(np.float32))
        ds = op.Dataset(x)
        problem = op.Problem(ds)
        config = 0
        for t in ("Add", "Sub", "Mul", "Div", "Sin", "Constant", "Variable"):
            config |= int(getattr(op.NodeType, t))
        problem.ConfigurePrimitiveSet(config)
        inputs = [v.Hash for v in sorted(ds.Variables, key=lambda v: v.Index)]
        pset = problem.PrimitiveSet  # keep a reference: the creator does not
        creator = op.BalancedTreeCreator(pset, inputs, 0.0)
        coeffs = op.NormalCoefficientInitializer()
        coeffs.ParameterizeDistribution(0.0, 1.0)
        rng = op.RandomGenerator(seed)
        trees = []
        for n in tree_lengths:
            t = creator(rng, n, 1, 1000)
            coeffs(rng, t)
            trees.append(t)
        rows = x.shape[0]
        rng_rows = op.Range(0, rows)
        result = np.zeros(len(trees) * rows, dtype=np.float32)

        keep = (x, problem, pset, creator)  # pyoperon holds raw references to these

        def run(keep=keep):
            op.EvaluateTrees(trees, ds, rng_rows, result, 1)

        run()
        finite = float(np.isfinite(result).mean())
        n_nodes = sum(t.Length for t in trees)
        version = str(getattr(op, "Version", lambda: "?")()).strip().splitlines()[0]
        note = (
            f"pyoperon ({version}): EvaluateTrees, nthread=1, "
            f"{len(trees)} BalancedTreeCreator trees with our trees' lengths (mean "
            f"{n_nodes / len(trees):.1f} nodes; add/sub/mul/div/sin, weighted variables), "
            f"{rows} rows, {finite:.1%} finite outputs"
        )
        return run, n_nodes, note
    except Exception as e:  # an API mismatch is a skipped comparison, not a failure
        return None, 0, f"pyoperon API unusable ({type(e).__name__}: {e}); comparison skipped"


