"""A visual-motor memory read for a scene: the pairs, checked against the scene's N, M."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from vmj._types import Array
from vmj.data import io
from vmj.errors import VmjError
from vmj.sim.scene import Scene

__all__ = ["load_memory"]

_SCENE_KEYS = ("robot", "intrinsics", "camera_mount", "markers")


def _jsonable(d: Any) -> Any:
    """``d`` as it reads back from the JSON provenance (tuples -> lists, numpy -> Python)."""

    def default(o: Any) -> Any:
        if isinstance(o, np.generic):
            return o.item()
        if isinstance(o, np.ndarray):
            return o.tolist()
        raise TypeError(type(o).__name__)

    return json.loads(json.dumps(d, default=default))


def _memory_scene(prov: dict[str, Any]) -> dict[str, Any] | None:
    for step in reversed(prov.get("steps", [])):
        if isinstance(step, dict) and isinstance(step.get("scene"), dict):
            return dict(step["scene"])
    return None


def load_memory(path: Path, scene: Scene) -> tuple[tuple[Array, Array], dict[str, Any], str]:
    """Read a memory file; its N, M (and recorded scene, if any) must match ``scene``."""
    t = io.read_table(path, kind="visual-motor memory")
    N, M = t.n_joints, t.n_features
    if scene.n_joints != N or scene.n_features != M:
        raise VmjError(
            f"{path}: the memory has N={N} joints and M={M} features but the scene has "
            f"N={scene.n_joints} and M={scene.n_features}"
        )
    S = t.s
    io.check_finite(S, f"{path}: feature columns s_*")
    recorded = _memory_scene(t.provenance)
    if recorded is not None:
        ours = _jsonable(scene.to_dict())
        for key in _SCENE_KEYS:
            if key in recorded and recorded[key] != ours.get(key):
                raise VmjError(
                    f"{path}: the memory was collected with a different "
                    f"{key.replace('_', ' ')} than this scene's"
                )
    return (t.q, S), t.provenance, io.file_hash(path)
