#!/usr/bin/env bash
# The study beyond the paper: per-marker and per-feature weights, the ransac start, K chosen
# from the data, and the size of J_ref.  Plain vmj calls collect the data; study.py runs the
# estimates through the library (one process: every memory is corrupted and estimated in
# memory) and writes the figures and a markdown fragment.
#
#   OUT             generated data (never committed)           default out/beyond-paper
#   DOCS            where figures/ and beyond-paper.md go       default docs
#   QUERIES         queries of the weighting study              default 300
#   RANSAC_QUERIES  of them, for the ransac start (slow)        default 60
#   KQUERIES        queries of the K study                      default 1000
set -euo pipefail
OUT=${OUT:-out/beyond-paper}
DOCS=${DOCS:-docs}
QUERIES=${QUERIES:-300}
RANSAC_QUERIES=${RANSAC_QUERIES:-60}
KQUERIES=${KQUERIES:-1000}
SIZES=${SIZES:-"500 1000 2000 5000 10000"}
mkdir -p "$OUT" "$DOCS/figures"

# the paper's simulation setting (Fig. 5): P = 2000, 1 px noise, exact reference
vmj collect --n 2000 --seed 1 --noise-px 1.0 -o "$OUT/memory.parquet" -q
vmj collect --n "$QUERIES" --seed 2 --noise-px 1.0 --reference exact -o "$OUT/queries.parquet" -q

# memories of several sizes, noise-free and with 1 px noise, for K auto against fixed K
for noise in 0 1; do
    vmj collect --n "$KQUERIES" --seed 12 --noise-px "$noise" --reference exact \
        -o "$OUT/kqueries-$noise.parquet" -q
    for n in $SIZES; do
        vmj collect --n "$n" --seed 11 --noise-px "$noise" -o "$OUT/kmemory-$n-$noise.parquet" -q
    done
done

python datasets/beyond-paper/study.py --out "$OUT" --docs "$DOCS" \
    --ransac-queries "$RANSAC_QUERIES" --sizes "$SIZES"
