#!/usr/bin/env bash
# Servo success-rate table (docs/servo-stats.md): 50 random start/goal pairs per
# estimator and condition, 2,000-pair memory in the default box, default gains.
# The Fig. 7/8-setting table (docs/servo-stats-wide.md) needs the wide memory of
# datasets/servo/README.md first; see that recipe.
set -euo pipefail
mkdir -p out/servo
vmj servo-stats --trials 50 --estimator lls,irls-gm,irls-bw,broyden,analytic \
  --conditions "none;occlusion:0.3@0;mistracking:0.3@0" --memory-n 2000 --seed 0 --jobs "${JOBS:-2}" \
  -o out/servo/stats.parquet --table docs/servo-stats.md
