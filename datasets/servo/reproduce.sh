#!/usr/bin/env bash
# The figures and the scenario table of docs/servo.md, from the named scenarios
# (datasets/servo/scenarios/*.toml), 10 seeds each.  Run from the repository root with
# the package installed; about 2 minutes on 2 cores.  Outputs: out/servo/ (logs, not
# committed), docs/figures/servo-fig7.png, docs/figures/servo-fig8.png, and the block
# between the scenario markers of docs/servo.md.
set -euo pipefail
mkdir -p out/servo docs/figures
runs=out/servo/scenarios.jsonl
: > "$runs"
run() {  # run LABEL ARGS...: one `vmj servo --json` line, labelled
  local label=$1; shift
  vmj servo "$@" --json -q | python3 -c \
    "import json,sys; d=json.load(sys.stdin); d['label']='$label'; print(json.dumps(d))" >> "$runs"
}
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
done
vmj servo-plot out/servo/fig7-lls-0.parquet out/servo/fig7-irls-gm-0.parquet \
  --title "Fig. 7 (scenario paper-fig7, seed 0): arm put back at step 240" \
  -o docs/figures/servo-fig7.png -q
vmj servo-plot out/servo/fig8-lls-0.parquet out/servo/fig8-irls-gm-0.parquet \
  --title "Fig. 8 (scenario paper-fig8, seed 0): 30 % Type-1 outliers from step 60" \
  -o docs/figures/servo-fig8.png -q
python3 datasets/servo/scenario_table.py docs/servo.md < "$runs"
