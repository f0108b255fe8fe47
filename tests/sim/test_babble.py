"""`vmj collect`: file contract, determinism, reference Jacobians, the options' rules."""

from __future__ import annotations

import json
import os
from dataclasses import fields, replace
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq
import pytest

from tests.conftest import RunVmj
from vmj.data import io
from vmj.errors import ParameterError, VmjError
from vmj.sim import babble
from vmj.sim.babble import (
    COLLECT_CONSTRAINTS,
    CollectOptions,
    collect,
    collect_chunks,
    collect_work,
    walk_pieces,
)
from vmj.sim.features import exact_jacobian, geometric_features, orthogonal_motion_jacobian
from vmj.sim.scene import Scene, build_scene


def test_collect_writes_the_contract(tmp_path: Path, vmj: RunVmj) -> None:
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
    assert (
        str(schema.field("q_0").type) == "double" and str(schema.field("visible_0").type) == "bool"
    )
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


def test_same_seed_same_bytes_different_seed_different_rows(tmp_path: Path, vmj: RunVmj) -> None:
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


def test_exact_reference_equals_central_differences(
    tmp_path: Path, vmj: RunVmj, scene: Scene
) -> None:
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


def test_orthogonal_reference_close_to_exact(tmp_path: Path, vmj: RunVmj) -> None:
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
        (("--n", 0), "--n must be an integer >= 1, got 0"),
        (("--n", -5), "--n must be an integer >= 1, got -5"),
        (("--n", 10, "--source", "laser"), "'laser' is not one of 'geometric', 'image'"),
        (("--n", 10, "--mode", "zigzag"), "'zigzag' is not one of 'uniform', 'walk'"),
        (("--n", 10, "--reference", "psychic"), "'psychic' is not one of 'exact', 'orthogonal'"),
        (("--n", 10, "--noise-px", -1), "--noise-px must be a finite number >= 0, got -1.0"),
        (("--n", 10, "--reference-step", 0), "--reference-step must be a finite number > 0"),
        (("--n", 10, "--episode-length", 0), "--episode-length must be an integer >= 1, got 0"),
        (("--n", 10, "--jobs", 0), "--jobs must be an integer >= 1, got 0"),
        (("--n", 10, "--seed", -1), "--seed must be an integer >= 0, got -1"),
        (("--n", 10, "--width", 0), "--width must be an integer >= 1, got 0"),
        (("--n", 10, "--fx", -800), "--fx must be a finite number > 0, got -800.0"),
        (
            ("--n", 10, "--nominal", "2.5,0.6,0,1.3", "--half-width", "0.01,0.01,0.01,0.01"),
            "no marker is visible",
        ),
        (("--n", 10, "--nominal", "0,0.6,0"), "--nominal must be 4 finite values"),
        (("--n", 10, "--half-width", "0.1,0.1,-0.1,0.1"), "--half-width must be 4 finite values"),
        (("--n", 10, "--nominal", "9,9,9,9"), "outside the joint limits"),
        (("--n", "ten"), "Invalid value for '--n'"),
    ],
)
def test_bad_arguments_get_one_line(
    tmp_path: Path, vmj: RunVmj, args: tuple[object, ...], message: str
) -> None:
    out = tmp_path / "x.parquet"
    r = vmj("collect", *args, "-o", out)
    assert r.code == 2
    assert message in r.err
    assert len(r.err.strip().splitlines()) == 1 and "Traceback" not in r.err
    assert not out.exists() and not list(tmp_path.iterdir())


def test_usage_errors_point_to_the_commands_help(tmp_path: Path, vmj: RunVmj) -> None:
    r = vmj("collect", "--n", 10, "--mode", "zigzag", "-o", tmp_path / "x.parquet")
    assert r.code == 2 and r.err.rstrip().endswith("(see 'vmj collect --help')")
    r = vmj("collect", "--n", 0, "-o", tmp_path / "x.parquet")  # a broken rule names the option
    assert r.err == "vmj: error: --n must be an integer >= 1, got 0\n"


def test_unwritable_path(tmp_path: Path, vmj: RunVmj) -> None:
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


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("n", 0, "n must be an integer >= 1, got 0"),
        ("n", 2.5, "n must be an integer >= 1, got 2.5"),
        ("seed", -1, "seed must be an integer >= 0, got -1"),
        ("mode", "zigzag", "mode must be one of uniform, walk, got 'zigzag'"),
        ("source", "laser", "source must be one of geometric, image, got 'laser'"),
        ("noise_px", -0.1, "noise_px must be a finite number >= 0, got -0.1"),
        ("noise_px", float("nan"), "noise_px must be a finite number >= 0, got nan"),
        (
            "reference",
            "psychic",
            "reference must be one of exact, orthogonal or None, got 'psychic'",
        ),
        ("reference_step", 0.0, "reference_step must be a finite number > 0, got 0.0"),
        ("reference_step", float("inf"), "reference_step must be a finite number > 0, got inf"),
        ("episode_length", 0, "episode_length must be an integer >= 1, got 0"),
        ("walk_step", -0.02, "walk_step must be a finite number > 0, got -0.02"),
        ("walk_step", float("inf"), "walk_step must be a finite number > 0, got inf"),
        ("jobs", 0, "jobs must be an integer >= 1, got 0"),
    ],
)
def test_each_option_has_one_rule(scene: Scene, field: str, value: Any, message: str) -> None:
    opts = replace(CollectOptions(n=10, seed=0), **{field: value})
    with pytest.raises(ParameterError) as info:
        opts.validate()
    assert str(info.value) == message and info.value.param == field
    with pytest.raises(ParameterError, match=f"^{field} must be"):
        collect(scene, opts)  # the library call checks the same rule


def test_the_edges_of_the_rules_are_allowed(scene: Scene) -> None:
    opts = CollectOptions(
        n=1, seed=0, noise_px=0.0, reference_step=1e-9, episode_length=1, walk_step=1e-9, jobs=1
    )
    opts.validate()
    data = collect(scene, opts)
    assert data["q"].shape == (1, 4) and data["s"].shape == (1, 16)
    opts = CollectOptions(n=3, seed=2, mode="walk", reference="orthogonal")
    opts.validate()
    assert collect(scene, opts)["J"].shape == (3, 16, 4)


def test_the_table_has_one_rule_per_option_and_the_provenance_keeps_its_form() -> None:
    names = [f.name for f in fields(CollectOptions)]
    assert list(COLLECT_CONSTRAINTS) == names
    opts = CollectOptions(n=5, seed=3, mode="walk", reference="exact")
    assert opts.to_dict() == {
        "n": 5,
        "seed": 3,
        "mode": "walk",
        "source": "geometric",
        "noise_px": 0.0,
        "reference": "exact",
        "reference_step": 0.005,
        "episode_length": 200,
        "walk_step": 0.02,
        "jobs": 1,
    }
    # the path's, tracker's and labels' fields are recorded only when set
    assert list(opts.to_dict()) == names[: names.index("joint_speed")]
    followed = CollectOptions(n=5, seed=3, source="image", tracker="klt", joint_speed=0.5)
    assert followed.to_dict() == opts.to_dict() | {
        "mode": "uniform",
        "reference": None,
        "source": "image",
        "tracker": "klt",
        "joint_speed": 0.5,
    }


# -- streaming: pieces of any size are the collection, bit for bit ----------------------
def _walk_at_once(
    rng: np.random.Generator, lo: np.ndarray, hi: np.ndarray, n: int, length: int, step: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The random walk drawn whole (the algorithm before streaming, written again)."""
    width = hi - lo
    n_ep = -(-n // length)
    q = np.empty((n_ep, length, lo.size))
    x = lo + width * rng.random((n_ep, lo.size))
    steps = rng.normal(0.0, 1.0, size=(n_ep, length, lo.size)) * step * width
    for t in range(length):
        if t > 0:
            x = x + steps[:, t]
            x = np.where(x < lo, 2 * lo - x, x)
            x = np.where(x > hi, 2 * hi - x, x)
            x = np.clip(x, lo, hi)
        q[:, t] = x
    episode = np.repeat(np.arange(n_ep), length)[:n]
    return q.reshape(-1, lo.size)[:n], episode, np.tile(np.arange(length) / 60.0, n_ep)[:n]


def _collect_at_once(scene: Scene, opts: CollectOptions) -> dict[str, np.ndarray]:
    """Every array of a collection computed on whole arrays, one call each."""
    ss = np.random.SeedSequence(opts.seed)
    r_sample, r_noise, r_ref = (np.random.default_rng(s) for s in ss.spawn(3))
    lo, hi = scene.region
    out: dict[str, np.ndarray] = {}
    if opts.mode == "uniform":
        q = lo + (hi - lo) * r_sample.random((opts.n, lo.size))
    else:
        q, out["episode"], out["t"] = _walk_at_once(
            r_sample, lo, hi, opts.n, opts.episode_length, opts.walk_step
        )
    out["q"] = q
    out["s"], out["visible"] = geometric_features(scene, q, opts.noise_px, r_noise)
    out["sample"] = np.arange(opts.n)
    if opts.reference == "exact":
        out["J"] = exact_jacobian(scene, q)
    elif opts.reference == "orthogonal":

        def source(rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            return geometric_features(scene, rows, opts.noise_px, r_ref)

        out["J"] = orthogonal_motion_jacobian(source, q, opts.reference_step)
    return out


_PIECES = {
    "uniform-noise": CollectOptions(n=1000, seed=4, noise_px=0.7),
    "walk-short": CollectOptions(n=1000, seed=5, mode="walk", episode_length=30, noise_px=0.2),
    "walk-long-exact": CollectOptions(
        n=333, seed=6, mode="walk", episode_length=250, reference="exact"
    ),
    "orthogonal-noise": CollectOptions(n=301, seed=7, reference="orthogonal", noise_px=0.5),
    "walk-orthogonal": CollectOptions(
        n=200, seed=8, mode="walk", episode_length=7, reference="orthogonal"
    ),
}


#: pieces of one row are hundreds of pieces: one fast case (walk, orthogonal reference, the
#: smallest n), the others with ``-m slow``; pieces of 64 and of 100,000 rows all fast
@pytest.mark.parametrize(
    ("chunk", "opts"),
    [
        pytest.param(
            chunk,
            opts,
            id=f"{chunk}-{name}",
            marks=[pytest.mark.slow] if chunk == 1 and name != "walk-orthogonal" else [],
        )
        for chunk in (1, 64, 100_000)
        for name, opts in _PIECES.items()
    ],
)
def test_pieces_are_the_collection_drawn_at_once(
    scene: Scene, opts: CollectOptions, chunk: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(babble, "REFERENCE_CHUNK_ROWS", 37)  # J in parts of the pieces, too
    expected = _collect_at_once(scene, opts)
    pieces = list(collect_chunks(scene, opts, chunk=chunk))
    assert all(len(p["q"]) <= chunk for p in pieces)
    assert len(pieces) >= -(-opts.n // chunk)
    assert set(pieces[0]) == set(expected)
    for key, value in expected.items():
        joined = np.concatenate([p[key] for p in pieces])
        np.testing.assert_array_equal(joined, value, err_msg=key)
        assert joined.dtype == collect(scene, opts)[key].dtype


def test_walk_pieces_cut_long_episodes_in_time(scene: Scene) -> None:
    lo, hi = scene.region
    whole = _walk_at_once(np.random.default_rng(3), lo, hi, 1000, 400, 0.02)
    pieces = list(walk_pieces(np.random.default_rng(3), lo, hi, 1000, 400, 0.02, 150))
    assert [len(p[0]) for p in pieces] == [150, 150, 100, 150, 150, 100, 150, 50]
    for i in range(3):
        np.testing.assert_array_equal(np.concatenate([p[i] for p in pieces]), whole[i])


def test_progress_counts_every_row_whose_features_are_computed(scene: Scene) -> None:
    for opts in (
        CollectOptions(n=70, seed=1),
        CollectOptions(n=70, seed=1, reference="orthogonal"),
    ):
        seen: list[int] = []
        for _ in collect_chunks(scene, opts, progress=seen.append, chunk=32):
            pass
        assert sum(seen) == collect_work(opts, scene.n_joints) and len(seen) >= 3
    assert collect_work(CollectOptions(n=70, seed=1, reference="orthogonal"), 4) == 70 * 10


def test_no_marker_visible_ends_the_stream_with_one_error(scene: Scene) -> None:
    blind = build_scene(np.array([2.5, 0.6, 0.0, 1.3]), np.full(4, 0.01))
    gen = collect_chunks(blind, CollectOptions(n=50, seed=0), chunk=20)
    assert len(next(gen)["q"]) == 20
    with pytest.raises(VmjError, match="no marker is visible anywhere"):
        list(gen)
    with pytest.raises(ParameterError, match="chunk must be an integer >= 1"):
        next(collect_chunks(scene, CollectOptions(n=5, seed=0), chunk=0))


def test_a_memory_that_cannot_be_held_is_refused_before_any_work(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from vmj.errors import ParameterError
    from vmj.sim import babble
    from vmj.sim.scene import default_scene

    scene = default_scene()
    row = 8 * (scene.n_joints + scene.n_features + 1) + scene.n_features // 2  # 352 bytes
    from vmj.sim import budget

    monkeypatch.setattr(budget, "_available_memory", lambda: 2 * row * 1000)
    babble.check_in_memory(1000, scene)  # exactly what fits
    with pytest.raises(ParameterError, match="at most about 1000 here") as info:
        babble.collect(scene, babble.CollectOptions(n=1001, seed=0))
    assert info.value.param == "n"
    with pytest.raises(ParameterError):  # a reference Jacobian a row counts too
        babble.check_in_memory(1000, scene, with_reference=True)
