"""The planar renderer: the board is a plane, so one homography renders it exactly.

:class:`PlanarRenderer` draws the camera image of a :class:`vmj.sim.scene.Scene` in the
:class:`vmj.sim.world.World` around it, without PyBullet: the board's texture (each
marker's ArUco pattern with a dark dot in a white ring at its centre, the fiducial a dot
tracker follows; distractors alike, of unused ids) warped by the homography of the pose
(``cv2.warpPerspective``), the arm and gripper and the occluder drawn over it, sub-frames
averaged for motion blur, the lens distortion applied by ``cv2.remap`` with a map computed
once, then the lighting drift and the noise.  A frame is a pure function of the joint
rows over its exposure, its number and the world: the noise comes from a generator seeded
by ``(world.seed, frame)``.

:meth:`PlanarRenderer.truth` is what a perfect tracker would report: the geometric
features (distortion included) and the markers truly visible, in view and not hidden by
the occluder or the arm, by the same geometry the image is drawn with.
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from vmj._types import Array, BoolArray
from vmj.errors import VmjError
from vmj.sim.arm_shapes import ArmShapes, Pieces
from vmj.sim.features import camera_points, lens_map, lens_pixels
from vmj.sim.robot import check_joint_rows
from vmj.sim.scene import ARUCO_DICTIONARY, Scene
from vmj.sim.world import (
    OCCLUDERS,
    World,
    distractor_places,
    inside_polygon,
    lighting_gain_offset,
    occluder_polygon,
)

__all__ = ["BACKGROUND_GRAY", "INK_GRAY", "PAPER_GRAY", "PlanarRenderer", "board_texture"]

PAPER_GRAY = 230  #: the board
INK_GRAY = 20  #: the markers' black and the dots
BACKGROUND_GRAY = 120  #: behind the board
DICTIONARY_IDS = 50  # DICT_4X4_50: ids 0 .. 49
MODULES = 6  # DICT_4X4: 4 x 4 bits in a one-module border
TEXELS_PER_MODULE = 8  # the texture's resolution
SUPER = 4  # the texture is drawn SUPER times finer, then area-averaged
DOT_RADIUS_MODULES = 0.35  #: the centre dot's radius (modules)
RING_RADIUS_MODULES = 0.7  #: the white ring around it (modules)
MARGIN_MODULES = 2.0  # white board beyond the outermost markers and distractors
NEAR_M = 0.01  # a board corner nearer than this (or behind) is not drawn


def _marker_patch(marker_id: int, side: int) -> NDArray[np.uint8]:
    """The ArUco pattern ``side x side`` with the centre dot in its white ring."""
    dic = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, ARUCO_DICTIONARY))
    img = cv2.aruco.generateImageMarker(dic, int(marker_id), side, borderBits=1)
    patch = np.where(img > 127, PAPER_GRAY, INK_GRAY).astype(np.uint8)
    module = side / MODULES
    c = (side - 1) / 2
    yy, xx = np.mgrid[0:side, 0:side]
    r = np.hypot(xx - c, yy - c)
    patch[r <= RING_RADIUS_MODULES * module] = PAPER_GRAY
    patch[r <= DOT_RADIUS_MODULES * module] = INK_GRAY
    return patch


def board_texture(
    centres_xy: Array, ids: list[int], size: float
) -> tuple[NDArray[np.uint8], Array, float]:
    """The board's texture for markers at board-plane ``centres_xy`` ``(T, 2)`` (m), of
    ``ids`` and side ``size`` (m): the image (uint8), the board coordinates (m) of texel
    (0, 0)'s centre, and the texel's size (m)."""
    texel = size / (MODULES * TEXELS_PER_MODULE)
    margin = size / 2 + MARGIN_MODULES * size / MODULES
    lo = centres_xy.min(axis=0) - margin
    hi = centres_xy.max(axis=0) + margin
    n = np.ceil((hi - lo) / texel).astype(int) + 1
    fine = np.full((n[1] * SUPER, n[0] * SUPER), PAPER_GRAY, dtype=np.uint8)
    side = MODULES * TEXELS_PER_MODULE * SUPER
    for c, mid in zip(centres_xy, ids, strict=True):
        # the patch's centre (fine pixel (side - 1) / 2) lands on the centre's texel place
        ij = (c - lo) / texel * SUPER + (SUPER - 1) / 2 - (side - 1) / 2
        i0, j0 = np.floor(ij + 1e-9).astype(int)
        fu, fv = ij - (i0, j0)
        patch = _marker_patch(mid, side)
        if max(abs(fu), abs(fv)) > 1e-9:  # off the fine grid: shifted by interpolation
            shift = np.array([[1.0, 0.0, fu], [0.0, 1.0, fv]])
            size_ = (side + 1, side + 1)
            patch = np.asarray(
                cv2.warpAffine(patch, shift, size_, borderValue=PAPER_GRAY), np.uint8
            )
        fine[j0 : j0 + patch.shape[0], i0 : i0 + patch.shape[1]] = patch
    tex = cv2.resize(fine, (int(n[0]), int(n[1])), interpolation=cv2.INTER_AREA)
    return np.asarray(tex, dtype=np.uint8), lo, texel


def _snap(xy: Array, lo: Array, texel: float) -> Array:
    """Board coordinates moved onto the texture's grid (whole texels from ``lo``)."""
    return lo + np.rint((xy - lo) / texel) * texel


class PlanarRenderer:
    """The camera image of ``scene`` in ``world`` (see the module's docstring)."""

    def __init__(self, scene: Scene, world: World) -> None:
        if scene.markers is None:
            raise VmjError("the scene has no markers")
        self.scene = scene
        self.world = world
        m = scene.markers
        bx, by = np.asarray(m.board_x), np.asarray(m.board_y)
        c = m.centres_array
        self._origin = c[0]
        rel = c - c[0]
        if np.max(np.abs(rel @ np.cross(bx, by))) > 1e-9:
            raise VmjError("the planar renderer needs every marker on one plane")
        xy = np.column_stack([rel @ bx, rel @ by])
        texel = m.size / (MODULES * TEXELS_PER_MODULE)
        spare = [i for i in range(DICTIONARY_IDS) if i not in m.ids]
        if len(spare) < world.distractors:
            raise VmjError(
                f"{world.distractors} distractors need as many ids the board does not use; "
                f"{ARUCO_DICTIONARY} has {len(spare)} left"
            )
        extra = distractor_places(world, xy, m.size)
        extra = _snap(extra, xy[0], texel)  # drawn on the texture's grid, exactly
        self._xy = np.vstack([xy, extra])  # markers, then distractors
        n_board = len(m.ids)
        ids = list(m.ids) + spare[: extra.shape[0]]
        self.texture, lo, texel = board_texture(self._xy, ids, m.size)
        self._texel = texel
        self._n_markers = n_board
        h, w = self.texture.shape
        # texel (i, j) <-> origin + (lo + texel (i, j)) on the board's axes
        p0 = self._origin + lo[0] * bx + lo[1] * by
        self._frame = np.stack([p0, p0 + bx * texel, p0 + by * texel])
        span = np.array([[0, 0], [w - 1, 0], [w - 1, h - 1], [0, h - 1]], dtype=np.float64)
        self._corners = self._origin + (lo + span * texel) @ np.stack([bx, by])
        self._targets = self._origin + self._xy @ np.stack([bx, by])
        self._pad, self._maps = self._distortion_maps()
        self._bank: NDArray[np.float32] | None = None
        self._arm: ArmShapes | None = None
        L = self._n_markers
        # the truth's points: L centres, 4 L corners, the distractors, frame (3), corners (4)
        self._truth_points = np.vstack(
            [self._targets[:L], m.corners().reshape(-1, 3), self._targets[L:], self._frame,
             self._corners]
        )  # fmt: skip
        self._seen_key = b""
        self._seen_at: tuple[Array, Array, Array] = (np.zeros(0), np.zeros(0), np.zeros(0))

    # -- geometry ------------------------------------------------------------------------
    def _distortion_maps(self) -> tuple[int, Any]:
        """The padding of the undistorted canvas (px) and the ``cv2.remap`` maps from
        the output image to it (``None`` without distortion)."""
        intr = self.scene.intrinsics
        if not intr.distorted:
            return 0, None
        pad, mu, mv = lens_map(intr)
        maps = cv2.convertMaps(mu.astype(np.float32), mv.astype(np.float32), cv2.CV_16SC2)
        return pad, maps

    def homographies(self, rows: Array) -> list[Array | None]:
        """``(3, 3)`` for each joint row ``(S, N)``: texel ``(i, j, 1)`` -> undistorted
        canvas pixel; ``None`` where a board corner is behind (or nearly at) the camera."""
        return [view[0] for view in self._views(rows)]

    def _views(self, rows: Array) -> list[tuple[Array | None, Array, Array]]:
        """For each joint row: its homography (:meth:`homographies`), a point of the
        board's plane and its normal in the camera frame."""
        qa = np.atleast_2d(np.asarray(rows, dtype=np.float64))
        x, y, z = camera_points(self.scene, qa, np.vstack([self._frame, self._corners]))
        return [self._view(x[k], y[k], z[k]) for k in range(qa.shape[0])]

    def _view(self, x: Array, y: Array, z: Array) -> tuple[Array | None, Array, Array]:
        """One row's view from the camera-frame board frame points (3) then corners (4)."""
        intr = self.scene.intrinsics
        K = np.array(
            [
                [intr.fx, 0.0, intr.cx + self._pad],
                [0.0, intr.fy, intr.cy + self._pad],
                [0.0, 0.0, 1.0],
            ]
        )
        p = np.stack([x[:3], y[:3], z[:3]])  # columns: origin, + i, + j
        M = np.column_stack([p[:, 1] - p[:, 0], p[:, 2] - p[:, 0], p[:, 0]])
        H = None if np.min(z[3:7]) <= NEAR_M else K @ M
        return H, p[:, 0], np.cross(M[:, 0], M[:, 1])

    def _seen(self, q: Array) -> tuple[Array, Array, Array]:
        """Camera-frame ``x, y, z`` of every point the truth needs at row ``q`` (marker
        centres, their corners, distractors, the board's frame and corners: one forward
        kinematics for them all), kept for the last row asked."""
        qa = np.asarray(q, dtype=np.float64).reshape(1, -1)
        key = qa.tobytes()
        if self._seen_key != key:
            x, y, z = camera_points(self.scene, qa, self._truth_points)
            self._seen_at = (x[0], y[0], z[0])
            self._seen_key = key
        return self._seen_at

    def _pieces(self, q: Array, point: Array, normal: Array) -> Pieces | None:
        """The arm's pieces at ``q`` in canvas pixels, ``None`` unless the arm is drawn."""
        if not self.world.draw_arm:
            return None
        if self._arm is None:
            self._arm = ArmShapes(self.scene)
        pieces = self._arm.pieces(q, point, normal)
        pieces.quads = pieces.quads + self._pad
        return pieces

    # -- drawing -------------------------------------------------------------------------
    def _canvas(
        self, q: Array, view: tuple[Array | None, Array, Array], t: float
    ) -> NDArray[np.uint8]:
        """One sharp undistorted frame at joint row ``q``: the board by its ``view``
        (:meth:`_views`), the arm's pieces behind it and in front of it, the occluder at
        time ``t`` (frames)."""
        intr = self.scene.intrinsics
        size = (intr.width + 2 * self._pad, intr.height + 2 * self._pad)
        H = view[0]
        pieces = self._pieces(q, view[1], view[2])
        canvas = np.full((size[1], size[0]), BACKGROUND_GRAY, dtype=np.uint8)
        if pieces is not None:
            for quad, gray in zip(
                pieces.quads[~pieces.front], pieces.gray[~pieces.front], strict=True
            ):
                _fill(canvas, quad, int(gray))
        if H is not None:
            self._warp_into(canvas, H, over=pieces is not None)
        if pieces is not None:
            for quad, gray in zip(
                pieces.quads[pieces.front], pieces.gray[pieces.front], strict=True
            ):
                _fill(canvas, quad, int(gray))
        poly = occluder_polygon(self.world, intr.width, intr.height, t)
        if poly is not None:
            shape = OCCLUDERS[self.world.occluder]
            assert shape is not None
            _fill(canvas, poly + self._pad, shape.gray)
        return np.asarray(canvas, dtype=np.uint8)

    def _warp_into(self, canvas: NDArray[np.uint8], H: Array, *, over: bool) -> None:
        """Warp the board into ``canvas`` by ``H``, within the bounding box of its image
        only (a quarter of the image or less: the warp's cost is per pixel written);
        ``over``: onto what is drawn there (else onto the background)."""
        h, w = self.texture.shape
        corners = np.array([[0, w - 1, w - 1, 0], [0, 0, h - 1, h - 1], [1, 1, 1, 1]], float)
        p = H @ corners
        u, v = p[0] / p[2], p[1] / p[2]
        rows, cols = canvas.shape
        x0, x1 = max(int(np.floor(u.min())) - 1, 0), min(int(np.ceil(u.max())) + 2, cols)
        y0, y1 = max(int(np.floor(v.min())) - 1, 0), min(int(np.ceil(v.max())) + 2, rows)
        if x1 <= x0 or y1 <= y0:
            return
        shift = np.array([[1.0, 0.0, -x0], [0.0, 1.0, -y0], [0.0, 0.0, 1.0]]) @ H
        size = (x1 - x0, y1 - y0)
        if over:
            canvas[y0:y1, x0:x1] = cv2.warpPerspective(
                self.texture,
                shift,
                size,
                dst=canvas[y0:y1, x0:x1].copy(),
                flags=cv2.INTER_LINEAR,
                borderMode=cv2.BORDER_TRANSPARENT,
            )
        else:
            canvas[y0:y1, x0:x1] = cv2.warpPerspective(
                self.texture,
                shift,
                size,
                flags=cv2.INTER_LINEAR,
                borderMode=cv2.BORDER_CONSTANT,
                borderValue=BACKGROUND_GRAY,
            )

    def render(self, q_exposure: Array, frame: int) -> NDArray[np.uint8]:
        """``(S, N)`` joint rows at :meth:`World.exposure_offsets` (``S = 1`` without
        blur) -> the ``(H, W)`` uint8 image of frame ``frame``.

        Blur averages the ``S`` sharp sub-frames (a float32 sum of whole gray levels,
        exact; rounded once)."""
        rows = check_joint_rows(self.scene.robot, q_exposure)
        offsets = self.world.exposure_offsets()
        if rows.shape[0] != offsets.size:
            raise VmjError(
                f"expected {offsets.size} joint row(s) over the exposure, got {rows.shape[0]}"
            )
        times = frame + offsets * self.world.fps
        views = self._views(rows)
        if rows.shape[0] == 1:
            img = self._canvas(rows[0], views[0], float(times[0]))
        else:
            acc = np.zeros(self._canvas_shape(), dtype=np.float32)
            for row, view, t in zip(rows, views, times, strict=True):
                cv2.accumulate(self._canvas(row, view, float(t)), acc)
            img = np.asarray(cv2.convertScaleAbs(acc, alpha=1.0 / rows.shape[0]), dtype=np.uint8)
        if self._maps is not None:
            img = np.asarray(cv2.remap(img, self._maps[0], self._maps[1], cv2.INTER_LINEAR))
        return self._finish(img, frame)

    def _canvas_shape(self) -> tuple[int, int]:
        intr = self.scene.intrinsics
        return intr.height + 2 * self._pad, intr.width + 2 * self._pad

    def _finish(self, img: NDArray[np.uint8], frame: int) -> NDArray[np.uint8]:
        """The lighting drift and the noise of frame ``frame`` (rounded, saturated).

        The noise of a frame is a window of a field of independent normal draws made
        once from ``world.seed`` (twice the image's size each way), at an offset drawn
        from ``(world.seed, frame)``: every frame's noise is i.i.d. Gaussian, at the cost
        of one slice instead of 300,000 draws a frame."""
        w = self.world
        gain, offset = lighting_gain_offset(w, float(frame))
        if w.noise_gray == 0 and gain == 1.0 and offset == 0.0:
            return img
        f = img.astype(np.float32)
        if w.noise_gray > 0:
            H, W = img.shape
            dy, dx = np.random.default_rng([w.seed, 2, int(frame)]).integers(0, [H, W])
            noise, amp = self._noise_bank()[dy : dy + H, dx : dx + W], w.noise_gray
        else:
            noise, amp = f, 0.0
        return np.asarray(cv2.addWeighted(f, gain, noise, amp, offset, dtype=cv2.CV_8U))

    def _noise_bank(self) -> NDArray[np.float32]:
        if self._bank is None:
            intr = self.scene.intrinsics
            rng = np.random.default_rng([self.world.seed, 3])
            shape = (2 * intr.height, 2 * intr.width)
            self._bank = rng.standard_normal(shape, dtype=np.float32)
        return self._bank

    # -- truth ---------------------------------------------------------------------------
    def truth(self, q: Array, frame: int) -> tuple[Array, BoolArray]:
        """The true features ``(2L,)`` of the geometric model at ``q`` (distortion
        included) and the true visibility ``(L,)``: in view (every corner in the image,
        the rule of :func:`vmj.sim.features.visibility`) and the centre neither under the
        occluder at the frame's instant nor under the arm (:meth:`hidden`)."""
        intr = self.scene.intrinsics
        L = self._n_markers
        x, y, z = self._seen(q)
        u, v = self._pixels(x[:L], y[:L], z[:L])
        cu, cv = self._pixels(x[L : 5 * L], y[L : 5 * L], z[L : 5 * L])
        W, H = intr.width - 1, intr.height - 1
        cz = z[L : 5 * L]
        with np.errstate(invalid="ignore"):
            inside = (cz > 0) & (cu >= 0) & (cu <= W) & (cv >= 0) & (cv <= H)
        visible = inside.reshape(L, 4).all(axis=1) & (z[:L] > 0) & ~self.hidden(q, frame)
        s = np.zeros(2 * L)
        s[0::2] = np.where(visible, u, 0.0)
        s[1::2] = np.where(visible, v, 0.0)
        return s, visible

    def _pixels(self, x: Array, y: Array, z: Array) -> tuple[Array, Array]:
        """Pixels as the geometric source computes them (pinhole, or through the lens)."""
        intr = self.scene.intrinsics
        if intr.distorted:
            return lens_pixels(intr, x, y, z)
        with np.errstate(divide="ignore", invalid="ignore"):
            inv_z = 1.0 / z
            return intr.fx * x * inv_z + intr.cx, intr.fy * y * inv_z + intr.cy

    def hidden(self, q: Array, frame: int) -> BoolArray:
        """``(L,)``: markers whose centre the occluder (at frame ``frame``'s instant) or
        a piece of the arm in front of the board covers, in the undistorted image where
        both are drawn."""
        intr = self.scene.intrinsics
        L = self._n_markers
        x, y, z = self._seen(q)
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = np.column_stack(
                [intr.fx * x[:L] / z[:L] + intr.cx, intr.fy * y[:L] / z[:L] + intr.cy]
            )
        out = np.zeros(L, dtype=bool)
        poly = occluder_polygon(self.world, intr.width, intr.height, float(frame))
        if poly is not None:
            out |= inside_polygon(uv, poly)
        if self.world.draw_arm:
            k = 5 * L + self._xy.shape[0] - L  # the board's frame and corners
            _, point, normal = self._view(x[k:], y[k:], z[k:])
            pieces = self._pieces(np.asarray(q, dtype=np.float64).ravel(), point, normal)
            assert pieces is not None
            for quad in pieces.quads[pieces.front]:
                out |= inside_polygon(uv, quad - self._pad)
        return np.asarray(out & (z[:L] > 0))

    def targets(self, q: Array, frame: int) -> Array:
        """``(T, 2)`` image positions (distortion included) of everything a tracker could
        lock onto: the ``L`` markers, then the distractors (``nan`` behind the camera)."""
        L, T = self._n_markers, self._xy.shape[0]
        x, y, z = self._seen(q)
        keep = np.r_[0:L, 5 * L : 4 * L + T]
        xs, ys, zs = x[keep], y[keep], z[keep]
        u, v = lens_pixels(self.scene.intrinsics, xs, ys, np.where(zs > 0, zs, np.nan))
        return np.column_stack([u, v])


def _fill(canvas: NDArray[np.uint8], polygon: Array, gray: int) -> None:
    """Fill a convex polygon (float vertices, 1/16 px precision, anti-aliased edges)."""
    shift = 4
    pts = np.rint(polygon * (1 << shift)).astype(np.int32)
    cv2.fillConvexPoly(canvas, pts, int(gray), lineType=cv2.LINE_AA, shift=shift)
