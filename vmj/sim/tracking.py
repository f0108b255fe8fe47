"""Marker tracking: a grayscale image in, marker centres out (OpenCV ArUco, no PyBullet).

The detector finds the quadrilateral outline of each ArUco marker, decodes its id
and refines the four corners to sub-pixel accuracy (``cv2.cornerSubPix``).  The
marker centre is the intersection of the quad's diagonals: a projective map sends
the square's centre (the intersection of *its* diagonals) to the intersection of
the image diagonals, so this point is the exact perspective image of the centre.
The mean of the four corners is not: under perspective it is pulled towards the
nearer, larger side of the marker.  For a 30 mm marker 0.6 m from an f = 800 px
camera the error is 0.16 px at a 20 degree tilt and 0.24 px at 45 degrees; in the
default scene (board within 7 degrees of fronto-parallel) 0.03 px median, 0.07 max.

A marker that is not found (out of view, cut by the image border, too small,
occluded, undecodable) gets ``visible = False`` and both coordinates 0: the
paper's convention for a lost feature.
"""

from __future__ import annotations

from functools import lru_cache
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from vmj._types import Array, BoolArray
from vmj.errors import VmjError
from vmj.sim.scene import ARUCO_DICTIONARY

__all__ = ["DEFAULT_DICTIONARY", "detect_corners", "detect_markers", "make_detector", "quad_centre"]

#: the dictionary the detector decodes unless told otherwise: the board's
DEFAULT_DICTIONARY = ARUCO_DICTIONARY


def quad_centre(corners: Array) -> Array:
    """Intersection of the diagonals (corner 0 - corner 2, corner 1 - corner 3).

    ``corners`` ``(..., 4, 2)`` in order around the quad; returns ``(..., 2)``.  For
    a degenerate quad (parallel diagonals) the mean of the corners is returned.
    """
    c = np.asarray(corners, dtype=np.float64)
    p0, p1, p2, p3 = c[..., 0, :], c[..., 1, :], c[..., 2, :], c[..., 3, :]
    d1 = p2 - p0
    d2 = p3 - p1
    w = p1 - p0
    # p0 + t d1 = p1 + s d2  ->  t = cross(w, d2) / cross(d1, d2)
    den = d1[..., 0] * d2[..., 1] - d1[..., 1] * d2[..., 0]
    num = w[..., 0] * d2[..., 1] - w[..., 1] * d2[..., 0]
    ok = np.abs(den) > 1e-12 * np.maximum(1.0, np.sum(d1 * d1, axis=-1))
    t = np.where(ok, num / np.where(ok, den, 1.0), 0.0)
    centre = p0 + t[..., None] * d1
    return np.where(ok[..., None], centre, c.mean(axis=-2))


def _dictionary(dictionary: str | Any) -> Any:
    if not isinstance(dictionary, str):
        return dictionary
    code = getattr(cv2.aruco, dictionary, None)
    if not isinstance(code, int) or not dictionary.startswith("DICT_"):
        raise VmjError(f"unknown ArUco dictionary {dictionary!r} (expected e.g. 'DICT_4X4_50')")
    return cv2.aruco.getPredefinedDictionary(code)


@lru_cache(maxsize=8)
def _detector(dictionary: str) -> Any:
    return make_detector(dictionary)


def make_detector(dictionary: str | Any = DEFAULT_DICTIONARY) -> Any:
    """An ``cv2.aruco.ArucoDetector`` with sub-pixel corner refinement."""
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    params.cornerRefinementWinSize = 5
    params.cornerRefinementMaxIterations = 100
    params.cornerRefinementMinAccuracy = 0.001
    return cv2.aruco.ArucoDetector(_dictionary(dictionary), params)


def detect_corners(
    gray: NDArray[np.uint8],
    ids: tuple[int, ...] | list[int] | NDArray[np.int_],
    dictionary: str | Any = DEFAULT_DICTIONARY,
) -> tuple[Array, BoolArray]:
    """Refined corners ``(L, 4, 2)`` (ArUco order: top-left, top-right, bottom-right,
    bottom-left of the printed marker) and detection flags ``(L,)`` for the markers
    ``ids``, in that order.  Undetected markers have corners 0.

    Detections of ids not in ``ids`` are ignored; if an id is detected more than once
    (a mistake of the decoder), the detection with the largest outline is kept.
    """
    img = np.asarray(gray)
    if img.ndim != 2 or img.dtype != np.uint8:
        raise VmjError(
            f"expected a 2-D uint8 grayscale image, got {img.dtype} of shape {img.shape}"
        )
    wanted = [int(i) for i in np.asarray(ids).ravel()]
    detector = _detector(dictionary) if isinstance(dictionary, str) else make_detector(dictionary)
    found, found_ids, _ = detector.detectMarkers(img)
    L = len(wanted)
    corners = np.zeros((L, 4, 2))
    visible = np.zeros(L, dtype=bool)
    if found_ids is None:
        return corners, visible
    index = {mid: k for k, mid in enumerate(wanted)}
    best_area = np.zeros(L)
    for quad, mid in zip(found, np.asarray(found_ids).ravel(), strict=True):
        k = index.get(int(mid))
        if k is None:
            continue
        q = np.asarray(quad, dtype=np.float64).reshape(4, 2)
        area = abs(float(cv2.contourArea(q.astype(np.float32))))
        if not visible[k] or area > best_area[k]:
            corners[k] = q
            visible[k] = True
            best_area[k] = area
    return corners, visible


def detect_markers(
    gray: NDArray[np.uint8],
    ids: tuple[int, ...] | list[int] | NDArray[np.int_],
    dictionary: str | Any = DEFAULT_DICTIONARY,
) -> tuple[Array, BoolArray]:
    """Marker centres ``uv`` ``(L, 2)`` and ``visible`` ``(L,)`` for markers ``ids``.

    The centre is the intersection of the refined quad's diagonals; markers not
    detected have ``visible = False`` and ``uv = (0, 0)``.
    """
    corners, visible = detect_corners(gray, ids, dictionary)
    uv = np.where(visible[:, None], quad_centre(corners), 0.0)
    return uv, visible
