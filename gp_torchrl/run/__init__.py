"""One run from a config to its files, and reports over run folders.

* :mod:`.config`: the one schema of the run config (every key's type, bounds, default, doc).
* :mod:`.experiment`: ``run(cfg, out_dir)``, the generation loop, logging and output files.
* :mod:`.checkpoint`: ``checkpoint.json`` written and read back (strict JSON, content hash).
* :mod:`.reporting`: learning curves, Pareto fronts, the results table and formulas.
"""
