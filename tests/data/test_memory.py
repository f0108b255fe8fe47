"""load_memory: a memory file read for a scene, and the mismatches it refuses."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from vmj.data import io
from vmj.data.memory import load_memory
from vmj.errors import VmjError
from vmj.sim.babble import CollectOptions, collect
from vmj.sim.scene import Intrinsics, Scene, build_scene, default_scene


def _write_memory(path: Path, scene: Scene, n: int = 60, seed: int = 1) -> dict[str, Any]:
    data = collect(scene, CollectOptions(n=n, seed=seed, noise_px=0.5))
    cols = io.visual_motor_columns(data["q"], data["s"], visible=data["visible"])
    step = {"step": "collect", "seed": seed, "scene": scene.to_dict(), "inputs": {}}
    io.write_table(path, cols, io.provenance(step))
    return data


def test_a_memory_of_the_same_scene_is_read(tmp_path: Path, scene: Scene) -> None:
    path = tmp_path / "m.parquet"
    data = _write_memory(path, scene)
    (q, s), prov, digest = load_memory(path, scene)
    np.testing.assert_array_equal(q, data["q"])
    np.testing.assert_array_equal(s, data["s"])
    assert prov["steps"][-1]["step"] == "collect"
    assert digest == io.file_hash(path)


def test_another_babbling_region_is_the_same_scene(tmp_path: Path, scene: Scene) -> None:
    # the region is where the memory was babbled, not what the camera sees: no mismatch
    path = tmp_path / "m.parquet"
    other = build_scene(np.array([0.02, 0.6, 0.0, 1.3]), np.full(4, 0.03))
    _write_memory(path, other)
    (q, _), _, _ = load_memory(path, scene)
    assert q.shape == (60, 4)


@pytest.mark.parametrize(
    ("replace", "what"),
    [
        ({"intrinsics": Intrinsics(fx=810.0)}, "intrinsics"),
        ({"mount_xyz": (0.0, 0.06, 0.03)}, "camera mount"),
    ],
)
def test_a_memory_recorded_with_another_scene_is_refused(
    tmp_path: Path, scene: Scene, replace: dict[str, Any], what: str
) -> None:
    path = tmp_path / "m.parquet"
    _write_memory(path, default_scene(**replace))
    with pytest.raises(VmjError, match=f"collected with a different {what} than this scene's"):
        load_memory(path, scene)


def test_the_newest_recorded_scene_counts(tmp_path: Path, scene: Scene) -> None:
    path = tmp_path / "m.parquet"
    data = _write_memory(path, scene)
    old = {"step": "collect", "scene": default_scene(intrinsics=Intrinsics(fx=1.0)).to_dict()}
    new = {"step": "collect", "scene": scene.to_dict()}
    cols = io.visual_motor_columns(data["q"], data["s"])
    io.write_table(path, cols, {"steps": [old, new]})
    assert load_memory(path, scene)[0][0].shape == (60, 4)
    io.write_table(path, cols, {"steps": [new, old]})
    with pytest.raises(VmjError, match="different intrinsics"):
        load_memory(path, scene)


def test_a_memory_without_a_recorded_scene_is_trusted(tmp_path: Path, scene: Scene) -> None:
    path = tmp_path / "m.parquet"
    q = np.zeros((5, 4))
    s = np.ones((5, 16))
    io.write_table(path, io.visual_motor_columns(q, s), {})
    (q_read, s_read), prov, _ = load_memory(path, scene)
    np.testing.assert_array_equal(q_read, q)
    np.testing.assert_array_equal(s_read, s)
    assert prov == {}


@pytest.mark.parametrize(("N", "M"), [(3, 16), (4, 14), (5, 18)])
def test_n_and_m_must_match_the_scene(tmp_path: Path, scene: Scene, N: int, M: int) -> None:
    path = tmp_path / "m.parquet"
    io.write_table(path, io.visual_motor_columns(np.zeros((5, N)), np.zeros((5, M))), {})
    message = f"N={N} joints and M={M} features but the scene has N=4 and M=16"
    with pytest.raises(VmjError, match=message):
        load_memory(path, scene)


def test_nan_features_are_refused(tmp_path: Path, scene: Scene) -> None:
    path = tmp_path / "m.parquet"
    s = np.ones((6, 16))
    s[2, 5] = np.nan
    s[4, 0] = np.inf
    io.write_table(path, io.visual_motor_columns(np.zeros((6, 4)), s), {})
    with pytest.raises(VmjError, match=r"s_\* contain NaN or inf \(2 rows, first at row 2\)"):
        load_memory(path, scene)


def test_a_file_that_is_no_memory_is_refused(tmp_path: Path, scene: Scene) -> None:
    path = tmp_path / "x.parquet"
    io.write_table(path, {"a": np.zeros(3)}, {})
    with pytest.raises(VmjError, match="not a visual-motor memory file"):
        load_memory(path, scene)


@pytest.mark.parametrize(
    "raw",
    [b"[]", b'"memory"', b'{"steps": null}', b'{"steps": [{"scene": []}]}', b"{broken"],
)
def test_a_tampered_provenance_is_ignored_with_a_note(
    tmp_path: Path, scene: Scene, raw: bytes
) -> None:
    import pyarrow.parquet as pq

    from vmj.data._files import take_notes

    path = tmp_path / "m.parquet"
    data = _write_memory(path, scene)
    table = pq.read_table(path)
    pq.write_table(table.replace_schema_metadata({b"vmj": raw}), path)
    take_notes()
    (q, _), prov, digest = load_memory(path, scene)
    np.testing.assert_array_equal(q, data["q"])
    assert prov == {} and digest == io.file_hash(path)
    notes = take_notes()
    assert len(notes) == 1 and notes[0].startswith(f"{path}: the 'vmj' metadata is ")
    assert notes[0].endswith("; ignored")


def test_a_memory_from_stdin(tmp_path: Path, scene: Scene, monkeypatch: pytest.MonkeyPatch) -> None:
    import io as stdio
    import sys

    path = tmp_path / "m.parquet"
    data = _write_memory(path, scene)
    monkeypatch.setattr(sys, "stdin", stdio.TextIOWrapper(stdio.BytesIO(path.read_bytes())))
    io.set_command_line(["servo", "--memory", "-"])
    (q, s), prov, digest = load_memory(Path("-"), scene)
    np.testing.assert_array_equal(q, data["q"])
    np.testing.assert_array_equal(s, data["s"])
    assert prov["steps"][-1]["step"] == "collect" and digest == io.file_hash(path)
