#!/usr/bin/env bash
# Reproduce Figures 5 and 6 of Shademan et al. (ICRA 2010) as plans run by `vmj sweep`.
#
#   fig5.toml        sim (Fig. 5): geometric source, 1 px tracking noise, memory of 2000
#                    pairs, 1000 query points scored against the exact Jacobian.
#   fig5-seeds.toml  the same over 20 memories (seeds 1-20): means with 95 % confidence
#                    bands, the paper's claims as held in n of 20 seeds.
#   fig6.toml        image (Fig. 6 analogue of the real arm): rendered frames + ArUco
#                    tracking, memory of 2000 pairs, 50 query points whose reference comes
#                    from orthogonal motions through the same tracker (as on the real WAM).
#
# Each plan: outlier fraction 0 - 50 % in steps of 5 %, both outlier types, K = 100 and
# 200, LLS / IRLS-BW / IRLS-GM.  Generated data goes to $OUT (never committed): one sweep
# directory per plan, resumed when run again (finished cells are skipped).  Figures and
# docs/reproduction.md are written into $DOCS; a fragment $DOCS/beyond-paper.md (written
# by datasets/beyond-paper/study.sh) is included when present.
#
# WORKERS=N runs the simulation plans on a local Dask cluster of N processes (1: in this
# process); the image plan collects with its own worker processes (`jobs` in the plan).
# FIG6=0 skips the image plan (it renders about 2,500 frames); SEEDS=0 the 20-seed plan.
set -euo pipefail
OUT=${OUT:-out/paper-fig5-6}
DOCS=${DOCS:-docs}
WORKERS=${WORKERS:-2}
FIG6=${FIG6:-1}
SEEDS=${SEEDS:-1}
PLANS=datasets/paper-fig5-6
mkdir -p "$OUT" "$DOCS/figures"

# --- Figure 5: simulation ----------------------------------------------------
vmj sweep "$PLANS/fig5.toml" -o "$OUT/sim" --workers "$WORKERS"
vmj report "$OUT/sim" --figure "$DOCS/figures/fig5-sim.png" \
    --markdown "$OUT/sim/report.md" --title "Simulation (geometric source, exact J_ref): Figure 5"

# --- Figure 5 over 20 memories -------------------------------------------------
if [ "$SEEDS" = 1 ]; then
    vmj sweep "$PLANS/fig5-seeds.toml" -o "$OUT/sim-seeds" --workers "$WORKERS"
    vmj report "$OUT/sim-seeds" --figure "$DOCS/figures/fig5-seeds.png" \
        --markdown "$OUT/sim-seeds/report.md" \
        --title "Simulation over 20 memories (seeds 1-20): Figure 5 with 95 % confidence bands"
fi

# --- Figure 6: rendered images and tracking, orthogonal-motion reference -----
if [ "$FIG6" = 1 ]; then
    vmj sweep "$PLANS/fig6.toml" -o "$OUT/image" --workers 1
    vmj report "$OUT/image" --figure "$DOCS/figures/fig6-image.png" \
        --markdown "$OUT/image/report.md" \
        --title "Rendered images + tracking, orthogonal-motion J_ref: Figure 6"
fi

{
    cat "$PLANS/intro.md"
    echo
    echo "![Figure 5 analogue](figures/fig5-sim.png)"
    echo
    cat "$OUT/sim/report.md"
    if [ "$SEEDS" = 1 ]; then
        echo
        echo "![Figure 5 over 20 seeds](figures/fig5-seeds.png)"
        echo
        cat "$OUT/sim-seeds/report.md"
    fi
    if [ "$FIG6" = 1 ]; then
        echo
        echo "![Figure 6 analogue](figures/fig6-image.png)"
        echo
        cat "$OUT/image/report.md"
    fi
    if [ -f "$DOCS/beyond-paper.md" ]; then
        echo
        cat "$DOCS/beyond-paper.md"
    fi
} > "$DOCS/reproduction.md.tmp" && mv "$DOCS/reproduction.md.tmp" "$DOCS/reproduction.md"
echo "wrote $DOCS/reproduction.md" >&2
