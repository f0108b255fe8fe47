#!/usr/bin/env bash
# A small end-to-end run on the built-in simulation: babble, corrupt, estimate.
# Output goes to ${OUT:-out/demo} (generated data is never committed).
set -euo pipefail
OUT=${OUT:-out/demo}
mkdir -p "$OUT"
vmj collect --n 2000 --seed 1 --noise-px 0.5 -o "$OUT/memory.parquet"
vmj collect --n 200 --seed 2 --noise-px 0.5 --reference -o "$OUT/queries.parquet"
vmj corrupt "$OUT/memory.parquet" --type mistracking --fraction 0.3 --seed 3 -o "$OUT/memory-30.parquet"
vmj estimate "$OUT/memory-30.parquet" --queries "$OUT/queries.parquet" \
    --estimator lls,irls-bw,irls-gm --k 100,200 -o "$OUT/results.parquet"
