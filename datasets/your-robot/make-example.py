"""Write the example logs of docs/your-robot.md: what a robot of one's own might log.

Two arms, both simulated with vmj's geometric camera model (0.5 px tracking noise) and
written the way a lab's logger would, with their own column names and units:

- ``arm4-log.csv`` (memory, 300 rows) and ``arm4-queries.csv`` (40 rows with the true
  Jacobian): the 4-DOF WAM of the paper, joints in degrees, 8 markers, a time column, a
  ``*_ok`` flag per marker and empty cells for a lost marker; three rows of the memory
  have a logging glitch (an empty joint cell).
- ``arm6-log.npz`` and ``arm6-queries.npz``: a 6-joint arm (a PUMA-like DH table) seeing
  5 markers: N = 6, M = 10; arrays ``t`` (P,), ``q`` (P, 6) rad, ``features`` (P, 10) px,
  ``visible`` (P, 5) and, for the queries, ``J`` (P, 10, 6).

Run from the repository root: ``python datasets/your-robot/make-example.py``.  The same
command writes the same bytes (the NPZ members carry a fixed time stamp).
"""

from __future__ import annotations

import io
import zipfile
from pathlib import Path

import numpy as np

from vmj.sim.features import exact_jacobian, geometric_features
from vmj.sim.robot import RobotModel
from vmj.sim.scene import DEFAULT_MOUNT_RPY, DEFAULT_MOUNT_XYZ, Scene, board_markers, default_scene

HERE = Path(__file__).resolve().parent
NOISE_PX = 0.5

ARM6 = RobotModel(
    name="example-6dof",
    a=(0.0, 0.4318, 0.0203, 0.0, 0.0, 0.0),
    alpha=(np.pi / 2, 0.0, -np.pi / 2, np.pi / 2, -np.pi / 2, 0.0),
    d=(0.0, 0.0, 0.15005, 0.4318, 0.0, 0.0),
    theta_offset=(0.0,) * 6,
    lower=(-2.8,) * 6,
    upper=(2.8,) * 6,
    tool_d=0.1,
)
ARM6_NOMINAL = (0.0, -0.6, 0.3, 0.0, 0.5, 0.0)
ARM6_HALF_WIDTH = 0.05
LAYOUT5 = ((-0.05, -0.04), (0.05, -0.04), (0.0, 0.0), (-0.05, 0.04), (0.05, 0.04))


def arm6_scene() -> Scene:
    markers = board_markers(
        ARM6, ARM6_NOMINAL, DEFAULT_MOUNT_XYZ, DEFAULT_MOUNT_RPY, layout=LAYOUT5
    )
    nominal = np.asarray(ARM6_NOMINAL)
    return Scene(
        robot=ARM6,
        markers=markers,
        nominal=ARM6_NOMINAL,
        region_lower=tuple(map(float, nominal - ARM6_HALF_WIDTH)),
        region_upper=tuple(map(float, nominal + ARM6_HALF_WIDTH)),
    )


def sample(scene: Scene, n: int, rng: np.random.Generator) -> tuple[np.ndarray, ...]:
    lo, hi = scene.region
    q = rng.uniform(lo, hi, (n, scene.n_joints))
    s, vis = geometric_features(scene, q, NOISE_PX, rng)
    return q, s, vis


def arm4_header(L: int, N: int, reference: bool) -> list[str]:
    cols = ["time_s", *[f"joint_{j + 1}_deg" for j in range(N)]]
    cols += [f"mk{m}_{c}" for m in range(L) for c in "uv"]
    cols += [f"mk{m}_ok" for m in range(L)]
    if reference:
        cols += [f"dmk{m}_{c}_dq{j + 1}" for m in range(L) for c in "uv" for j in range(N)]
    return cols


def write_arm4(path: Path, q: np.ndarray, s: np.ndarray, vis: np.ndarray, J: np.ndarray | None,
               glitches: tuple[int, ...] = ()) -> None:  # fmt: skip
    P, N = q.shape
    L = vis.shape[1]
    lines = [",".join(arm4_header(L, N, J is not None))]
    deg = np.degrees(q)
    for i in range(P):
        cells = [f"{i / 30:.3f}"]
        cells += ["" if (i in glitches and j == 2) else f"{deg[i, j]:.6f}" for j in range(N)]
        cells += ["" if not vis[i, k // 2] else f"{s[i, k]:.4f}" for k in range(2 * L)]
        cells += ["1" if v else "0" for v in vis[i]]
        if J is not None:
            cells += [f"{x:.6g}" for x in J[i].ravel()]
        lines.append(",".join(cells))
    path.write_text("\n".join(lines) + "\n")


def write_npz(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """An NPZ file (as np.savez) with fixed member time stamps: the same bytes every run."""
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as z:
        for name, array in arrays.items():
            buf = io.BytesIO()
            np.lib.format.write_array(buf, np.ascontiguousarray(array), allow_pickle=False)
            info = zipfile.ZipInfo(f"{name}.npy", date_time=(2026, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            z.writestr(info, buf.getvalue())


def main() -> None:
    rng = np.random.default_rng(2010)
    scene4 = default_scene()
    q, s, vis = sample(scene4, 300, rng)
    write_arm4(HERE / "arm4-log.csv", q, s, vis, None, glitches=(41, 142, 243))
    q, s, vis = sample(scene4, 40, rng)
    write_arm4(HERE / "arm4-queries.csv", q, s, vis, exact_jacobian(scene4, q))

    scene6 = arm6_scene()
    for name, n, reference in (("arm6-log", 300, False), ("arm6-queries", 40, True)):
        q, s, vis = sample(scene6, n, rng)
        arrays = {"t": np.arange(n) / 30.0, "q": q, "features": s, "visible": vis}
        if reference:
            arrays["J"] = exact_jacobian(scene6, q)
        write_npz(HERE / f"{name}.npz", arrays)


if __name__ == "__main__":
    main()
