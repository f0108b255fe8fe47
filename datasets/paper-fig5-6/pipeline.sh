#!/usr/bin/env bash
# Reproduce Figures 5 and 6 of Shademan et al. (ICRA 2010) with plain vmj calls.
#
#   sim  (Fig. 5): geometric source, 1 px tracking noise, memory of 2000 pairs,
#                  1000 query points scored against the exact Jacobian.
#   image (Fig. 6 analogue of the real arm): rendered frames + ArUco tracking,
#                  memory of 2000 pairs, 50 query points whose reference comes from
#                  orthogonal motions through the same tracker (as on the real WAM).
#
# Sweep: outlier fraction 0 - 50 % in steps of 5 %, both outlier types, K = 100 and
# 200, LLS / IRLS-BW / IRLS-GM.  Generated data goes to $OUT (never committed);
# figures and docs/reproduction.md are written into docs/.
#
# FIG6=0 skips the image-source sweep (it renders about 2,500 frames).
set -euo pipefail
OUT=${OUT:-out/paper-fig5-6}
DOCS=${DOCS:-docs}
JOBS=${JOBS:-2}
FIG6=${FIG6:-1}
FRACTIONS="0.00 0.05 0.10 0.15 0.20 0.25 0.30 0.35 0.40 0.45 0.50"
mkdir -p "$OUT/sim" "$OUT/image" "$DOCS/figures"

sweep() {  # sweep DIR: corrupt DIR/memory.parquet at every fraction, estimate each
    local dir=$1
    for type in occlusion mistracking; do
        for f in $FRACTIONS; do
            vmj corrupt "$dir/memory.parquet" --type "$type" --fraction "$f" --seed 3 \
                -o "$dir/memory-$type-$f.parquet" -q
            vmj estimate "$dir/memory-$type-$f.parquet" --queries "$dir/queries.parquet" \
                --estimator lls,irls-bw,irls-gm --k 100,200 -o "$dir/results-$type-$f.parquet" -q
            echo "$dir: $type $f done" >&2
        done
    done
}

# --- Figure 5: simulation ----------------------------------------------------
vmj collect --n 2000 --seed 1 --noise-px 1.0 -o "$OUT/sim/memory.parquet"
vmj collect --n 1000 --seed 2 --noise-px 1.0 --reference exact -o "$OUT/sim/queries.parquet"
sweep "$OUT/sim"
vmj report "$OUT"/sim/results-*.parquet --figure "$DOCS/figures/fig5-sim.png" \
    --markdown "$OUT/sim/report.md" --title "Simulation (geometric source, exact J_ref): Figure 5"

# --- Figure 6: rendered images and tracking, orthogonal-motion reference -----
if [ "$FIG6" = 1 ]; then
    vmj collect --n 2000 --seed 11 --source image --jobs "$JOBS" -o "$OUT/image/memory.parquet"
    vmj collect --n 50 --seed 12 --source image --jobs "$JOBS" --reference orthogonal \
        --reference-step 0.01 -o "$OUT/image/queries.parquet"
    sweep "$OUT/image"
    vmj report "$OUT"/image/results-*.parquet --figure "$DOCS/figures/fig6-image.png" \
        --markdown "$OUT/image/report.md" --title "Rendered images + tracking, orthogonal-motion J_ref: Figure 6"
fi

{
    cat datasets/paper-fig5-6/intro.md
    echo
    echo "![Figure 5 analogue](figures/fig5-sim.png)"
    echo
    cat "$OUT/sim/report.md"
    if [ "$FIG6" = 1 ]; then
        echo
        echo "![Figure 6 analogue](figures/fig6-image.png)"
        echo
        cat "$OUT/image/report.md"
    fi
} > "$DOCS/reproduction.md.tmp" && mv "$DOCS/reproduction.md.tmp" "$DOCS/reproduction.md"
echo "wrote $DOCS/reproduction.md" >&2
