"""Figures written as the same bytes on every run of the same data.

Matplotlib stamps SVG and PDF files with the time they were made and gives SVG elements
random ids; :func:`save_figure` leaves the dates out (``metadata``) and fixes the salt
of the ids (``svg.hashsalt``), so a figure's bytes depend on the figure alone.
"""

from __future__ import annotations

import os
from typing import Any

__all__ = ["save_figure"]

#: per format, the metadata that replaces matplotlib's defaults (``None``: no date)
_METADATA: dict[str, dict[str, Any]] = {
    "svg": {"Date": None},
    "pdf": {"CreationDate": None, "ModDate": None},
}


def save_figure(fig: Any, target: str | os.PathLike[str], fmt: str, dpi: float) -> None:
    """``fig.savefig`` to ``target`` in format ``fmt``, reproducibly."""
    import matplotlib

    with matplotlib.rc_context({"svg.hashsalt": "vmj"}):
        fig.savefig(os.fspath(target), dpi=dpi, format=fmt, metadata=_METADATA.get(fmt))
