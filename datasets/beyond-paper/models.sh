#!/usr/bin/env bash
# The local-model study: linear (the paper), affine, quadratic and cubic local fits against
# K, clean and with occlusion and mistracking, over 10 seeds; model and K chosen together
# (--model auto --k auto); and the servo effect (vmj servo-stats with the linear and the
# quadratic memory estimator on the default scenario).  models.py writes the figure and
# docs/beyond-paper-models.md (linked from docs/beyond-paper.md).
#
#   OUT      generated data (never committed)     default out/beyond-paper-models
#   DOCS     where figures/ and the page go       default docs
#   SEEDS    seeds of the model study             default 10
#   QUERIES  queries a seed                       default 200
#   TRIALS   servo-stats trials a condition       default 20
set -euo pipefail
OUT=${OUT:-out/beyond-paper-models}
DOCS=${DOCS:-docs}
SEEDS=${SEEDS:-10}
QUERIES=${QUERIES:-200}
TRIALS=${TRIALS:-20}
mkdir -p "$OUT" "$DOCS/figures"

# the servo effect: the same trials, the paper's linear fit (K = 200) and the quadratic (K = 400)
for spec in linear:200 quadratic:400; do
    model=${spec%%:*}
    k=${spec##*:}
    vmj servo-stats --trials "$TRIALS" --estimator irls-gm --model "$model" --k "$k" \
        --jobs 1 -o "$OUT/servo-$model.parquet" --table "$OUT/servo-$model.md" -q
done

python datasets/beyond-paper/models.py --out "$OUT" --docs "$DOCS" --seeds "$SEEDS" \
    --queries "$QUERIES" \
    --servo "IRLS-GM, linear, K = 200:=$OUT/servo-linear.md" \
            "IRLS-GM, quadratic, K = 400:=$OUT/servo-quadratic.md"
