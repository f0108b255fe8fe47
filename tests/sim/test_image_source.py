"""The image feature source (render + ArUco tracking) against the geometric source."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator

import cv2
import numpy as np
import pytest

from tests.conftest import default_sigint
from vmj.errors import VmjError
from vmj.sim.camera import points_in_camera, project
from vmj.sim.features import geometric_features
from vmj.sim.image_source import ImageSource, image_features
from vmj.sim.kinematics import rpy_matrix
from vmj.sim.scene import Scene, default_scene
from vmj.sim.tracking import detect_corners, detect_markers, quad_centre


@pytest.fixture(scope="module")
def scene() -> Scene:
    return default_scene()


@pytest.fixture(scope="module")
def source(scene: Scene) -> Iterator[ImageSource]:
    with ImageSource(scene) as src:
        yield src


@pytest.fixture(scope="module")
def random_q(scene: Scene) -> np.ndarray:
    lo, hi = scene.region
    return np.random.default_rng(2024).uniform(lo, hi, size=(20, scene.n_joints))


# -- tracking (pure) -------------------------------------------------------------------
def test_quad_centre_is_the_perspective_image_of_the_centre() -> None:
    """Diagonal intersection is exact under perspective; the corner mean is not."""
    h = 0.015
    R = rpy_matrix(np.radians(45.0), np.radians(10.0), 0.3)
    centre = np.array([0.05, 0.03, 0.6])
    square = np.array([[-h, -h, 0], [h, -h, 0], [h, h, 0], [-h, h, 0]]) @ R.T + centre
    uv = project(square, 800.0, 800.0, 320.0, 240.0)
    c = project(centre, 800.0, 800.0, 320.0, 240.0)
    np.testing.assert_allclose(quad_centre(uv), c, atol=1e-9)
    assert np.linalg.norm(uv.mean(axis=0) - c) > 0.15  # a bias the mean would add
    # vectorised over leading axes
    batch = np.stack([uv, uv + 5.0])
    np.testing.assert_allclose(quad_centre(batch), np.stack([c, c + 5.0]), atol=1e-9)


def test_detect_markers_on_a_synthetic_image() -> None:
    dic = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50)
    img = np.full((240, 320), 255, np.uint8)
    img[40:100, 50:110] = cv2.aruco.generateImageMarker(dic, 3, 60)
    img[120:180, 200:260] = cv2.aruco.generateImageMarker(dic, 5, 60)
    uv, vis = detect_markers(img, (5, 9, 3))
    np.testing.assert_array_equal(vis, [True, False, True])
    # pixel (i, j) spans [i - 0.5, i + 0.5]: a block of rows 40..99 has its centre at 69.5
    np.testing.assert_allclose(uv[2], [79.5, 69.5], atol=0.05)
    np.testing.assert_allclose(uv[0], [229.5, 149.5], atol=0.05)
    np.testing.assert_array_equal(uv[1], [0.0, 0.0])
    corners, _ = detect_corners(img, (3,))
    np.testing.assert_allclose(corners[0, 0], [49.5, 39.5], atol=0.3)  # top-left first
    np.testing.assert_allclose(corners[0, 2], [109.5, 99.5], atol=0.3)  # then clockwise
    with pytest.raises(VmjError, match="uint8"):
        detect_markers(img.astype(np.float64), (3,))
    with pytest.raises(VmjError, match="dictionary"):
        detect_markers(img, (3,), "NOT_A_DICT")


# -- image source vs geometric source --------------------------------------------------
def test_image_and_geometric_sources_agree(
    scene: Scene, source: ImageSource, random_q: np.ndarray
) -> None:
    s_img, v_img = source.features(random_q)
    s_geo, v_geo = geometric_features(scene, random_q)
    assert v_geo.all()  # the default babbling region keeps every marker in view
    np.testing.assert_array_equal(v_img, v_geo)
    d = (s_img - s_geo).reshape(len(random_q), -1, 2)[v_img]
    err = np.linalg.norm(d, axis=-1)
    assert np.median(err) <= 1.0
    assert np.median(err) <= 0.4  # measured about 0.26 px
    assert err.max() <= 1.5
    # no systematic offset: a half-pixel convention error would show here
    assert np.all(np.abs(d.mean(axis=0)) < 0.1), d.mean(axis=0)


def test_all_markers_detected_at_the_nominal_pose(scene: Scene, source: ImageSource) -> None:
    q = np.asarray(scene.nominal)
    s, vis = source.features(q)
    assert vis.shape == (1, 8) and vis.all()
    s_geo, _ = geometric_features(scene, q)
    assert np.abs(s - s_geo).max() < 1.0


def test_marker_out_of_view_is_lost_in_both_sources(scene: Scene, source: ImageSource) -> None:
    q = np.asarray(scene.nominal) + np.array([0.12, 0.0, 0.0, 0.0])
    intr = scene.intrinsics
    assert scene.markers is not None
    corners = project(
        points_in_camera(scene.camera_poses(q), scene.markers.corners().reshape(-1, 3)),
        intr.fx,
        intr.fy,
        intr.cx,
        intr.cy,
    ).reshape(8, 4, 2)
    s_geo, v_geo = geometric_features(scene, q)
    s_img, v_img = source.features(q)
    lost = ~v_geo[0]
    assert 0 < lost.sum() < 8
    # the lost markers straddle the right border: partly in the image, still lost
    assert np.all(corners[lost].min(axis=1)[:, 0] < intr.width - 1 - 5)
    assert np.all(corners[lost].max(axis=1)[:, 0] > intr.width - 1 + 5)
    np.testing.assert_array_equal(v_img, v_geo)
    for s in (s_img, s_geo):
        pairs = s.reshape(8, 2)
        np.testing.assert_array_equal(pairs[lost], 0.0)
        assert np.all(pairs[~lost] != 0.0)
    # nothing in view at all: everything lost, everything zero
    s_none, v_none = source.features(np.asarray(scene.nominal) + np.array([0, 0.3, 0, 0]))
    assert not v_none.any() and not s_none.any()


def test_jobs_two_is_bit_identical_to_jobs_one(scene: Scene, random_q: np.ndarray) -> None:
    q = random_q[:8]
    seen1: list[int] = []
    seen: list[int] = []
    s1, v1 = image_features(scene, q, jobs=1, progress=seen1.append)
    s2, v2 = image_features(scene, q, jobs=2, progress=seen.append)
    assert sum(seen1) == len(q)
    np.testing.assert_array_equal(s1, s2)
    np.testing.assert_array_equal(v1, v2)
    assert sum(seen) == len(q) and len(seen) > 1  # chunk sizes, as they finish


def test_noise_is_reproducible_and_matches_the_geometric_draws(
    scene: Scene, source: ImageSource, random_q: np.ndarray
) -> None:
    q = random_q[:3]
    a, _ = source.features(q, noise_px=0.5, rng=np.random.default_rng(7))
    b, _ = source.features(q, noise_px=0.5, rng=np.random.default_rng(7))
    c, _ = source.features(q, noise_px=0.5, rng=np.random.default_rng(8))
    clean, _ = source.features(q)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    # same rng state -> the same noise values as the geometric source adds
    g_noisy, _ = geometric_features(scene, q, noise_px=0.5, rng=np.random.default_rng(7))
    g_clean, _ = geometric_features(scene, q)
    np.testing.assert_allclose(a - clean, g_noisy - g_clean, atol=1e-9)
    with pytest.raises(VmjError, match="random generator"):
        source.features(q, noise_px=0.5)


def test_rows_outside_the_joint_limits_are_refused(scene: Scene) -> None:
    q = np.array([[0.0, 0.6, 0.0, 3.5]])
    with pytest.raises(VmjError, match=r"^joint 4 = 3\.5 rad is outside its limits"):
        image_features(scene, q)
    rows = np.array([[0.0, 0.6, 0.0, 1.3], [0.0, 0.6, 0.0, -1.0]])
    with pytest.raises(VmjError, match=r"^row 1: joint 4 = -1 rad is outside its limits"):
        image_features(scene, rows)
    with pytest.raises(VmjError, match="4 joint angles per row"):
        image_features(scene, np.zeros((2, 3)))
    with pytest.raises(VmjError, match="jobs must be an integer >= 1, got 0"):
        image_features(scene, rows[:1], jobs=0)
    with pytest.raises(VmjError, match="noise_px must be a finite number >= 0, got -1"):
        image_features(scene, rows[:1], noise_px=-1)


# -- worker processes: tied to their parent, quiet, stopped at once on an interrupt -----
_POOL_SCRIPT = """
import os, sys, time
import numpy as np
from vmj.sim.image_source import ImagePool
from vmj.sim.scene import default_scene

scene = default_scene()
lo, hi = scene.region
q = np.random.default_rng(0).uniform(lo, hi, size=(int(sys.argv[1]), 4))
with ImagePool(scene, jobs=2) as pool:
    pool.warm_up()
    print("ready", flush=True)
    try:
        pool.track(q)
    except KeyboardInterrupt:
        print("interrupted", flush=True)
        raise SystemExit(130)
    time.sleep(120)
"""


def _children(pid: int) -> set[int]:
    """The live child processes of ``pid`` (from /proc)."""
    found = set()
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat") as f:
                    fields = f.read().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == pid and fields[0] != "Z":
                found.add(int(entry))
    return found


def _alive(pids: set[int]) -> set[int]:
    out = set()
    for p in pids:
        try:
            with open(f"/proc/{p}/stat") as f:
                if f.read().rsplit(")", 1)[1].split()[0] != "Z":
                    out.add(p)
        except OSError:
            pass
    return out


def _start_pool(rows: int) -> tuple[subprocess.Popen[str], set[int]]:
    proc = subprocess.Popen(
        [sys.executable, "-c", _POOL_SCRIPT, str(rows)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=default_sigint,
    )
    assert proc.stdout is not None
    assert proc.stdout.readline() == "ready\n"
    workers = _children(proc.pid)
    assert len(workers) >= 2  # two workers (and the resource tracker)
    return proc, workers


def _wait_gone(pids: set[int], seconds: float) -> float:
    t0 = time.monotonic()
    while _alive(pids) and time.monotonic() - t0 < seconds:
        time.sleep(0.05)
    return time.monotonic() - t0


linux_only = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")


@pytest.mark.slow
@linux_only
def test_workers_end_when_their_parent_is_killed() -> None:
    proc, workers = _start_pool(1)
    os.kill(proc.pid, signal.SIGKILL)  # no clean-up code runs in the parent
    _, err = proc.communicate(timeout=10)
    assert _wait_gone(workers, 10.0) < 5.0, f"workers still alive: {_alive(workers)}"
    assert "pybullet" not in err


@pytest.mark.slow
@linux_only
def test_ctrl_c_stops_a_busy_pool_at_once() -> None:
    proc, workers = _start_pool(5000)  # minutes of rendering
    time.sleep(0.5)
    t0 = time.monotonic()
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=20)
    assert time.monotonic() - t0 < 3.0
    assert (proc.returncode, out) == (130, "interrupted\n")
    assert "Traceback" not in err and "KeyboardInterrupt" not in err  # workers ignore it
    assert _wait_gone(workers, 5.0) < 2.0


def test_the_watchdog_ends_an_orphan_where_prctl_is_missing() -> None:
    code = (
        "import os, sys, time\n"
        "from vmj.sim import image_source\n"
        "image_source.sys = type('S', (), {'platform': 'other'})()\n"
        "image_source.WATCHDOG_PERIOD = 0.05\n"
        "if os.fork() == 0:\n"
        "    image_source._die_with_parent(os.getppid())\n"
        "    print(os.getpid(), flush=True)\n"
        "    time.sleep(30)\n"
        "    os._exit(0)\n"
        "time.sleep(30)\n"
    )
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    child = int(proc.stdout.readline())
    proc.kill()
    proc.communicate(timeout=10)
    assert _wait_gone({child}, 10.0) < 3.0


@pytest.mark.slow
def test_worker_stdout_is_silenced_and_the_banner_dropped() -> None:
    code = (
        "import numpy as np\n"
        "from vmj.sim.image_source import image_features\n"
        "from vmj.sim.scene import default_scene\n"
        "scene = default_scene()\n"
        "s, vis = image_features(scene, np.tile(scene.nominal, (4, 1)), jobs=2)\n"
        "assert vis.all()\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert (r.returncode, r.stdout, r.stderr) == (0, "", "")
