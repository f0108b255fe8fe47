"""The PyBullet world: the arm from its DH table, the marker board, the eye-in-hand camera.

One :class:`Simulation` owns one PyBullet client (``p.DIRECT``, headless) and passes
``physicsClientId`` to every call, so several simulations can live in one process.
Nothing here steps dynamics: joints are set kinematically (``resetJointState``) and
the camera image is rendered with the software TinyRenderer.

Camera conventions (see ``docs/simulation.md``):

* The camera frame is OpenCV's: x right, y down, z along the optical axis; the pixel
  ``(u, v)`` is column ``u``, row ``v`` and the centre of the top-left pixel is
  ``(0, 0)``, so ``u = fx x / z + cx`` (as in :mod:`vmj.sim.camera`).
* The OpenGL view frame has y up and looks along -z: ``V = diag(1, -1, -1, 1) T_cam_world``.
* TinyRenderer maps NDC ``[-1, 1]`` onto ``[0, W]`` and samples pixel ``i`` at the
  viewport coordinate ``i`` itself (no half-pixel offset); it then flips the image
  vertically, so output row ``v`` is the sample at viewport ``y = H - 1 - v``.  Hence
  ``x_ndc = 2 u / W - 1`` and ``y_ndc = 1 - 2 (v + 1) / H``, which fixes the
  projection matrix of :func:`projection_matrix` exactly from the intrinsics.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from dataclasses import replace
from pathlib import Path
from types import TracebackType
from typing import Any

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from vmj._types import Array
from vmj.errors import VmjError
from vmj.params import Interval, check
from vmj.sim._quiet import stdout_to_stderr
from vmj.sim.features import lens_map
from vmj.sim.render_arm import load_urdf_arm, pose_to_pybullet
from vmj.sim.robot import RobotModel, check_joint_rows, urdf
from vmj.sim.scene import ARUCO_DICTIONARY, Intrinsics, Scene
from vmj.sim.urdf import UrdfArm
from vmj.sim.urdf_meshes import check_meshes

with stdout_to_stderr():  # pybullet prints its build time on C-level stdout at import
    import pybullet as pb

__all__ = [
    "SUPERSAMPLE",
    "Simulation",
    "marker_texture",
    "projection_matrix",
    "view_matrix",
    "write_urdf",
]

#: rule of ``supersample`` (:mod:`vmj.params`): render ``k x k`` pixels per image pixel
SUPERSAMPLE = (Interval(int, 1, 8),)

NEAR = 0.01
FAR = 5.0
MARKER_BITS = 4  # DICT_4X4_*: 4 x 4 data bits ...
MARKER_BORDER_BITS = 1  # ... inside a one-module black border: 6 modules across
MODULE_TEXELS = 16  # texture pixels per module: edges fall exactly on texel boundaries
QUIET_ZONE_MODULES = 1.0  # white margin around each marker, in modules

# OpenCV camera frame -> OpenGL view frame (y up, looking along -z).
_CV_TO_GL = np.diag([1.0, -1.0, -1.0, 1.0])


def view_matrix(T_world_cam: Array) -> Array:
    """OpenGL view matrix ``(4, 4)`` (world -> GL eye) of an OpenCV-convention camera pose."""
    T = np.asarray(T_world_cam, dtype=np.float64)
    R = T[:3, :3]
    t = T[:3, 3]
    T_cam_world = np.eye(4)
    T_cam_world[:3, :3] = R.T
    T_cam_world[:3, 3] = -R.T @ t
    return _CV_TO_GL @ T_cam_world


def projection_matrix(
    intr: Intrinsics, near: float = NEAR, far: float = FAR, supersample: int = 1
) -> Array:
    """OpenGL projection matrix ``(4, 4)`` reproducing the pinhole ``intr`` in TinyRenderer.

    With ``supersample = k`` the matrix is for a ``k W x k H`` render whose ``k x k``
    pixel blocks average to the ``W x H`` image: ``f' = k f``, ``c' = k c + (k - 1) / 2``.
    """
    k = int(supersample)
    W, H = intr.width * k, intr.height * k
    fx, fy = intr.fx * k, intr.fy * k
    cx = intr.cx * k + (k - 1) / 2
    cy = intr.cy * k + (k - 1) / 2
    P = np.zeros((4, 4))
    P[0, 0] = 2 * fx / W
    P[0, 2] = 1 - 2 * cx / W
    P[1, 1] = 2 * fy / H
    P[1, 2] = 2 * (cy + 1) / H - 1
    P[2, 2] = -(far + near) / (far - near)
    P[2, 3] = -2 * far * near / (far - near)
    P[3, 2] = -1.0
    return P


def write_urdf(scene: Scene, path: str | os.PathLike[str]) -> Path:
    """Write the URDF of ``scene.robot`` with the camera link of ``scene.T_tool_cam``."""
    out = Path(path)
    if not isinstance(scene.robot, RobotModel):
        raise VmjError(f"{scene.robot.name!r} is read from a URDF: it has no generated one")
    mount = scene.T_tool_cam if scene.camera == "hand" else None
    out.write_text(urdf(scene.robot, mount))
    return out


def marker_texture(marker_id: int, border_texels: int, dictionary: str = ARUCO_DICTIONARY) -> Any:
    """The printed marker: black-bordered ArUco pattern with a white margin, uint8."""
    dic = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dictionary))
    side = (MARKER_BITS + 2 * MARKER_BORDER_BITS) * MODULE_TEXELS
    img = cv2.aruco.generateImageMarker(dic, int(marker_id), side, borderBits=MARKER_BORDER_BITS)
    b = int(border_texels)
    return cv2.copyMakeBorder(img, b, b, b, b, cv2.BORDER_CONSTANT, value=255)


def _quiet_zone_texels(scene: Scene) -> int:
    """White margin (texels) around each marker, shrunk so coplanar quads never overlap."""
    assert scene.markers is not None
    m = scene.markers
    modules = MARKER_BITS + 2 * MARKER_BORDER_BITS
    texel = m.size / (modules * MODULE_TEXELS)
    margin = QUIET_ZONE_MODULES * m.size / modules
    bx, by = np.asarray(m.board_x), np.asarray(m.board_y)
    bz = np.cross(bx, by)
    c = m.centres_array
    for i in range(m.n):
        for j in range(i + 1, m.n):
            d = c[j] - c[i]
            if abs(d @ bz) > 1e-3:
                continue  # not on the same plane: no z-fighting
            gap = max(abs(d @ bx), abs(d @ by)) - m.size
            if gap <= 0:
                raise VmjError(f"markers {m.ids[i]} and {m.ids[j]} overlap on the board")
            margin = min(margin, 0.5 * gap)
    return int(np.floor(margin / texel + 1e-9))


class _Lens:
    """The lens's distortion as a remap of a pinhole render padded to the wider field it
    sees (:func:`vmj.sim.features.lens_map`); nothing at all without distortion."""

    def __init__(self, intr: Intrinsics) -> None:
        self.pinhole = intr
        self._maps: tuple[Any, Any] | None = None
        if intr.distorted:
            pad, mu, mv = lens_map(intr)
            self.pinhole = replace(
                intr,
                width=intr.width + 2 * pad,
                height=intr.height + 2 * pad,
                cx=intr.cx + pad,
                cy=intr.cy + pad,
                k1=0.0,
                k2=0.0,
            )
            self._maps = cv2.convertMaps(mu.astype(np.float32), mv.astype(np.float32), cv2.CV_16SC2)

    def apply(self, gray: NDArray[np.uint8]) -> NDArray[np.uint8]:
        if self._maps is None:
            return gray
        return np.asarray(cv2.remap(gray, self._maps[0], self._maps[1], cv2.INTER_LINEAR))


class Simulation:
    """A headless PyBullet world holding the arm and the marker board.

    Use as a context manager (or call :meth:`close`).  Links rigidly attached to the
    camera (everything after the last revolute joint: flange, tool, camera) are not
    drawn: they sit at a fixed place in the image and the geometric source does not
    model them; see ``docs/simulation.md``.
    """

    def __init__(self, scene: Scene, supersample: int = 1, hide_camera_links: bool = True) -> None:
        if scene.markers is None:
            raise VmjError("the scene has no markers")
        check("supersample", supersample, SUPERSAMPLE)
        check_meshes(scene.robot)  # before PyBullet's own "Cannot load URDF file."
        self.scene = scene
        self.supersample = int(supersample)
        self._cid = -1
        self._cid = pb.connect(pb.DIRECT)
        if self._cid < 0:
            raise VmjError("could not start a PyBullet client")
        tmp = tempfile.mkdtemp(prefix="vmj-sim-")
        try:
            self._robot = self._load_robot(Path(tmp))
            self._markers = self._load_markers(Path(tmp))
        except Exception:
            self.close()
            raise
        finally:
            # Everything is read into memory at load time: the files can go at once.
            shutil.rmtree(tmp, ignore_errors=True)
        if hide_camera_links:
            for link in self._rigid_with_camera:
                pb.changeVisualShape(
                    self._robot, link, rgbaColor=[1, 1, 1, 0], physicsClientId=self._cid
                )
        self._lens = _Lens(scene.intrinsics)
        self._view_proj = projection_matrix(self._lens.pinhole, supersample=self.supersample)

    # -- setup -------------------------------------------------------------------------
    def _load_robot(self, tmp: Path) -> int:
        cid = self._cid
        self._link_names: dict[str, int] = {"link0": -1}
        self._revolute: list[int] = []
        if isinstance(self.scene.robot, UrdfArm):
            loaded = load_urdf_arm(cid, self.scene.robot)
            self._link_names, self._revolute, self._rigid_with_camera = loaded[1:4]
            self._tip_link = loaded[4]
            self._camera_link = -2  # none: the tip's pose times the mount
            return loaded[0]
        path = write_urdf(self.scene, tmp / "robot.urdf")
        body = int(pb.loadURDF(str(path), useFixedBase=True, physicsClientId=cid))
        n = pb.getNumJoints(body, physicsClientId=cid)
        for j in range(n):
            info = pb.getJointInfo(body, j, physicsClientId=cid)
            self._link_names[info[12].decode()] = j
            if info[2] == pb.JOINT_REVOLUTE:
                self._revolute.append(j)
        if len(self._revolute) != self.scene.n_joints:
            raise VmjError(
                f"the URDF has {len(self._revolute)} revolute joints, "
                f"the robot model {self.scene.n_joints}"
            )
        if "camera" not in self._link_names and self.scene.camera == "hand":
            raise VmjError("the URDF has no camera link")
        self._camera_link = self._link_names.get("camera", -2)
        self._tip_link = self._link_names["tool"]
        last = self._revolute[-1]
        self._rigid_with_camera = [j for j in range(n) if j >= last]
        return body

    def _load_markers(self, tmp: Path) -> list[int]:
        cid = self._cid
        m = self.scene.markers
        assert m is not None
        border = _quiet_zone_texels(self.scene)
        modules = MARKER_BITS + 2 * MARKER_BORDER_BITS
        half = 0.5 * m.size * (modules * MODULE_TEXELS + 2 * border) / (modules * MODULE_TEXELS)
        bx, by = np.asarray(m.board_x), np.asarray(m.board_y)
        front = -np.cross(bx, by)  # the printed side faces the camera (away from +z_cam)
        bodies = []
        for k, (centre, mid) in enumerate(zip(m.centres_array, m.ids, strict=True)):
            png = tmp / f"marker{k}.png"
            if not cv2.imwrite(str(png), marker_texture(mid, border)):
                raise VmjError(f"could not write the texture of marker {mid}")
            # corners in ArUco order (board x right, y down): TL, TR, BR, BL;
            # texture v = 1 is the top row of the PNG.
            signs = ((-1, -1), (1, -1), (1, 1), (-1, 1))
            verts = [centre + half * (sx * bx + sy * by) for sx, sy in signs]
            obj = tmp / f"marker{k}.obj"
            lines = [f"v {v[0]:.17g} {v[1]:.17g} {v[2]:.17g}" for v in verts]
            lines += ["vt 0 1", "vt 1 1", "vt 1 0", "vt 0 0"]
            lines.append(f"vn {front[0]:.17g} {front[1]:.17g} {front[2]:.17g}")
            # TinyRenderer culls back faces: wind counter-clockwise as seen from the front.
            lines += ["f 1/1/1 3/3/1 2/2/1", "f 1/1/1 4/4/1 3/3/1", ""]
            obj.write_text("\n".join(lines))
            shape = pb.createVisualShape(pb.GEOM_MESH, fileName=str(obj), physicsClientId=cid)
            if shape < 0:
                raise VmjError(f"PyBullet could not load the quad of marker {mid}")
            body = pb.createMultiBody(baseMass=0, baseVisualShapeIndex=shape, physicsClientId=cid)
            tex = pb.loadTexture(str(png), physicsClientId=cid)
            if tex < 0:
                raise VmjError(f"PyBullet could not load the texture of marker {mid}")
            pb.changeVisualShape(
                body, -1, textureUniqueId=tex, rgbaColor=[1, 1, 1, 1], physicsClientId=cid
            )
            bodies.append(int(body))
        return bodies

    # -- lifetime ----------------------------------------------------------------------
    def close(self) -> None:
        if self._cid >= 0:
            try:
                pb.disconnect(physicsClientId=self._cid)
            finally:
                self._cid = -1

    def __enter__(self) -> Simulation:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def __del__(self) -> None:
        with contextlib.suppress(Exception):  # interpreter shutdown: pybullet may be gone
            self.close()

    def _client(self) -> int:
        if self._cid < 0:
            raise VmjError("the simulation is closed")
        return self._cid

    # -- state -------------------------------------------------------------------------
    @property
    def robot_id(self) -> int:
        return self._robot

    @property
    def marker_ids(self) -> list[int]:
        return list(self._markers)

    @property
    def link_names(self) -> list[str]:
        return list(self._link_names)

    def joint_limits(self) -> tuple[Array, Array]:
        """Lower and upper limits of the revolute joints as PyBullet read them from the URDF."""
        cid = self._client()
        info = [pb.getJointInfo(self._robot, j, physicsClientId=cid) for j in self._revolute]
        return np.array([i[8] for i in info]), np.array([i[9] for i in info])

    def set_joints(self, q: ArrayLike) -> None:
        """Put the arm at ``q`` ``(N,)``; raises :class:`VmjError` outside the joint limits."""
        cid = self._client()
        qa = check_joint_rows(self.scene.robot, q)
        if qa.shape[0] != 1:
            raise VmjError(f"expected one pose, got {qa.shape[0]} rows of joint angles")
        for j, angle in zip(self._revolute, qa[0], strict=True):
            pb.resetJointState(self._robot, j, float(angle), physicsClientId=cid)
        if self.scene.camera == "world":  # the board rides on the tool
            pos, orn = pose_to_pybullet(self._tool_pose())
            for body in self._markers:
                pb.resetBasePositionAndOrientation(body, pos, orn, physicsClientId=cid)

    def _pose(self, link: int) -> Array:
        cid = self._client()
        if link < 0:
            pos, orn = pb.getBasePositionAndOrientation(self._robot, physicsClientId=cid)
        else:
            state = pb.getLinkState(
                self._robot, link, computeForwardKinematics=True, physicsClientId=cid
            )
            pos, orn = state[4], state[5]  # URDF link frame (not the inertial frame)
        T = np.eye(4)
        T[:3, :3] = np.asarray(pb.getMatrixFromQuaternion(orn, physicsClientId=cid)).reshape(3, 3)
        T[:3, 3] = pos
        return T

    def _tool_pose(self) -> Array:
        """The tool (flange) frame: the tip link's pose times a URDF arm's ``tool``."""
        T = self._pose(self._tip_link)
        if isinstance(self.scene.robot, UrdfArm):
            T = T @ np.asarray(self.scene.robot.tool, dtype=np.float64).reshape(4, 4)
        return T

    def link_poses(self, q: Array) -> dict[str, Array]:
        """World poses ``(4, 4)`` of every link (``link0`` .. ``link4``, ``frame4``, ``tool``,
        ``camera``) at ``q``, by PyBullet's own forward kinematics."""
        self.set_joints(q)
        return {name: self._pose(link) for name, link in self._link_names.items()}

    def camera_pose(self, q: Array) -> Array:
        """World pose of the camera at ``q`` (OpenCV convention: z is the optical axis)."""
        self.set_joints(q)
        if self.scene.camera == "world":
            return self.scene.T_world_cam
        if self._camera_link == -2:
            return self._tool_pose() @ self.scene.T_tool_cam
        return self._pose(self._camera_link)

    # -- rendering ---------------------------------------------------------------------
    def render_from(self, T_world_cam: Array) -> NDArray[np.uint8]:
        """Grayscale image ``(H, W)`` uint8 seen by a camera at ``T_world_cam``."""
        cid = self._client()
        intr = self._lens.pinhole
        k = self.supersample
        W, H = intr.width * k, intr.height * k
        view = view_matrix(T_world_cam)
        _, _, rgba, _, _ = pb.getCameraImage(
            W,
            H,
            viewMatrix=view.T.ravel().tolist(),  # OpenGL: column-major
            projectionMatrix=self._view_proj.T.ravel().tolist(),
            renderer=pb.ER_TINY_RENDERER,
            shadow=0,
            lightAmbientCoeff=1.0,  # flat, unlit: texture values come through unchanged
            lightDiffuseCoeff=0.0,
            lightSpecularCoeff=0.0,
            flags=pb.ER_NO_SEGMENTATION_MASK,
            physicsClientId=cid,
        )
        rgb = np.asarray(rgba, dtype=np.uint8).reshape(H, W, 4)[..., :3]
        gray = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2GRAY)
        if k > 1:
            mean = gray.reshape(intr.height, k, intr.width, k).mean(axis=(1, 3))
            gray = np.rint(mean).astype(np.uint8)
        return self._lens.apply(np.asarray(gray, dtype=np.uint8))

    def render(self, q: Array) -> NDArray[np.uint8]:
        """Grayscale image ``(H, W)`` uint8 of the eye-in-hand camera with the arm at ``q``."""
        return self.render_from(self.camera_pose(q))
