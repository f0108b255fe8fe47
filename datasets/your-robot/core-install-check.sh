#!/usr/bin/env bash
# A core install (no extras) serves logged data: in a fresh virtualenv, `pip install .`
# alone must import vmj, import and estimate the example CSV log, and refuse what needs
# an extra (image collection: 'sim', figures: 'plot') with one line naming the extra.
# Run from the repository root: bash datasets/your-robot/core-install-check.sh
# Work files go to ${OUT:-out/core-install} (the virtualenv included).
set -euo pipefail
HERE=datasets/your-robot
OUT=${OUT:-out/core-install}
PYTHON=${PYTHON:-python3}
rm -rf "$OUT"
mkdir -p "$OUT"
start=$(date +%s)

"$PYTHON" -m venv "$OUT/venv"
"$OUT/venv/bin/python" -m pip install --quiet --disable-pip-version-check .
VMJ="$OUT/venv/bin/vmj"

fail() {
    echo "core-install-check: FAILED: $*" >&2
    exit 1
}

# none of the optional packages came with the core
for module in pybullet cv2 matplotlib numba dask; do
    if "$OUT/venv/bin/python" -c "import $module" 2>/dev/null; then
        fail "$module is installed by 'pip install .' (it belongs to an extra)"
    fi
done
"$OUT/venv/bin/python" -c "import vmj, vmj.data.importer, vmj.estimation.estimator; print('vmj', vmj.__version__)"

ARM4=(--joints 'joint_*' --features 'mk*_[uv]' --visible 'mk*_ok' --degrees)
"$VMJ" import "$HERE/arm4-log.csv" -o "$OUT/memory.parquet" "${ARM4[@]}" --drop-missing
"$VMJ" import "$HERE/arm4-queries.csv" -o "$OUT/queries.parquet" "${ARM4[@]}" --reference 'dmk*'
"$VMJ" corrupt "$OUT/memory.parquet" --type occlusion --fraction 0.2 -o "$OUT/memory-20.parquet"
"$VMJ" estimate "$OUT/memory-20.parquet" --queries "$OUT/queries.parquet" \
    --estimator lls,irls-gm --k 50 -o "$OUT/results.parquet"
"$VMJ" report "$OUT/results.parquet" --markdown "$OUT/report.md"

# what needs an extra says which, in one line, exit code 2, and writes nothing
expect_extra() {
    local extra=$1 output=$2
    shift 2
    local rc=0 err
    err=$("$VMJ" "$@" 2>&1 >/dev/null) || rc=$?
    [ "$rc" -eq 2 ] || fail "vmj $1 exited $rc, expected 2"
    [ "$(printf '%s\n' "$err" | wc -l)" -eq 1 ] || fail "vmj $1 printed more than one line: $err"
    case $err in
    *"this needs the '$extra' extra, pip install 'vmj[$extra]'") ;;
    *) fail "vmj $1 did not name the '$extra' extra: $err" ;;
    esac
    [ ! -e "$output" ] || fail "vmj $1 left $output behind"
    echo "refused as expected: $err"
}
expect_extra sim "$OUT/img.parquet" collect --n 5 --source image -o "$OUT/img.parquet"
expect_extra plot "$OUT/fig.png" report "$OUT/results.parquet" --figure "$OUT/fig.png"

echo "core-install-check: passed in $(($(date +%s) - start)) s" >&2
