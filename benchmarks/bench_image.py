"""Image feature source: speed (1 and 2 jobs, render vs track) and agreement with geometry.

    .venv/bin/python benchmarks/bench_image.py [--frames 200] [--seed 0] [--supersample 1] [--quick]

Prints figures only (no assertions).  Baseline for the ratios: the geometric source
on the same rows, and jobs = 1 for the parallel speed-up.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from vmj.sim.features import geometric_features
from vmj.sim.image_source import ImagePool, ImageSource
from vmj.sim.scene import Scene, default_scene
from vmj.sim.tracking import detect_markers

FRAMES = 200


def wide_box(scene: Scene, P: int, seed: int, k: int) -> None:
    """A box three times as wide: markers leave the view, tracking must lose them."""
    assert scene.markers is not None
    lo, hi = scene.region
    L = scene.markers.n
    nominal = np.asarray(scene.nominal)
    half = 3.0 * (hi - lo) / 2
    wlo = np.maximum(nominal - half, scene.robot.lower_array)
    whi = np.minimum(nominal + half, scene.robot.upper_array)
    Qw = np.random.default_rng(seed).uniform(wlo, whi, size=(P, scene.n_joints))
    sw_geo, vw_geo = geometric_features(scene, Qw)
    with ImagePool(scene, jobs=2, supersample=k) as pool:
        uvw, vw = pool.track(Qw)
    both = vw & vw_geo
    ew = np.linalg.norm(uvw[both] - sw_geo.reshape(P, L, 2)[both], axis=-1)
    print(f"\n-- a box 3x as wide ({P} configurations): markers leave the view --")
    print(f"geometric visible     : {vw_geo.mean() * 100:.2f} % of {P * L} marker views")
    print(f"detection rate        : {vw[vw_geo].mean() * 100:.2f} % of geometrically visible")
    print(
        f"missed (geo visible)  : {int((vw_geo & ~vw).sum())}   "
        f"false detections: {int((vw & ~vw_geo).sum())}"
    )
    print(
        f"|uv_image - uv_geo| px: median {np.median(ew):.3f}  p95 {np.percentile(ew, 95):.3f}"
        f"  max {ew.max():.3f}  (n = {ew.size})"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=FRAMES)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--supersample", type=int, default=1)
    ap.add_argument("--quick", action="store_true", help="50 frames (unless --frames is given)")
    args = ap.parse_args()
    if args.quick and args.frames == FRAMES:
        args.frames = 50

    scene = default_scene()
    assert scene.markers is not None
    lo, hi = scene.region
    Q = np.random.default_rng(args.seed).uniform(lo, hi, size=(args.frames, scene.n_joints))
    P, L = Q.shape[0], scene.markers.n
    k = args.supersample
    print(
        f"{P} random configurations in the default babbling region, seed {args.seed}, "
        f"supersample {k}, {scene.intrinsics.width}x{scene.intrinsics.height}"
    )

    # geometric baseline
    t0 = time.perf_counter()
    s_geo, v_geo = geometric_features(scene, Q)
    t_geo = time.perf_counter() - t0

    # 1 job: in-process simulation
    t0 = time.perf_counter()
    src = ImageSource(scene, supersample=k)
    t_start1 = time.perf_counter() - t0
    with src:
        t0 = time.perf_counter()
        uv1, v1 = src.track(Q)
        t_run1 = time.perf_counter() - t0
        # render-only and track-only per frame
        n_split = min(P, 50)
        imgs = []
        t0 = time.perf_counter()
        for q in Q[:n_split]:
            imgs.append(src.sim.render(q))
        t_render = (time.perf_counter() - t0) / n_split
        t0 = time.perf_counter()
        for img in imgs:
            detect_markers(img, scene.markers.ids)
        t_track = (time.perf_counter() - t0) / n_split

    # 2 jobs: worker processes, start-up timed separately
    t0 = time.perf_counter()
    pool = ImagePool(scene, jobs=2, supersample=k)
    pool.warm_up()
    t_start2 = time.perf_counter() - t0
    with pool:
        t0 = time.perf_counter()
        uv2, v2 = pool.track(Q)
        t_run2 = time.perf_counter() - t0

    print("\n-- speed --")
    print(f"geometric source      : {P / t_geo:12.0f} frames/s   (baseline)")
    print(f"image, 1 job          : {P / t_run1:12.1f} frames/s   start-up {t_start1 * 1e3:.0f} ms")
    print(
        f"image, 2 jobs         : {P / t_run2:12.1f} frames/s   start-up {t_start2 * 1e3:.0f} ms "
        f"(spawn 2 workers + load worlds)"
    )
    print(f"speed-up 2 jobs / 1   : {t_run1 / t_run2:12.2f} x")
    print(f"geometric / image(1)  : {t_run1 / t_geo:12.0f} x faster")
    print(f"render only           : {t_render * 1e3:12.2f} ms/frame")
    print(f"track only            : {t_track * 1e3:12.2f} ms/frame")
    print(f"2 jobs bit-identical to 1 job: {np.array_equal(uv1, uv2) and np.array_equal(v1, v2)}")

    print("\n-- agreement with the geometric source --")
    s_img = uv1.reshape(P, L, 2)
    both = v1 & v_geo
    d = s_img[both] - s_geo.reshape(P, L, 2)[both]
    err = np.linalg.norm(d, axis=-1)
    print(f"geometric visible     : {v_geo.mean() * 100:.2f} % of {P * L} marker views")
    print(f"detection rate        : {v1[v_geo].mean() * 100:.2f} % of geometrically visible")
    print(f"false detections      : {int((v1 & ~v_geo).sum())}")
    print(
        f"|uv_image - uv_geo| px: median {np.median(err):.3f}  p95 {np.percentile(err, 95):.3f}"
        f"  max {err.max():.3f}  (n = {err.size})"
    )
    print(f"mean signed (du, dv)  : ({d[:, 0].mean():+.4f}, {d[:, 1].mean():+.4f}) px")

    wide_box(scene, P, args.seed + 1, k)


if __name__ == "__main__":
    main()
