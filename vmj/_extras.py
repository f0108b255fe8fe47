"""The optional extras of vmj: which extra brings which module, and the one-line message.

The core install (``pip install vmj``) reads, imports, corrupts, estimates and reports
tables.  The simulator, the figures, the compiled kernels, the distributed sweep and ROS bags
need optional packages, grouped in the extras of ``pyproject.toml``.  Code imports an
optional module only inside the function that uses it; when that import fails,
:func:`missing_extra` turns the :class:`ModuleNotFoundError` into one line naming the
extra to install.

Foundation: imports nothing of vmj.
"""

from __future__ import annotations

__all__ = ["EXTRAS", "PACKAGES", "missing_extra"]

#: top-level module name -> the extra that installs it
EXTRAS: dict[str, str] = {
    "pybullet": "sim",
    "pybullet_data": "sim",
    "cv2": "sim",
    "matplotlib": "plot",
    "numba": "fast",
    "dask": "distributed",
    "distributed": "distributed",
    "rosbags": "ros",
}

#: top-level module name -> the package that provides it, where the two differ
PACKAGES: dict[str, str] = {
    "pybullet_data": "pybullet",
    "cv2": "OpenCV (opencv-python-headless)",
}


def missing_extra(exc: ModuleNotFoundError) -> str | None:
    """The one-line message for a missing optional module, or None for any other module.

    ``pybullet is not installed: this needs the 'sim' extra, pip install 'vmj[sim]'``
    """
    name = (exc.name or "").partition(".")[0]
    extra = EXTRAS.get(name)
    if extra is None:
        return None
    package = PACKAGES.get(name, name)
    return f"{package} is not installed: this needs the '{extra}' extra, pip install 'vmj[{extra}]'"
