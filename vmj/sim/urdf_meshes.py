"""The meshes of a URDF arm, checked before the image source renders it.

:func:`check_meshes` finds every ``<mesh filename=...>`` of the file a
:class:`vmj.sim.urdf.UrdfArm` was read from where PyBullet would look for it, so a
missing one is one sentence before PyBullet is imported (which prints a line) and
before its own "Cannot load URDF file."
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

from vmj.errors import VmjError
from vmj.sim.urdf import UrdfArm

__all__ = ["check_meshes"]


def _mesh_found(folder: Path, filename: str) -> bool:
    """Whether a mesh ``filename`` of a URDF in ``folder`` exists where PyBullet looks: the
    path itself, beside the file, or (``package://pkg/rest``) ``rest`` beside it."""
    name = filename.removeprefix("file://")
    tries = [Path(name), folder / name]
    if name.startswith("package://"):
        rest = name.removeprefix("package://")
        tries = [folder / rest, folder / rest.partition("/")[2], folder.parent / rest]
    return any(t.is_file() for t in tries)


def check_meshes(arm: object) -> None:
    """Every ``<mesh filename=...>`` of the URDF a :class:`UrdfArm` ``arm`` was read from
    exists (the image source renders them: checked before PyBullet is even imported), else
    one :class:`VmjError`; any other arm passes."""
    if not isinstance(arm, UrdfArm) or not arm.path:
        return
    path = Path(arm.path)
    try:
        root = ET.parse(path).getroot()
    except (OSError, ET.ParseError) as exc:
        raise VmjError(f"cannot read URDF {path}: {exc}") from None
    names = [el.get("filename", "") for el in root.iter("mesh")]
    missing = [n for n in names if not _mesh_found(path.parent, n)]
    if missing:
        raise VmjError(
            f"URDF {path}: {len(missing)} of its {len(names)} meshes are missing (the first: "
            f"{missing[0]!r}, looked for beside the file); the image source renders them"
        )
