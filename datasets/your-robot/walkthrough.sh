#!/usr/bin/env bash
# docs/your-robot.md: the example logs of this folder imported, corrupted, estimated and
# reported, step by step; every number and message in the page is this run's output.
# Work files go to ${OUT:-out/your-robot} (generated data is never committed).
# Run from the repository root: bash datasets/your-robot/walkthrough.sh
set -euo pipefail
HERE=datasets/your-robot
OUT=${OUT:-out/your-robot}
DOC=${DOC:-docs/your-robot.md}
mkdir -p "$OUT"
export COLUMNS=${COLUMNS:-120}  # the width of the tables vmj prints

# Each step: the command as shown in the page, then its stderr (vmj's messages).
STEPS="$OUT/steps.md"
: >"$STEPS"
step() {
    local title=$1
    shift
    local shown=() arg
    for arg in "$@"; do
        case $arg in
        *[*?\[\ ]*) shown+=("'$arg'") ;;
        *) shown+=("$arg") ;;
        esac
    done
    {
        [ -n "$title" ] && printf '%s\n\n' "$title"
        printf '```\n%s\n```\n\n' "${shown[*]}" | sed "s#$OUT/##g"
        printf 'prints\n\n```\n'
        "$@" 2>&1 >/dev/null | sed -E "s#$OUT/##g; s/; [0-9.]+ s$//"  # timings vary: dropped
        printf '```\n\n'
    } >>"$STEPS"
}

ARM4=(--joints 'joint_*' --features 'mk*_[uv]' --visible 'mk*_ok' --degrees)
step "Import the 4-joint log; its joints are in degrees and three rows lost a joint reading:" \
    vmj import "$HERE/arm4-log.csv" -o "$OUT/memory.parquet" "${ARM4[@]}" --drop-missing
step "Import the queries, with their true Jacobian (64 columns, row-major):" \
    vmj import "$HERE/arm4-queries.csv" -o "$OUT/queries.parquet" "${ARM4[@]}" \
    --reference 'dmk*'
step "Corrupt a copy of the memory: 30 % of the rows get one mistracked marker:" \
    vmj corrupt "$OUT/memory.parquet" --type mistracking --fraction 0.3 --seed 3 \
    -o "$OUT/memory-30.parquet"
for m in memory memory-30; do
    step "Estimate the Jacobian at every query from \`$m.parquet\`:" \
        vmj estimate "$OUT/$m.parquet" --queries "$OUT/queries.parquet" \
        --estimator lls,irls-gm,irls-bw --k 50,100 -o "$OUT/results-$m.parquet"
done
step "Report both:" \
    vmj report "$OUT/results-memory.parquet" "$OUT/results-memory-30.parquet" \
    --title "Example arm: estimation error vs outliers" --markdown "$OUT/report.md" --k-main 100

ARM6=(--joints q --features features --visible visible)
step "Import the 6-joint, 10-feature NPZ log and its queries (J is a (P, 10, 6) array):" \
    vmj import "$HERE/arm6-log.npz" -o "$OUT/arm6-memory.parquet" "${ARM6[@]}"
step "" vmj import "$HERE/arm6-queries.npz" -o "$OUT/arm6-queries.parquet" "${ARM6[@]}" \
    --reference J
step "Estimate:" \
    vmj estimate "$OUT/arm6-memory.parquet" --queries "$OUT/arm6-queries.parquet" \
    --estimator lls,irls-gm --k 60 -o "$OUT/arm6-results.parquet"

# A recording with two streams (a ROS 2 bag, and the same as two tables with times)
MAIN_STEPS=$STEPS
STEPS="$OUT/steps-bag.md"
: >"$STEPS"
python3 "$HERE/record-bag.py" "$OUT"  # the recording, the two tables, the queries
BAG=(--joints-topic /joint_states --joints 'wam_j*' --features-topic /markers)
step "Import the bag: the joints interpolated to each frame's time less the 12 ms latency:" \
    vmj import "$OUT/recording" -o "$OUT/bag.parquet" "${BAG[@]}" --latency 0.012
step "The same streams from the two tables, each with its time column:" \
    vmj import --joints-file "$OUT/joints.csv" --features-file "$OUT/features.csv" \
    -o "$OUT/tables.parquet" --joints 'wam_j*' --features 'm*' --latency 0.012
step "The bag once more, the latency ignored (each frame paired with the joints at its receipt):" \
    vmj import "$OUT/recording" -o "$OUT/bag-no-latency.parquet" "${BAG[@]}"
for m in bag tables bag-no-latency; do
    step "Estimate at 40 poses of the run with their true Jacobian, from \`$m.parquet\`:" \
        vmj estimate "$OUT/$m.parquet" --queries "$OUT/rec-queries.parquet" \
        --estimator lls,irls-gm --weighting marker --k 60 -o "$OUT/results-$m.parquet"
done

python3 "$HERE/write-doc.py" "$MAIN_STEPS" "$OUT/report.md" "$OUT/arm6-results.parquet" "$DOC" \
    "$STEPS" "$OUT/results-bag.parquet" "$OUT/results-tables.parquet" \
    "$OUT/results-bag-no-latency.parquet"
echo "wrote $DOC" >&2
