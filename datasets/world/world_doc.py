"""Write the rendered world's numbers into docs/simulation.md, and its two pictures.

Usage: ``python datasets/world/world_doc.py [--page docs/simulation.md] [--seeds 10]
[--poses 20]``.  Every number between the markers ``<!-- world:begin -->`` and
``<!-- world:end -->`` is computed here, on seeds 1000 .. 1000 + seeds - 1 (no test
uses them): the planar render against the geometric model (dot centroids, ArUco
detection on the planar frame, with and without lens distortion), the exact Jacobian
through the distortion against central differences, and the render cost against
PyBullet's render of the same poses (one OpenCV thread, the best of interleaved rounds).
The pictures go to docs/figures/world/.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path

import cv2
import numpy as np

from vmj.sim.features import (
    central_difference_jacobian,
    exact_jacobian,
    geometric_features,
    visibility,
)
from vmj.sim.planar import PAPER_GRAY, RING_RADIUS_MODULES, PlanarRenderer
from vmj.sim.render import Simulation
from vmj.sim.scene import Scene, build_scene
from vmj.sim.tracking import detect_markers
from vmj.sim.world import World

BEGIN, END = "<!-- world:begin -->", "<!-- world:end -->"
FIRST_SEED = 1000
FIGURES = Path("docs/figures/world")
LENS = (-0.25, 0.05)


def poses(scene: Scene, n: int, seed: int) -> np.ndarray:
    lo, hi = scene.region
    return np.random.default_rng(seed).uniform(lo, hi, (n, lo.size))


def dot_centroids(img: np.ndarray, s: np.ndarray, radius: float) -> np.ndarray:
    """Darkness-weighted centroids within ``radius`` px of each feature (the white ring
    around each dot weighs nothing): what a dot tracker measures."""
    out = []
    R = int(np.ceil(radius)) + 1
    yy, xx = np.mgrid[-R : R + 1, -R : R + 1]
    for u, v in s.reshape(-1, 2):
        u0, v0 = round(u), round(v)
        win = img[v0 - R : v0 + R + 1, u0 - R : u0 + R + 1].astype(np.float64)
        w = np.clip(PAPER_GRAY - win, 0, None) * (np.hypot(xx + u0 - u, yy + v0 - v) <= radius)
        out.append([u0 + (w * xx).sum() / w.sum(), v0 + (w * yy).sum() / w.sum()])
    return np.asarray(out)


def agreement(camera: str, lens: tuple[float, float], seeds: list[int], n: int) -> list[str]:
    scene = build_scene(camera=camera, k1=lens[0], k2=lens[1])
    r = PlanarRenderer(scene, World())
    distance = 0.6 if camera == "hand" else 0.8
    assert scene.markers is not None
    radius = 0.85 * RING_RADIUS_MODULES * scene.intrinsics.fx * scene.markers.size / 6 / distance
    dot, det, found, seen = [], [], 0, 0
    for seed in seeds:
        for q in poses(scene, n, seed):
            img = r.render(q[None], 0)
            s, vis = r.truth(q, 0)
            e = np.abs(dot_centroids(img, s, radius) - s.reshape(-1, 2)).max(axis=1)
            dot += list(e[vis])
            uv, ok = detect_markers(img, scene.markers.ids)
            det += list(np.abs(uv - s.reshape(-1, 2)).max(axis=1)[ok & vis])
            found += int((ok & vis).sum())
            seen += int(vis.sum())
    d, a = np.asarray(dot), np.asarray(det)
    name = f"{camera}, " + (f"k1 = {lens[0]:g}, k2 = {lens[1]:g}" if lens[0] else "pinhole")
    return [
        f"| {name} | {d.size} | {np.median(d):.3f} | {np.percentile(d, 99):.3f} | "
        f"{d.max():.3f} | {found / seen * 100:.1f} % | {np.median(a):.3f} | "
        f"{np.percentile(a, 99):.3f} | {a.max():.3f} |"
    ]


def _features(scene: Scene, q: np.ndarray) -> np.ndarray:
    return geometric_features(scene, q)[0]


def jacobian_error(seeds: list[int], n: int) -> list[str]:
    rows = []
    for camera in ("hand", "world"):
        scene = build_scene(camera=camera, k1=LENS[0], k2=LENS[1])
        worst = 0.0
        for seed in seeds:
            q = poses(scene, n, seed)
            J = exact_jacobian(scene, q)
            Jc = central_difference_jacobian(partial(_features, scene), q, 1e-6)
            vis = np.repeat(visibility(scene, q), 2, axis=1)[..., None]
            worst = max(worst, float(np.max(np.abs(J - np.where(vis, Jc, 0.0)))) / np.abs(J).max())
        rows.append(f"| {camera} | {len(seeds) * n} | {worst:.1e} |")
    return rows


def cost(frames: int = 60, rounds: int = 5) -> list[str]:
    cv2.setNumThreads(1)
    scene = build_scene()
    q = poses(scene, frames, FIRST_SEED)
    sim = Simulation(scene)
    sharp = PlanarRenderer(scene, World())
    blur_world = World(exposure_s=1 / 60, subframes=4)
    blur = PlanarRenderer(scene, blur_world)
    runs: dict[str, Callable[[int], object]] = {
        "PyBullet TinyRenderer (baseline)": lambda k: sim.render(q[k]),
        "planar, sharp": lambda k: sharp.render(q[k][None], k),
        "planar, blur over 4 sub-frames": lambda k: blur.render(np.repeat(q[k][None], 4, 0), k),
    }
    best = {name: np.inf for name in runs}
    for _ in range(rounds):
        for name, fn in runs.items():
            fn(0)
            t0 = time.perf_counter()
            for k in range(frames):
                fn(k)
            best[name] = min(best[name], (time.perf_counter() - t0) / frames * 1e3)
    base = best["PyBullet TinyRenderer (baseline)"]
    return [f"| {name} | {ms:.2f} | {base / ms:.1f}x |" for name, ms in best.items()]


def pictures() -> None:
    FIGURES.mkdir(parents=True, exist_ok=True)
    hand = build_scene()
    world = World(distractors=4, occluder="bar", exposure_s=1 / 120, seed=1)
    q = np.asarray(hand.nominal)
    rows = q + np.outer(world.exposure_offsets(), [0.0, 0.0, 1.0, 0.0])  # 1 rad/s, joint 3
    img = PlanarRenderer(hand, world).render(rows, 40)
    cv2.imwrite(str(FIGURES / "hand-distractors-bar-blur.png"), img)
    eye = build_scene(camera="world")
    qw = np.array([0.312, 0.269, 0.335, 1.071])  # an oblique view: a finger hides a marker
    img = PlanarRenderer(eye, World(draw_arm=True)).render(qw[None], 0)
    cv2.imwrite(str(FIGURES / "world-arm.png"), img)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--page", type=Path, default=Path("docs/simulation.md"))
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--poses", type=int, default=20)
    args = ap.parse_args()
    seeds = list(range(FIRST_SEED, FIRST_SEED + args.seeds))
    lines = [
        f"Planar render against the geometric model ({len(seeds)} seeds x {args.poses} "
        "poses of the babbling box; px, the largest of |du|, |dv| per marker):",
        "",
        "| camera, lens | markers | dot: median | p99 | max | ArUco found | ArUco: median "
        "| p99 | max |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for camera, lens in (("hand", (0.0, 0.0)), ("world", (0.0, 0.0)), ("hand", LENS)):
        lines += agreement(camera, lens, seeds, args.poses)
    lines += [
        "",
        f"Exact Jacobian through the lens (k1 = {LENS[0]:g}, k2 = {LENS[1]:g}) against "
        "central differences (h = 1e-6 rad), the largest difference over the largest entry:",
        "",
        "| camera | poses | max relative difference |",
        "|---|---:|---:|",
        *jacobian_error(seeds, args.poses),
        "",
        "Render cost, 640 x 480, one OpenCV thread (ms a frame, the best of 5 interleaved "
        "rounds of 60 frames; `benchmarks/bench_render.py` prints more variants):",
        "",
        "| renderer | ms/frame | speed-up |",
        "|---|---:|---:|",
        *cost(),
    ]
    pictures()
    text = args.page.read_text()
    head, rest = text.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    args.page.write_text(head + BEGIN + "\n" + "\n".join(lines) + "\n" + END + tail)


if __name__ == "__main__":
    main()
