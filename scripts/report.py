"""Report on a sweep: `python scripts/report.py outputs/multirun/2026-01-01_12-00-00 [--out DIR]`.

Finds every run folder below the given folder (stats.csv + .hydra/config.yaml), groups the runs by
(env, algo) and writes into DIR (default: FOLDER/report): per environment a learning-curve figure
(best return against cumulative episodes, mean over seeds with a spread band) and a Pareto-front
figure (return against complexity), and report.md with the figures, a results table and each
run's best formula (plain text and LaTeX). See gp_torchrl/run/reporting.py.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from gp_torchrl.run.reporting import BANDS, write_report


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folder", type=Path, help="a multirun (sweep) folder, or any folder "
                        "holding run folders")
    parser.add_argument("--out", type=Path, default=None,
                        help="output folder (default: FOLDER/report)")
    parser.add_argument("--band", choices=BANDS, default="std",
                        help="spread band of the learning curves: std (mean +- 1 sample std "
                        "over seeds, default) or minmax")
    args = parser.parse_args(argv)
    try:
        report = write_report(args.folder, args.out, band=args.band)
    except ValueError as error:
        print(f"error: {' '.join(str(error).split())}", file=sys.stderr)
        return 2
    print(f"wrote {report} and its figures")
    return 0


if __name__ == "__main__":
    sys.exit(main())
