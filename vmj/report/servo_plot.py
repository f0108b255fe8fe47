"""Figures like the paper's Figures 7 and 8 from one or more servo run logs.

Panel (a): end-effector positioning error (mm) against time (s); panel (b): the
image-space error ``||s - s*||`` (px, log scale).  One line per run; dashed grey
vertical lines where outliers start, dotted ones in the run's colour where a new leg
starts (the arm put back at the start).  Rendered with matplotlib's Agg canvas (no
display, no pyplot global state).
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from vmj._types import Array, IntArray
from vmj.data import io
from vmj.errors import VmjError
from vmj.report._figures import save_figure
from vmj.sim.scene import CAMERA_HZ

__all__ = ["RunCurve", "curve_from_table", "plot_runs", "render_runs"]


@dataclass
class RunCurve:
    """What a figure needs from one run."""

    label: str
    t: Array
    image_error_px: Array
    position_error_m: Array
    leg: IntArray | None = None
    outlier_times: list[float] = field(default_factory=list)
    status: str = ""


def _servo_step(prov: Mapping[str, Any]) -> dict[str, Any]:
    """The last ``servo`` step of a (validated) provenance, or ``{}``: only informational."""
    step = io.find_step(prov, "servo")
    return dict(step) if isinstance(step, Mapping) else {}


def _mapping(value: Any) -> Mapping[str, Any]:
    return value if isinstance(value, Mapping) else {}


def curve_from_table(
    columns: Mapping[str, np.ndarray], prov: Mapping[str, Any], label: str | None = None
) -> RunCurve:
    """A :class:`RunCurve` from a run log's columns and provenance."""
    for name in ("t", "image_error_px", "position_error_m"):
        if name not in columns:
            raise VmjError(f"not a servo run log: column {name!r} is missing")
    step = _servo_step(prov)
    opts = _mapping(step.get("options"))
    outlier_times = []
    texts = opts.get("outliers", [])
    for text in texts if isinstance(texts, list) else []:
        try:
            outlier_times.append(int(str(text).rsplit("@", 1)[1]) / CAMERA_HZ)
        except (IndexError, ValueError):
            continue
    if label is None:
        est = columns.get("estimator")
        label = str(est[0]) if est is not None and len(est) else "run"
    return RunCurve(
        label=label,
        t=np.asarray(columns["t"], dtype=np.float64),
        image_error_px=np.asarray(columns["image_error_px"], dtype=np.float64),
        position_error_m=np.asarray(columns["position_error_m"], dtype=np.float64),
        leg=np.asarray(columns["leg"]) if "leg" in columns else None,
        outlier_times=outlier_times,
        status=str(_mapping(step.get("result")).get("status", "")),
    )


def plot_runs(
    curves: Sequence[RunCurve],
    path: str | os.PathLike[str],
    title: str | None = None,
    dpi: int = 100,
) -> None:
    """Write the two-panel figure of ``curves`` to ``path`` (format from its suffix,
    :func:`vmj.data.io.figure_format`; written whole or not at all)."""
    fmt = io.figure_format(path)
    with io.atomic_path(path) as tmp:
        render_runs(curves, tmp, fmt, title=title, dpi=dpi)


def render_runs(
    curves: Sequence[RunCurve],
    path: str | os.PathLike[str],
    fmt: str,
    title: str | None = None,
    dpi: int = 100,
) -> None:
    """Draw the figure of ``curves`` straight into ``path`` in format ``fmt``."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    if not curves:
        raise VmjError("no run to plot")
    fig = Figure(figsize=(7.0, 5.6))
    FigureCanvasAgg(fig)
    ax_p, ax_i = fig.subplots(2, 1, sharex=True)
    outlier_marks: set[float] = set()
    for c in curves:
        label = f"{c.label} ({c.status})" if c.status else c.label
        (line,) = ax_p.plot(c.t, 1e3 * c.position_error_m, lw=1.4, label=label)
        colour = line.get_color()
        ax_i.plot(c.t, np.maximum(c.image_error_px, 1e-3), lw=1.4, color=colour)
        outlier_marks.update(c.outlier_times)
        if c.leg is not None and c.leg.size > 1:
            # a new leg: the arm is put back at the start (dotted, in the run's colour)
            for i in np.flatnonzero(np.diff(c.leg) != 0):
                for ax in (ax_p, ax_i):
                    ax.axvline(float(c.t[i + 1]), color=colour, ls=":", lw=0.9)
    for x in sorted(outlier_marks):
        for ax in (ax_p, ax_i):
            ax.axvline(x, color="0.4", ls="--", lw=0.9)
        ax_p.annotate(
            "outliers on", (x, 1.0), xycoords=("data", "axes fraction"),
            xytext=(3, -12), textcoords="offset points", fontsize=8, color="0.3",
        )  # fmt: skip
    ax_p.set_ylabel("end-effector error (mm)")
    ax_p.set_title("(a) end-effector positioning error", fontsize=10)
    ax_i.set_yscale("log")
    ax_i.set_ylabel("||s - s*|| (px)")
    ax_i.set_xlabel("time (s)")
    ax_i.set_title("(b) image-space error", fontsize=10)
    for ax in (ax_p, ax_i):
        ax.grid(True, alpha=0.3)
    ax_p.legend(fontsize=8, loc="upper right")
    if title:
        fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    save_figure(fig, path, fmt, dpi)
