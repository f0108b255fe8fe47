"""Render cost of the planar renderer (one core) against the PyBullet render of the same poses.

    python benchmarks/bench_render.py [--frames 60] [--rounds 5] [--quick]

The scene is the default one (the WAM, eye-in-hand, 640 x 480); the poses a smooth path
around the nominal pose.  Every variant renders the same frames once per round, the
rounds interleaved, so a busy machine slows them alike; the figure is the best round's
mean time per frame (and the median round's beside it).  OpenCV is held to one thread.
Baseline: PyBullet's TinyRenderer (``vmj.sim.render.Simulation.render``) at the same
poses.  Prints figures only.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import cv2
import numpy as np

from vmj.sim.planar import PlanarRenderer
from vmj.sim.render import Simulation
from vmj.sim.scene import Scene, build_scene
from vmj.sim.world import World

#: the paper's camera: a frame every 1/60 s
FRAME_BUDGET_MS = 1000 / 60


def path(scene: Scene, frames: int, fps: float) -> np.ndarray:
    """Joint rows along a smooth path (about 0.3 rad/s per joint) at ``fps``."""
    t = np.arange(frames) / fps
    nominal = np.asarray(scene.nominal)
    phase = np.arange(nominal.size)
    return np.asarray(nominal + 0.05 * np.sin(2 * np.pi * 1.0 * t[:, None] + phase))


def exposure_rows(world: World, q: np.ndarray, k: int, fps: float) -> np.ndarray:
    """The joint rows of frame ``k``'s sub-frames, linearly between neighbouring frames."""
    offsets = world.exposure_offsets() * fps  # in frames
    lo = np.clip(k + np.floor(offsets).astype(int), 0, len(q) - 1)
    hi = np.clip(lo + 1, 0, len(q) - 1)
    w = (offsets - np.floor(offsets))[:, None]
    return np.asarray(q[lo] * (1 - w) + q[hi] * w)


def variants(scene: Scene, q: np.ndarray) -> dict[str, Callable[[int], object]]:
    fps = 60.0
    sim = Simulation(scene)
    worlds = {
        "planar, sharp": World(),
        "planar, blur 4 sub-frames": World(exposure_s=1 / fps, subframes=4),
        "planar, blur 4, lens k1=-0.2": World(exposure_s=1 / fps, subframes=4),
        "planar, blur 4 + noise + light + bar + 4 distractors": World(
            exposure_s=1 / fps, noise_gray=2.0, lighting=0.2, occluder="bar", distractors=4
        ),
        "planar, blur 4 + arm drawn": World(exposure_s=1 / fps, draw_arm=True),
    }
    out: dict[str, Callable[[int], object]] = {"PyBullet TinyRenderer (baseline)": (
        lambda k: sim.render(q[k]))}  # fmt: skip
    for name, world in worlds.items():
        sc = build_scene(k1=-0.2) if "lens" in name else scene
        r = PlanarRenderer(sc, world)

        def one(k: int, r: PlanarRenderer = r, w: World = world) -> object:
            return r.render(exposure_rows(w, q, k, fps), k)

        out[name] = one
    truth = PlanarRenderer(scene, World(occluder="bar", draw_arm=True))
    out["truth() (features + visibility)"] = lambda k: truth.truth(q[k], k)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--quick", action="store_true", help="20 frames, 3 rounds")
    args = ap.parse_args()
    frames, rounds = (20, 3) if args.quick else (args.frames, args.rounds)
    cv2.setNumThreads(1)
    scene = build_scene()
    q = path(scene, frames, 60.0)
    runs = variants(scene, q)
    times: dict[str, list[float]] = {name: [] for name in runs}
    for _ in range(rounds):
        for name, fn in runs.items():
            fn(0)  # warm: caches, lazy tables
            t0 = time.perf_counter()
            for k in range(frames):
                fn(k)
            times[name].append((time.perf_counter() - t0) / frames * 1e3)
    base = min(times["PyBullet TinyRenderer (baseline)"])
    print(f"render cost, 640 x 480, one OpenCV thread, {frames} frames x {rounds} rounds")
    print(f"{'variant':<55} {'best ms':>8} {'median':>8} {'frames/s':>9} {'vs PyBullet':>12}")
    for name, ts in times.items():
        best = min(ts)
        ratio = "" if name.startswith("truth") else f"{base / best:11.1f}x"
        print(f"{name:<55} {best:8.2f} {float(np.median(ts)):8.2f} {1000 / best:9.0f} {ratio:>12}")
    blur = min(times["planar, blur 4 sub-frames"])
    print(
        f"\nblur 4 sub-frames: {blur:.2f} ms a frame, {blur / FRAME_BUDGET_MS * 100:.0f} % "
        f"of the {FRAME_BUDGET_MS:.1f} ms frame at 60 frames/s (aim: <= 4 ms)"
    )


if __name__ == "__main__":
    main()
