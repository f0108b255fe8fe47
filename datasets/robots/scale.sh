#!/usr/bin/env bash
# docs/servo-scale.md: the tasks at real scale, the damped law, the arms' limits.
#  - floors (the default): the large-motion family on every preset (eye-in-hand), clean,
#    analytic / LLS / Broyden (panda: and IRLS-GM, RLS; wam4: and IRLS-GM) with the default law
#    (--damping auto), and the same with the eye-to-hand camera on every preset; and
#    reach-far on panda, LLS and IRLS-GM, with and without damped least squares; and
#    large-motion on panda, clean and with 20 % live mistracking, with and without it; and
#    large-motion on panda with --acceleration-limits (analytic, LLS, Broyden);
#  - every cell is --scenario FAMILY --robot R: with wam4 and the eye-in-hand camera that is
#    the arm's own scenario large-motion-wam4 (a memory babbled along the family's trials,
#    datasets/servo/scenarios/large-motion-wam4.toml, an eye-in-hand refinement) and
#    reach-far-wam4;
#  - FULL=1: every preset and camera, the families large-motion and reach-far, the
#    estimators analytic, LLS, IRLS-GM, IRLS-GM with the quadratic model and with the model
#    chosen on the memory (--model auto), Broyden, RLS, clean and with 20 % live
#    mistracking, with (--damping auto) and without (--damping 0) damped least squares,
#    written to docs/servo-scale-full.md.  CPU-heavy: 5600 runs a preset, 0.1-0.3 s a
#    linear run on one core, about 1-2 s a quadratic one; ROBOTS="wam4 panda" runs those
#    presets only, MODELS=linear the linear cells only (a second run fills in the rest);
#    DAMPINGS="auto 0 auto-all" adds the law that keeps every direction (--damping auto-all,
#    its cells named dautoall; see docs/servo.md, Known limits).
# Run from the repository root: bash datasets/robots/scale.sh   (TRIALS=100 JOBS=2 FULL=0)
# Work files go to ${OUT:-out/scale} (FULL=1: out/scale-full).  It prints how long it took.
set -euo pipefail
TRIALS=${TRIALS:-100}
JOBS=${JOBS:-2}
FULL=${FULL:-0}
ROBOTS=${ROBOTS:-panda iiwa xarm6 wam4 ur5e}
MODELS=${MODELS:-linear quadratic auto}
DAMPINGS=${DAMPINGS:-auto 0}
OUT=${OUT:-out/scale$([ "$FULL" = 1 ] && echo -full || true)}
mkdir -p "$OUT"
start=$(date +%s)
stats() {  # file name, then the options of vmj servo-stats
    local name=$1
    shift
    if [ ! -f "$OUT/$name.parquet" ]; then
        vmj servo-stats --trials "$TRIALS" --seed 0 --jobs "$JOBS" -q \
            -o "$OUT/$name.parquet" "$@"
    fi
}
if [ "$FULL" = 1 ]; then
    for robot in $ROBOTS; do
        for camera in hand world; do
            for task in large-motion reach-far; do
                for damping in $DAMPINGS; do
                    for model in $MODELS; do
                        est=analytic,lls,irls-gm,broyden,rls
                        [ "$model" != linear ] && est=irls-gm
                        stats "$task-$robot-$camera-d${damping//-/}-$model" \
                            --scenario "$task" \
                            --robot "$robot" --camera "$camera" --damping "$damping" \
                            --model "$model" --estimator "$est" \
                            --conditions "none;live:mistracking:0.2@0"
                    done
                done
            done
        done
    done
else
    for robot in panda iiwa xarm6 wam4 ur5e; do
        est=analytic,lls,broyden  # the exact J, the paper's LLS, the secant update
        [ "$robot" = panda ] && est=analytic,lls,irls-gm,broyden,rls
        [ "$robot" = wam4 ] && est=analytic,lls,irls-gm,broyden
        stats "large-motion-$robot-hand-dauto-linear" --scenario large-motion \
            --robot "$robot" --estimator "$est" --conditions none
    done
    for robot in panda iiwa xarm6 wam4 ur5e; do  # and the eye-to-hand camera
        stats "large-motion-$robot-world-dauto-linear" --scenario large-motion \
            --robot "$robot" --camera world --estimator analytic,lls,broyden --conditions none
    done
    # the Panda as Franka specifies its accelerations too (off by default)
    stats "large-motion-panda-hand-dauto-linear-acc" --scenario large-motion --robot panda \
        --acceleration-limits --estimator analytic,lls,broyden --conditions none
    for damping in auto 0; do
        stats "reach-far-panda-hand-d$damping-linear" --scenario reach-far --robot panda \
            --damping "$damping" --estimator lls,irls-gm,analytic --conditions none
        stats "large-motion-panda-hand-d$damping-linear-mistracking" --scenario large-motion \
            --robot panda --damping "$damping" --estimator analytic,lls,irls-gm \
            --conditions "none;live:mistracking:0.2@0"
    done
fi
if [ "$FULL" = 1 ]; then
    python datasets/robots/scale_doc.py --runs "$OUT" --seconds "$(($(date +%s) - start))" \
        --trials "$TRIALS" --full -o docs/servo-scale-full.md
else
    python datasets/robots/scale_doc.py --runs "$OUT" --seconds "$(($(date +%s) - start))" \
        --trials "$TRIALS" -o docs/servo-scale.md
fi
echo "scale.sh: $(($(date +%s) - start)) s"
