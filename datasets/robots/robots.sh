#!/usr/bin/env bash
# docs/robots.md: every robot preset (wam4, panda, iiwa, xarm6, ur5e), both cameras.
#  - per preset: a rendered frame of each camera (docs/figures/robots/), its babbling box,
#    the fraction of the box where every marker is seen, the exact-J singular values;
#  - servo-stats (100 random start/goal pairs, clean data) of analytic, LLS, IRLS-GM and
#    Broyden on each task family (default, reach-far, sparse-memory, moving-target),
#    eye-in-hand; and the eye-to-hand default task of panda and iiwa (analytic, IRLS-GM);
#  - per preset, its tasks at real scale: the cells of the full grid (FULL=1 bash
#    datasets/robots/scale.sh, read from ${SCALE:-out/scale-full}; run it first).
# Run from the repository root: bash datasets/robots/robots.sh   (TRIALS=100 JOBS=2)
# Work files go to ${OUT:-out/robots}; a cell whose file is there is not run again (as
# datasets/robots/scale.sh).  It prints how long it took.
set -euo pipefail
OUT=${OUT:-out/robots}
SCALE=${SCALE:-out/scale-full}
if ! ls "$SCALE"/*.parquet >/dev/null 2>&1; then
    echo "robots.sh: no full grid in $SCALE: run FULL=1 bash datasets/robots/scale.sh first" >&2
    exit 1
fi
TRIALS=${TRIALS:-100}
JOBS=${JOBS:-2}
mkdir -p "$OUT" docs/figures/robots
start=$(date +%s)
stats() {  # name, then the options of vmj servo-stats
    local name=$1
    shift
    if [ ! -f "$OUT/$name.parquet" ]; then  # a finished cell is kept (delete it to redo)
        vmj servo-stats --trials "$TRIALS" --conditions none --seed 0 --jobs "$JOBS" -q \
            -o "$OUT/$name.parquet" "$@"
    fi
}
for robot in wam4 panda iiwa xarm6 ur5e; do
    stats "$robot-default" --robot "$robot" --estimator analytic,lls,irls-gm,broyden
    for task in reach-far sparse-memory moving-target; do
        stats "$robot-$task" --scenario "$task-$robot" --estimator analytic,lls,irls-gm,broyden
    done
done
for robot in panda iiwa; do
    stats "$robot-world-default" --robot "$robot" --camera world --estimator analytic,irls-gm
done
python datasets/robots/robots_doc.py --runs "$OUT" --scale-runs "$SCALE" --seconds "$(($(date +%s) - start))" \
    --trials "$TRIALS" -o docs/robots.md
echo "robots.sh: $(($(date +%s) - start)) s"
