#!/usr/bin/env bash
# Servo success-rate tables with 95 % Wilson intervals, 100 random start/goal pairs per
# estimator, condition and control law.
#  - docs/servo-stats.md: 2,000-pair memory in the default box, default gains; clean,
#    memory outliers, and live measurement outliers (live:KIND:F@T) under both laws; then
#    every preset at real scale, from the full grid (FULL=1 bash datasets/robots/scale.sh,
#    read from ${SCALE:-out/scale-full}: run it first).
#  - docs/servo-stats-wide.md: the Fig. 7/8 setting (scenario paper-fig8's 300-pair wide
#    memory, slow servo), memory outliers from step 60.
# About 6 minutes on 2 cores.
set -euo pipefail
SCALE=${SCALE:-out/scale-full}
if ! ls "$SCALE"/*.parquet >/dev/null 2>&1; then
    echo "stats.sh: no full grid in $SCALE: run FULL=1 bash datasets/robots/scale.sh first" >&2
    exit 1
fi
mkdir -p out/servo
vmj servo-stats --trials 100 --estimator lls,irls-gm,broyden,analytic \
  --conditions "none;occlusion:0.3@0;live:mistracking:0.3@0;live:occlusion:0.3@0" \
  --control plain,robust --memory-n 2000 --seed 0 --jobs "${JOBS:-2}" \
  -o out/servo/stats.parquet --table out/servo/stats.md
python datasets/servo/stats_doc.py --table out/servo/stats.md --scale-runs "$SCALE" \
  -o docs/servo-stats.md
vmj collect --n 300 --seed 1 --half-width 0.12,0.09,0.12,0.09 -o out/servo/memory-wide-300.parquet
vmj servo-stats --trials 100 --estimator lls,irls-gm \
  --conditions "none;occlusion:0.3@60" --memory out/servo/memory-wide-300.parquet \
  --gain 0.05 --max-step 0.005 --steps 600 --seed 0 --jobs "${JOBS:-2}" \
  -o out/servo/stats-wide.parquet --table docs/servo-stats-wide.md
