#!/usr/bin/env bash
# The natural tracker outliers of docs/estimators.md: every estimator with a live,
# stateful tracker that mistracks.
#
# Each task of estimators.sh, closed loop on rendered frames (`--source image`) tracked by
# the template tracker with 4 distractor markers near the board, the joints clamped to
# MAX_STEP rad a frame (0.01: up to 0.6 rad/s at 60 frames/s; docs/natural-outliers.md
# measures how often the template tracker loses or jumps a marker at each speed), over
# TRIALS start/goal pairs (seed 1000, the grid's).  No outliers are injected: the loop
# sees what the tracker reports.  One file a task, OUT/natural-TASK.parquet; a file that
# exists is skipped, so an interrupted run resumes where it stopped.
#
#   datasets/estimators/natural.sh                 # 100 pairs a cell, the four tasks
#   TASKS=default datasets/estimators/natural.sh   # the default task only
#
# Rendering costs 2-3 ms a frame: about 15 minutes a task on one loaded core.
set -euo pipefail
TRIALS="${TRIALS:-100}"
JOBS="${JOBS:-1}"
OUT="${OUT:-out/estimators}"
MAX_STEP="${MAX_STEP:-0.01}"
TASKS="${TASKS:-default reach-far-wam4 moving-target-wam4 sparse-memory-wam4}"
ESTIMATORS="lls,irls-gm,irls-bw,broyden,rls,kf,mckf,rmckf,broyden-forget,broyden-dynamic,analytic"
mkdir -p "$OUT"
for task in $TASKS; do
  file="$OUT/natural-$task.parquet"
  if [[ -e "$file" ]]; then
    echo "natural.sh: $file exists, skipped"
    continue
  fi
  vmj servo-stats --scenario "$task" --estimator "$ESTIMATORS" --trials "$TRIALS" \
    --conditions none --source image --tracker template --distractors 4 \
    --max-step "$MAX_STEP" --seed 1000 --jobs "$JOBS" -q -o "$OUT/natural-$task.part.parquet"
  mv "$OUT/natural-$task.part.parquet" "$file"
done
