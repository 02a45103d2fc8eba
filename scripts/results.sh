#!/usr/bin/env bash
# The committed result runs: 5 seeds per (environment, algorithm), one Hydra sweep each, into
# results/<env>_<algo>/seed<i>/ (stats.csv, pareto.json, best.json, .hydra/). Then
#   python scripts/results_table.py results      # the README's table
#   python scripts/report.py results --out results/report
# Usage: bash scripts/results.sh cartpole,mountaincar treegp 0,1,2,3,4 [more overrides]
# ROW=<suffix> names a variant's folders apart (results/<env>_<algo><suffix>/), e.g.
#   ROW=_injection bash scripts/results.sh cartpole gpdqn 0,1,2,3,4 algo.injection.every=2
set -euo pipefail
cd "$(dirname "$0")/.."
envs=${1:-cartpole,mountaincar}
algos=${2:-gpdqn,treegp,lineargp}
seeds=${3:-0,1,2,3,4}
if [[ ! "${ROW:-}" =~ ^[A-Za-z0-9_-]*$ ]]; then
  echo "error: ROW=${ROW} must be letters, digits, _ or - (a folder name's suffix)" >&2; exit 2
fi
# a finished run is never re-entered (its committed files would be rewritten): move it away first
for env in ${envs//,/ }; do for algo in ${algos//,/ }; do for seed in ${seeds//,/ }; do
  folder="results/${env}_${algo}${ROW:-}/seed${seed}"
  if [[ -e "$folder/best.json" ]]; then
    echo "error: $folder already holds a finished run (best.json); move it away first" >&2; exit 2
  fi
done; done; done
.venv/bin/python scripts/train.py -m "env=$envs" "algo=$algos" "seed=$seeds" progress=false \
  hydra.sweep.dir=results "hydra.sweep.subdir=\${env.name}_\${algo.name}${ROW:-}/seed\${seed}" "${@:4}"
