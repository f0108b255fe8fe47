#!/usr/bin/env bash
# The figures and the scenario table of docs/servo.md, from the named scenarios
# (datasets/servo/scenarios/*.toml), 10 seeds each.  Run from the repository root with
# the package installed; about 5 minutes on 2 cores.  Outputs: out/servo/ (logs, not
# committed), docs/figures/servo-fig7.png, servo-fig7-default.png, servo-fig8.png, and
# every block between `<!-- NAME:begin -->` / `<!-- NAME:end -->` markers of docs/servo.md
# (datasets/servo/scenario_table.py and datasets/servo/servo_doc.py write them).
set -euo pipefail
mkdir -p out/servo docs/figures
runs=out/servo/scenarios.jsonl
extra=out/servo/extra.jsonl
: > "$runs"
: > "$extra"
run_to() {  # run_to FILE LABEL ARGS...: one `vmj servo --json` line, labelled, onto FILE
  local file=$1 label=$2; shift 2
  vmj servo "$@" --json -q | python3 -c \
    "import json,sys; d=json.load(sys.stdin); d['label']='$label'; print(json.dumps(d))" >> "$file"
}
run() { run_to "$runs" "$@"; }
for seed in 0 1 2 3 4 5 6 7 8 9; do
  for est in lls irls-gm; do
    run none --scenario paper-fig7 --estimator "$est" --seed "$seed" \
      -o "out/servo/fig7-$est-$seed.parquet"
    run none --scenario paper-fig8 --estimator "$est" --seed "$seed" \
      -o "out/servo/fig8-$est-$seed.parquet"
  done
  # the default scenario: 30 % live outliers from step 0, IRLS-GM, both control laws
  for kind in mistracking occlusion; do
    for control in plain robust; do
      run "$kind:0.3@0" --scenario default --measurement-outliers "$kind:0.3@0" \
        --control "$control" --seed "$seed" -o "out/servo/default-$kind-$control-$seed.parquet"
    done
  done
  # per-marker weighting under live mistracking; plain control without the divergence test
  for control in plain robust; do
    run_to "$extra" weighting-marker --scenario default --measurement-outliers mistracking:0.3@0 \
      --weighting marker --control "$control" --seed "$seed" \
      -o "out/servo/default-marker-$control-$seed.parquet"
  done
  for weighting in pair marker; do
    run_to "$extra" "no-divergence-test-$weighting" --scenario default \
      --measurement-outliers mistracking:0.3@0 --weighting "$weighting" --no-detect-divergence \
      --seed "$seed" -o "out/servo/default-nodiv-$weighting-$seed.parquet"
  done
done
# Fig. 7 in the default box: the same 300-pair memory size babbled there
vmj collect --n 300 --seed 1 -o out/servo/memory-300.parquet -q
for est in lls irls-gm; do
  run_to "$extra" fig7-default --scenario paper-fig7 --memory out/servo/memory-300.parquet \
    --estimator "$est" --seed 0 -o "out/servo/fig7-default-$est-0.parquet"
done
# a marker out of the image at the start, others leaving on the way
for est in lls irls-gm; do
  for control in plain robust; do
    run_to "$extra" marker-leaves --scenario marker-leaves --estimator "$est" \
      --control "$control" -o "out/servo/marker-leaves-$est-$control.parquet"
  done
done
vmj servo-plot out/servo/fig7-lls-0.parquet out/servo/fig7-irls-gm-0.parquet \
  --title "Fig. 7 (scenario paper-fig7, seed 0): arm put back at step 240" \
  -o docs/figures/servo-fig7.png -q
vmj servo-plot out/servo/fig8-lls-0.parquet out/servo/fig8-irls-gm-0.parquet \
  --title "Fig. 8 (scenario paper-fig8, seed 0): 30 % Type-1 outliers from step 60" \
  -o docs/figures/servo-fig8.png -q
vmj servo-plot out/servo/fig7-default-lls-0.parquet out/servo/fig7-default-irls-gm-0.parquet \
  --title "Fig. 7 (control): 300-pair memory babbled in the default box" \
  -o docs/figures/servo-fig7-default.png -q
vmj servo-plot out/servo/marker-leaves-irls-gm-plain.parquet \
  out/servo/marker-leaves-irls-gm-robust.parquet \
  --title "Scenario marker-leaves: markers out of the image on the way" \
  -o docs/figures/servo-marker-leaves.png -q
python3 datasets/servo/scenario_table.py docs/servo.md < "$runs"
python3 datasets/servo/servo_doc.py docs/servo.md out/servo "$runs" "$extra"
