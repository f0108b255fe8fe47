"""`vmj collect`: file contract, determinism, reference Jacobians, error paths."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from vmj.data import io
from vmj.sim.babble import CollectOptions, collect
from vmj.errors import VmjError
from vmj.sim.features import exact_jacobian, geometric_features
from vmj.sim.scene import Scene


def test_collect_writes_the_contract(tmp_path: Path, vmj) -> None:  # type: ignore[no-untyped-def]
    out = tmp_path / "memory.parquet"
    r = vmj("collect", "--n", 300, "--seed", 1, "-o", out)
    assert r.code == 0, r.err
    assert r.out == ""  # data only in files
    schema = pq.read_schema(out)
    names = schema.names
    assert names[:1] == ["sample"]
    assert [n for n in names if n.startswith("q_")] == [f"q_{j}" for j in range(4)]
    assert [n for n in names if n.startswith("s_")] == [f"s_{i}" for i in range(16)]
    assert [n for n in names if n.startswith("visible_")] == [f"visible_{i}" for i in range(8)]
    assert str(schema.field("q_0").type) == "double" and str(schema.field("visible_0").type) == "bool"
    prov = json.loads(schema.metadata[b"vmj"])
    step = prov["steps"][-1]
    assert prov["schema_version"] == 1 and step["step"] == "collect"
    assert step["seed"] == 1 and step["feature_source"] == "geometric"
    assert step["scene"]["intrinsics"]["fx"] == 800.0
    assert len(step["scene"]["markers"]["centres_world_m"]) == 8
    assert step["command"][:2] == ["vmj", "collect"]
    t = io.read_table(out)
    lo, hi = t.provenance["steps"][0]["scene"]["region"].values()
    assert np.all(t.q >= np.array(lo)) and np.all(t.q <= np.array(hi))


def test_same_seed_same_bytes_different_seed_different_rows(tmp_path: Path, vmj) -> None:  # type: ignore[no-untyped-def]
    a, c = tmp_path / "a.parquet", tmp_path / "c.parquet"
    assert vmj("collect", "--n", 500, "--seed", 3, "--noise-px", 0.5, "-o", a).code == 0
    first = a.read_bytes()
    assert vmj("collect", "--n", 500, "--seed", 3, "--noise-px", 0.5, "-o", a).code == 0
    assert a.read_bytes() == first  # same command line: the same file, byte for byte
    assert vmj("collect", "--n", 500, "--seed", 4, "--noise-px", 0.5, "-o", c).code == 0
    ta, tc = io.read_table(a), io.read_table(c)
    assert not np.array_equal(ta.q, tc.q)


def test_noise_does_not_move_the_samples(scene: Scene) -> None:
    clean = collect(scene, CollectOptions(n=400, seed=9))
    noisy = collect(scene, CollectOptions(n=400, seed=9, noise_px=1.0))
    np.testing.assert_array_equal(clean["q"], noisy["q"])
    d = noisy["s"] - clean["s"]
    assert 0.9 < d.std() < 1.1


def test_chunked_parallel_collection_equals_one_call(scene: Scene) -> None:
    n = 70_000  # more than two chunks
    data = collect(scene, CollectOptions(n=n, seed=5, noise_px=0.3))
    rng_noise = np.random.default_rng(np.random.SeedSequence(5).spawn(3)[1])
    s, vis = geometric_features(scene, data["q"], 0.3, rng_noise)
    np.testing.assert_array_equal(data["s"], s)
    np.testing.assert_array_equal(data["visible"], vis)


def test_exact_reference_equals_central_differences(tmp_path: Path, vmj, scene: Scene) -> None:  # type: ignore[no-untyped-def]
    out = tmp_path / "queries.parquet"
    assert vmj("collect", "--n", 50, "--seed", 2, "--reference", "-o", out).code == 0
    t = io.read_table(out)
    J = t.jacobians()
    assert J.shape == (50, 16, 4)
    q = t.q
    h = 1e-6
    for j in range(4):
        e = np.zeros(4)
        e[j] = h
        d = (geometric_features(scene, q + e)[0] - geometric_features(scene, q - e)[0]) / (2 * h)
        np.testing.assert_allclose(J[:, :, j], d, atol=1e-3)
    np.testing.assert_allclose(J, exact_jacobian(scene, q), atol=1e-12)


def test_orthogonal_reference_close_to_exact(tmp_path: Path, vmj) -> None:  # type: ignore[no-untyped-def]
    ex, ob = tmp_path / "ex.parquet", tmp_path / "ob.parquet"
    assert vmj("collect", "--n", 200, "--seed", 2, "--reference", "exact", "-o", ex).code == 0
    assert vmj("collect", "--n", 200, "--seed", 2, "--reference", "orthogonal", "-o", ob).code == 0
    Je, Jo = io.read_table(ex).jacobians(), io.read_table(ob).jacobians()
    rel = np.linalg.norm(Je - Jo, axis=(1, 2)) / np.linalg.norm(Je, axis=(1, 2))
    assert rel.max() < 2e-3


def test_walk_mode_has_episodes_and_stays_in_the_box(scene: Scene) -> None:
    data = collect(scene, CollectOptions(n=1000, seed=1, mode="walk", episode_length=100))
    lo, hi = scene.region
    assert np.all(data["q"] >= lo) and np.all(data["q"] <= hi)
    np.testing.assert_array_equal(np.unique(data["episode"]), np.arange(10))
    steps = np.diff(data["q"].reshape(10, 100, 4), axis=1)
    assert np.abs(steps).max() < 0.2 * (hi - lo).max()  # a walk, not i.i.d. draws
    np.testing.assert_allclose(data["t"][:3], [0, 1 / 60, 2 / 60])


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (("--n", 0), "--n must be a positive"),
        (("--n", -5), "--n must be a positive"),
        (("--n", 10, "--source", "laser"), "unknown --source"),
        (("--n", 10, "--mode", "zigzag"), "unknown --mode"),
        (("--n", 10, "--reference", "psychic"), "unknown --reference"),
        (("--n", 10, "--noise-px", -1), "--noise-px"),
        (("--n", 10, "--nominal", "2.5,0.6,0,1.3", "--half-width", "0.01,0.01,0.01,0.01"), "no marker is visible"),
        (("--n", 10, "--nominal", "0,0.6,0"), "expected 4 values"),
        (("--n", 10, "--nominal", "9,9,9,9"), "outside the joint limits"),
        (("--n", "ten"), "Invalid value"),
    ],
)
def test_bad_arguments_get_one_line(tmp_path: Path, vmj, args: tuple[object, ...], message: str) -> None:  # type: ignore[no-untyped-def]
    out = tmp_path / "x.parquet"
    r = vmj("collect", *args, "-o", out)
    assert r.code == 2
    assert message in r.err
    assert len(r.err.strip().splitlines()) == 1 and "Traceback" not in r.err
    assert not out.exists() and not list(tmp_path.iterdir())


def test_unwritable_path(tmp_path: Path, vmj) -> None:  # type: ignore[no-untyped-def]
    r = vmj("collect", "--n", 10, "-o", tmp_path / "missing-dir" / "x.parquet")
    assert r.code == 2 and "does not exist" in r.err
    ro = tmp_path / "ro"
    ro.mkdir()
    os.chmod(ro, 0o500)
    try:
        if os.access(ro, os.W_OK):  # root ignores permissions
            pytest.skip("running as a user who can write anywhere")
        r = vmj("collect", "--n", 10, "-o", ro / "x.parquet")
        assert r.code == 2 and "not writable" in r.err
    finally:
        os.chmod(ro, 0o700)


def test_interrupted_write_leaves_nothing(tmp_path: Path) -> None:
    out = tmp_path / "x.parquet"
    with pytest.raises(RuntimeError), io.atomic_path(out) as tmp:
        tmp.write_bytes(b"partial")
        raise RuntimeError("killed")
    assert not out.exists() and not list(tmp_path.iterdir())


def test_read_rejects_foreign_files(tmp_path: Path) -> None:
    junk = tmp_path / "junk.parquet"
    junk.write_text("not parquet")
    with pytest.raises(VmjError, match="not a readable Parquet file"):
        io.read_table(junk)
    with pytest.raises(VmjError, match="no such file"):
        io.read_table(tmp_path / "nope.parquet")
    io.write_table(tmp_path / "other.parquet", {"a": np.arange(3.0)}, {})
    with pytest.raises(VmjError, match="no joint columns"):
        io.read_table(tmp_path / "other.parquet")
    io.write_table(tmp_path / "gap.parquet", {"q_0": np.zeros(2), "q_2": np.zeros(2), "s_0": np.zeros(2)}, {})
    with pytest.raises(VmjError, match="q_1 is missing"):
        io.read_table(tmp_path / "gap.parquet")
    io.write_table(tmp_path / "nan.parquet", {"q_0": np.array([0.0, np.nan]), "s_0": np.zeros(2)}, {})
    with pytest.raises(VmjError, match="NaN or inf"):
        io.read_table(tmp_path / "nan.parquet")
