#!/usr/bin/env bash
# The local-model study: linear (the paper), affine, quadratic and cubic local fits against
# K, clean and with occlusion and mistracking, over 10 seeds; model and K chosen together
# (--model auto --k auto); and the servo effect (vmj servo-stats with the linear and the
# quadratic memory estimator on the default scenario and on reach-far-wam4).  models.py
# writes the figure and docs/beyond-paper-models.md (linked from docs/beyond-paper.md).
#
#   OUT      generated data (never committed)     default out/beyond-paper-models
#   DOCS     where figures/ and the page go       default docs
#   SEEDS    seeds of the model study             default 10
#   QUERIES  queries a seed                       default 200
#   TRIALS   servo-stats start/goal pairs         default 100
#   JOBS     servo-stats worker processes         default 2
set -euo pipefail
OUT=${OUT:-out/beyond-paper-models}
DOCS=${DOCS:-docs}
SEEDS=${SEEDS:-10}
QUERIES=${QUERIES:-200}
TRIALS=${TRIALS:-100}
JOBS=${JOBS:-2}
mkdir -p "$OUT" "$DOCS/figures"

# the servo effect: the same trials, the paper's linear fit (K = 200) and the quadratic
# (K = 400), on the default scenario and on the far-reaching task of the WAM (reach-far-wam4)
servo=()
for scenario in default reach-far-wam4; do
    for spec in linear:200 quadratic:400; do
        model=${spec%%:*}
        k=${spec##*:}
        if [ "$scenario" = default ]; then where=(); else where=(--scenario "$scenario"); fi
        vmj servo-stats --trials "$TRIALS" --estimator irls-gm --model "$model" --k "$k" \
            "${where[@]}" --conditions none --seed 0 --jobs "$JOBS" \
            -o "$OUT/servo-$scenario-$model.parquet" --table "$OUT/servo-$scenario-$model.md" -q
        servo+=("$scenario, IRLS-GM, $model, K = $k:=$OUT/servo-$scenario-$model.md")
    done
done

python datasets/beyond-paper/models.py --out "$OUT" --docs "$DOCS" --seeds "$SEEDS" \
    --queries "$QUERIES" --servo "${servo[@]}"
