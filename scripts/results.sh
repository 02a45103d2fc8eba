#!/usr/bin/env bash
# The committed result runs: 5 seeds per (environment, algorithm), one Hydra sweep each, into
# results/<env>_<algo>/seed<i>/ (stats.csv, pareto.json, best.json, .hydra/). Then
#   python scripts/results_table.py results      # the README's table
#   python scripts/report.py results --out results/report
# Usage: bash scripts/results.sh cartpole,mountaincar treegp 0,1,2,3,4 [more overrides]
set -euo pipefail
cd "$(dirname "$0")/.."
envs=${1:-cartpole,mountaincar}
algos=${2:-gpdqn,treegp,lineargp}
seeds=${3:-0,1,2,3,4}
.venv/bin/python scripts/train.py -m "env=$envs" "algo=$algos" "seed=$seeds" progress=false \
  hydra.sweep.dir=results 'hydra.sweep.subdir=${env.name}_${algo.name}/seed${seed}' "${@:4}"
