"""Trackers with state: how often they fail for real, and how fast they run.

    .venv/bin/python benchmarks/bench_trackers.py [--rows 600] [--seeds 10] [--frames 600]
        [--parts 1,2,3,4] [--first 1000]

Prints figures only (no assertions), each against its baseline measured in the same run:

1. Mistracking of the template tracker on the WAM with ``distractors=4``: the fraction of
   rows in which a truly visible marker is reported more than 5 px from the truth (jumped
   or drifted), at ``joint_speed`` 1.0 and 0.05 rad/s, 60 frames/s, over seeds 1000 ..
   (no test uses them; ``--first`` moves them); lost markers are counted apart.
2. The occluder (``bar``, ``box``) over the same seeds: marker-frames the occluder hides
   from the truth, and how many of them each tracker still reported (phantoms; 0 means
   lost in every frame covered), split by where: within 5 px of the covered marker (the
   tracker saw through the occluder: what the loss tests must prevent) or farther (it
   follows another target: jumped there before the occluder came, or while it covered).
3. Speed on one core (OpenCV's threads set to 1), 640 x 480, blur over 4 sub-frames: the
   tracker alone per frame (on frames rendered beforehand), the frame loop (render +
   track + truth + labels) against the render-only loop on the same path, and the
   eye-in-hand closed loop (``vmj servo --source image --tracker template --exposure-s
   0.0083``, Broyden and an online IRLS-GM memory): its frames a second.
4. ``vmj servo --source image --tracker T`` at the default ``--max-step`` against 0.005:
   how the run ends (a stateful tracker outrun by the step loses the markers).
"""

from __future__ import annotations

import argparse
import time

import cv2
import numpy as np

from vmj.sim.babble import CollectOptions, collect
from vmj.sim.follow import DEFAULT_LABEL_PX, Follower, WorldFrames
from vmj.sim.labels import LABELS
from vmj.sim.path import sample_path
from vmj.sim.scene import Scene, default_scene
from vmj.sim.trackers import TRACKERS, TrackerOptions
from vmj.sim.world import World

SEED0 = 1000


def mistracking(scene: Scene, rows: int, seeds: int, patch: int, first: int = SEED0) -> None:
    print(
        f"-- 1. template tracker (track_patch {patch}), distractors=4, WAM, 60 frames/s, "
        f"seeds {first} .. {first + seeds - 1}: rows mistracked --"
    )
    far = (LABELS["jumped"].code, LABELS["drifted"].code)
    for speed in (1.0, 0.05):
        rates, lost = [], []
        for seed in range(first, first + seeds):
            opts = CollectOptions(
                n=rows,
                seed=seed,
                source="image",
                tracker="template",
                joint_speed=speed,
                distractors=4,
                track_patch=patch,
            )
            c = collect(scene, opts)["labels"]
            rates.append(float(np.isin(c, far).any(axis=1).mean()))
            lost.append(float((c == LABELS["lost"].code).any(axis=1).mean()))
        r = np.array(rates)
        print(
            f"joint_speed {speed:4.2f} rad/s: mistracked rows {r.mean():7.2%} "
            f"(seeds {r.min():.2%} .. {r.max():.2%}, {seeds} seeds x {rows} rows); "
            f"rows with a lost marker {np.mean(lost):.2%}"
        )


def occlusion(
    scene: Scene, rows: int, seeds: int, patch: int, trackers: list[str], first: int = SEED0
) -> None:
    print(
        f"\n-- 2. occluders crossing the view (joint_speed 0.05, seeds {first} .. "
        f"{first + seeds - 1} x {rows} rows): covered marker-frames reported (floor 0) --"
    )
    for occluder in ("bar", "box"):
        for name in trackers:
            covered = through = elsewhere = 0
            for seed in range(first, first + seeds):
                frames = WorldFrames(scene, World(occluder=occluder, seed=seed))
                opts = CollectOptions(
                    n=rows, seed=seed, source="image", tracker=name, joint_speed=0.05,
                    occluder=occluder, track_patch=patch,
                )  # fmt: skip
                d = collect(scene, opts)
                L = d["visible"].shape[1]
                hidden = np.array([frames.renderer.hidden(q, k) for k, q in enumerate(d["q"])])
                at = np.array([frames.renderer.targets(q, k)[:L] for k, q in enumerate(d["q"])])
                off = np.hypot(*(d["s"].reshape(-1, L, 2) - at).transpose(2, 0, 1))
                reported = d["visible"] & hidden
                covered += int(hidden.sum())
                through += int((reported & (off <= DEFAULT_LABEL_PX)).sum())
                elsewhere += int((reported & (off > DEFAULT_LABEL_PX)).sum())
            print(
                f"{occluder:4s} {name:9s}: {covered:5d} marker-frames covered, "
                f"{through + elsewhere} of them reported: {through} at the covered marker "
                f"(seen through the occluder), {elsewhere} over 5 px away (on another target)"
            )


def speed(scene: Scene, frames: int) -> None:
    cv2.setNumThreads(1)
    print(f"\n-- 3. speed on one core, 640 x 480, {frames} frames, blur over 4 sub-frames --")
    world = World(exposure_s=1 / 120, subframes=4, distractors=4, seed=SEED0)
    q, _ = sample_path(np.random.default_rng(SEED0), *scene.region, frames, 0.5, 60.0)
    assert scene.markers is not None
    base = WorldFrames(scene, world)
    follower = Follower(TrackerOptions(), base, scene.markers.ids)
    exposures = []
    for row in q:  # the same sub-frame rows the loops below render
        exposures.append(follower.exposure(row))
        follower.previous = row
    t0 = time.perf_counter()
    images = [base.render(e, k) for k, e in enumerate(exposures)]
    render_s = (time.perf_counter() - t0) / frames
    print(f"render only           : {render_s * 1e3:6.3f} ms a frame ({1 / render_s:7.1f} /s)")
    for name in TRACKERS:
        opts = TrackerOptions(tracker=name)
        s0, v0 = base.truth(q[0], 0)
        state = opts.start(images[0], s0.reshape(-1, 2), v0, scene.markers.ids)
        t0 = time.perf_counter()
        for img in images:
            state, _, _ = opts.step(state, img)
        track_s = (time.perf_counter() - t0) / frames
        t0 = time.perf_counter()
        Follower(opts, WorldFrames(scene, world), scene.markers.ids).follow(q)
        loop_s = (time.perf_counter() - t0) / frames
        print(
            f"{name:9s} tracker alone: {track_s * 1e3:6.3f} ms a frame; frame loop (render + "
            f"track + truth + labels) {loop_s * 1e3:6.3f} ms = {1 / loop_s:6.1f} frames/s, "
            f"{loop_s / render_s:4.2f}x the render-only loop"
        )
    from vmj.servo.loop import servo
    from vmj.servo.options import ServoOptions

    for estimator in ("broyden", "irls-gm"):
        run = ServoOptions(
            estimator=estimator, source="image", tracker="template", exposure_s=1 / 120,
            max_step=0.005, steps=200, seed=SEED0,
        )  # fmt: skip
        r = servo(scene, run)
        fps = r.timing["steps_per_s"]
        print(
            f"closed loop, template + blur, {estimator:8s}: {fps:6.1f} frames/s "
            f"({r.summary['status']} in {r.summary['steps']} steps), "
            f"{(1 / fps) / render_s:4.2f}x the render-only loop's time a frame"
        )


def servo_step(scene: Scene) -> None:
    from vmj.servo.loop import servo
    from vmj.servo.options import ServoOptions

    print("\n-- 4. vmj servo's step against the trackers (default start and goal, seed 1000) --")
    default = ServoOptions().max_step
    for name in TRACKERS:
        line = []
        for max_step in (default, 0.005):
            run = ServoOptions(source="image", tracker=name, max_step=max_step, seed=SEED0)
            r = servo(scene, run).summary
            lost = r["natural_outliers"]["rates"]["lost"] if "natural_outliers" in r else 0.0
            line.append(
                f"--max-step {max_step:g}: {r['status']} after {r['steps']} steps "
                f"(lost marker-frames {lost:.1%})"
            )
        print(f"{name:9s}: " + "; ".join(line))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", type=int, default=600)
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--frames", type=int, default=600)
    ap.add_argument(
        "--track-patch",
        type=int,
        default=TrackerOptions().track_patch,
        help="The template's side (px) in parts 1 and 2 (klt's patch is its window).",
    )
    ap.add_argument("--trackers", default=",".join(TRACKERS), help="Part 2's trackers.")
    ap.add_argument("--parts", default="1,2,3,4", help="Which parts to run (comma list).")
    ap.add_argument("--first", type=int, default=SEED0, help="Parts 1 and 2's first seed.")
    args = ap.parse_args()
    scene = default_scene()
    parts = set(args.parts.split(","))
    if "1" in parts:
        mistracking(scene, args.rows, args.seeds, args.track_patch, args.first)
    if "2" in parts:
        trackers = args.trackers.split(",")
        occlusion(scene, args.rows, args.seeds, args.track_patch, trackers, args.first)
    if "3" in parts:
        speed(scene, args.frames)
    if "4" in parts:
        servo_step(scene)


if __name__ == "__main__":
    main()
