"""The per-step log of a closed loop: one row a step, grown as the run goes.

A run of ``--steps 100000000`` that converges after 120 steps holds 121 rows, not a
hundred million: the buffers start small and double when full (amortised constant
time a row, memory at most twice the rows appended).  :meth:`RunLog.columns` gives
the columns of the run log file (:func:`vmj.data.io.write_table`): names, order and
dtypes are the file's contract.

Pure: arrays only, no I/O.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from vmj._types import Array, BoolArray
from vmj.servo.options import NO_ESTIMATE
from vmj.sim.scene import CAMERA_HZ

__all__ = ["RunLog"]

#: per-step buffers: name -> (width: "N" joints, "M" features, "L" markers, or "" for one
#: value; dtype; the value of a row before anything is recorded)
_BUFFERS: dict[str, tuple[str, type, Any]] = {
    "q": ("N", np.float64, np.nan),
    "s": ("M", np.float64, np.nan),
    "visible": ("L", np.bool_, False),
    "dq": ("N", np.float64, 0.0),
    "leg": ("", np.int64, 0),
    "memory_size": ("", np.int64, 0),
    "image_error_px": ("", np.float64, np.nan),
    "cond": ("", np.float64, np.nan),
    "n_inliers": ("", np.int64, -1),
    "iterations": ("", np.int64, -1),
    "status": ("", np.int8, NO_ESTIMATE),
    "outlier": ("", np.bool_, False),
    "clamped": ("", np.bool_, False),
    "limited": ("", np.bool_, False),
    "seen_s": ("M", np.float64, np.nan),
    "seen_visible": ("L", np.bool_, False),
    "weight": ("L", np.float64, np.nan),
    "seen_error_px": ("", np.float64, np.nan),
    "control_error_px": ("", np.float64, np.nan),
    "measurement_outlier": ("", np.bool_, False),
    "damping": ("", np.float64, np.nan),
    "gain": ("", np.float64, np.nan),
}


class RunLog:
    """The rows of one run.

    :meth:`append` starts a step's row with what the camera sees; :meth:`command`
    completes it with the command sent.  A row without a command (the final row, the
    first row of a new leg) keeps the defaults: no motion (``dq = 0``), ``cond`` NaN,
    ``n_inliers``/``iterations`` -1, ``status`` :data:`~vmj.servo.options.NO_ESTIMATE`.
    """

    def __init__(self, n_joints: int, n_features: int, capacity: int = 64) -> None:
        if capacity < 1:
            raise ValueError(f"capacity must be >= 1, got {capacity}")
        self.n_joints = n_joints
        self.n_features = n_features
        self.n_markers = n_features // 2
        self._n = 0
        self._buf = {name: self._new(name, capacity) for name in _BUFFERS}

    def _new(self, name: str, rows: int) -> NDArray[Any]:
        width, dtype, fill = _BUFFERS[name]
        widths = {"N": self.n_joints, "M": self.n_features, "L": self.n_markers}
        shape = (rows, widths[width]) if width else (rows,)
        return np.full(shape, fill, dtype=dtype)

    def _grow(self) -> None:
        rows = 2 * self.capacity
        for name, old in self._buf.items():
            new = self._new(name, rows)
            new[: self._n] = old[: self._n]
            self._buf[name] = new

    @property
    def capacity(self) -> int:
        """Rows the buffers hold before they grow again."""
        return int(self._buf["leg"].shape[0])

    @property
    def nbytes(self) -> int:
        """Bytes held by the buffers."""
        return sum(int(b.nbytes) for b in self._buf.values())

    def __len__(self) -> int:
        return self._n

    def append(
        self,
        q: Array,
        s: Array,
        visible: BoolArray,
        leg: int,
        memory_size: int,
        error: float,
        seen: tuple[Array, BoolArray, float] | None = None,
        *,
        control_error: float | None = None,
        weights: Array | None = None,
        measurement_outlier: bool = False,
    ) -> None:
        """Start a row: joints, true features and markers, leg, memory size, image error.

        ``seen`` is what the controller saw ``(s, visible, error)`` (default: the
        truth), ``control_error`` the error the law judged (default: the seen error),
        ``weights`` the markers' weights in the law (default: 1 for the markers seen).
        """
        if self._n == self.capacity:
            self._grow()
        i = self._n
        b = self._buf
        b["q"][i] = q
        b["s"][i] = s
        b["visible"][i] = visible
        b["leg"][i] = leg
        b["memory_size"][i] = memory_size
        b["image_error_px"][i] = error
        s_seen, vis_seen, seen_error = (s, visible, error) if seen is None else seen
        b["seen_s"][i] = s_seen
        b["seen_visible"][i] = vis_seen
        b["seen_error_px"][i] = seen_error
        b["control_error_px"][i] = seen_error if control_error is None else control_error
        b["weight"][i] = np.asarray(vis_seen, dtype=np.float64) if weights is None else weights
        b["measurement_outlier"][i] = measurement_outlier
        self._n += 1

    def set_weights(self, weights: Array) -> None:
        """Replace the last row's marker weights (those the command used)."""
        self._buf["weight"][self._n - 1] = weights

    def command(
        self,
        dq: Array,
        cond: float,
        n_inliers: int,
        iterations: int,
        status: int,
        *,
        outlier: bool,
        clamped: bool,
        limited: bool,
        damping: float = float("nan"),
        gain: float = float("nan"),
    ) -> None:
        """Complete the last row with the command sent and the estimate it came from
        (``damping``: the law's ``mu``, ``gain``: the gain it used)."""
        if self._n == 0:
            raise ValueError("command before the first row")
        i = self._n - 1
        b = self._buf
        b["dq"][i] = dq
        b["cond"][i] = cond
        b["n_inliers"][i] = n_inliers
        b["iterations"][i] = iterations
        b["status"][i] = status
        b["outlier"][i] = outlier
        b["clamped"][i] = clamped
        b["limited"][i] = limited
        b["damping"][i] = damping
        b["gain"][i] = gain

    def view(self, name: str) -> NDArray[Any]:
        """The recorded rows of one buffer (a read-only view), e.g. ``view("q")`` ``(n, N)``."""
        v = self._buf[name][: self._n]
        v.flags.writeable = False
        return v

    @property
    def n_commands(self) -> int:
        """Rows with a command (an estimate was asked for)."""
        return int(np.count_nonzero(self.view("status") != NO_ESTIMATE))

    def columns(
        self, estimator: str, position_error_m: Array, first_frame: int = 0
    ) -> dict[str, NDArray[Any]]:
        """The run log's columns, in the file's order (one value per row).

        ``first_frame`` is the camera frame of step 0 (the probing frames before it):
        ``frame = first_frame + step`` and ``t = frame / CAMERA_HZ`` count every frame.
        """
        n = self._n
        if np.shape(position_error_m) != (n,):
            raise ValueError(f"position_error_m must have shape ({n},)")
        v = self.view
        frame = first_frame + np.arange(n, dtype=np.int64)
        cols: dict[str, NDArray[Any]] = {
            "step": np.arange(n, dtype=np.int64),
            "frame": frame,
            "t": frame.astype(np.float64) / CAMERA_HZ,
            "leg": v("leg").copy(),
        }
        for name, width in (("q", self.n_joints), ("s", self.n_features)):
            for j in range(width):
                cols[f"{name}_{j}"] = v(name)[:, j].copy()
        for i in range(self.n_markers):
            cols[f"visible_{i}"] = v("visible")[:, i].copy()
        for j in range(self.n_joints):
            cols[f"dq_{j}"] = v("dq")[:, j].copy()
        cols["image_error_px"] = v("image_error_px").copy()
        cols["position_error_m"] = np.asarray(position_error_m, dtype=np.float64)
        cols["cond"] = v("cond").copy()
        cols["memory_size"] = v("memory_size").copy()
        cols["estimator"] = np.array([estimator] * n, dtype=object)
        for name in ("n_inliers", "iterations", "status"):
            cols[name] = v(name).copy()
        cols["n_visible"] = v("visible").sum(axis=1).astype(np.int64)
        for name in ("outlier", "clamped", "limited"):
            cols[name] = v(name).copy()
        for j in range(self.n_features):
            cols[f"seen_s_{j}"] = v("seen_s")[:, j].copy()
        for i in range(self.n_markers):
            cols[f"seen_visible_{i}"] = v("seen_visible")[:, i].copy()
        for i in range(self.n_markers):
            cols[f"weight_{i}"] = v("weight")[:, i].copy()
        for name in ("seen_error_px", "control_error_px", "measurement_outlier"):
            cols[name] = v(name).copy()
        for name in ("damping", "gain"):
            cols[name] = v(name).copy()
        return cols
