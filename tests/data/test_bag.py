"""ROS bags in: a simulated recording written by rosbags, imported, aligned and estimated from."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tests.conftest import RunVmj
from tests.data.recording import (
    DRIVER_NAMES,
    JOINTS,
    Recording,
    simulate,
    write_bag,
    write_small_bag,
)
from vmj.data import io
from vmj.data.align import align
from vmj.data.timed import import_bag, import_tables
from vmj.errors import VmjError
from vmj.estimation.estimator import LocalJacobianEstimator
from vmj.sim.features import exact_jacobian, geometric_features
from vmj.sim.scene import Scene

pytest.importorskip("rosbags")

LATENCY = 0.012


@pytest.fixture(scope="module")
def rec(scene: Scene) -> Recording:
    return simulate(scene, seconds=40.0, seed=3, latency=LATENCY)


@pytest.fixture(scope="module")
def bags(rec: Recording, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("bags")
    return {
        "ros2": write_bag(root / "rec_ros2", rec, "ros2"),
        "ros1": write_bag(root / "rec.bag", rec, "ros1"),
        "mcap": write_bag(root / "rec_mcap", rec, "mcap"),
    }


def _jacobian_error(scene: Scene, rec: Recording, Q: np.ndarray, S: np.ndarray) -> float:
    """Mean relative Frobenius error of IRLS-GM (marker weighting) at 100 poses of the run."""
    t = np.random.default_rng(7).uniform(1.0, 39.0, 100)
    q = rec.spline(t)
    s, _ = geometric_features(scene, q)
    J = exact_jacobian(scene, q)
    est = LocalJacobianEstimator("irls-gm", k=60, weighting="marker").fit(Q, S)
    err = np.linalg.norm(est.predict(q, s).J - J, axis=(1, 2)) / np.linalg.norm(J, axis=(1, 2))
    return float(err.mean())


def test_imported_bag_is_as_good_as_the_ideal_pairing(
    scene: Scene, rec: Recording, bags: dict[str, Path]
) -> None:
    cols, step = import_bag(bags["ros2"], "/joint_states", ["wam_j*"], "/markers", latency=LATENCY)
    assert step["joint_names"] == JOINTS  # by name, natural order, gripper left out
    assert step["time_source"] == {"joints": "header", "features": "receive"}
    n = rec.s.shape[0]
    assert (step["frames_read"], step["rows_dropped"], step["rows"]) == (n, 0, n)
    lost = np.isnan(rec.s[:, ::2])
    assert 0.02 < lost.mean() < 0.05
    assert step["markers_lost"] == int(lost.sum())  # lost markers kept, invisible
    vis = np.column_stack([cols[c] for c in io.visible_columns(8)])
    np.testing.assert_array_equal(vis, ~lost[cols["sample"]])
    S = np.column_stack([cols[c] for c in io.s_columns(16)])
    Q = np.column_stack([cols[c] for c in io.q_columns(4)])
    assert np.all(S[np.repeat(~vis, 2, axis=1)] == 0.0)
    np.testing.assert_allclose(cols["t"], rec.t_capture[cols["sample"]], atol=1e-6)
    np.testing.assert_allclose(Q, rec.q_true[cols["sample"]], atol=2e-4)
    ideal = align(rec.t_capture, rec.q_true, rec.t_capture, rec.s)
    e_ideal = _jacobian_error(scene, rec, ideal.q, ideal.s)
    e_bag = _jacobian_error(scene, rec, Q, S)
    # pairing each frame with the last joint message received: what a naive import does
    order = [DRIVER_NAMES.index(n) for n in JOINTS]
    last = np.searchsorted(rec.t_joint + 0.002, rec.t_receive, side="right") - 1
    e_naive = _jacobian_error(scene, rec, rec.q_driver[last][:, order], ideal.s)
    assert e_bag <= 1.1 * e_ideal, (e_bag, e_ideal)
    assert e_naive > 1.5 * e_ideal, (e_naive, e_ideal)


def test_ros1_and_mcap_bags_import_the_same(bags: dict[str, Path]) -> None:
    ref, _ = import_bag(bags["ros2"], "/joint_states", JOINTS, "/markers", latency=LATENCY)
    for kind in ("ros1", "mcap"):
        cols, _ = import_bag(bags[kind], "/joint_states", JOINTS, "/markers", latency=LATENCY)
        assert list(cols) == list(ref)
        for name in ref:
            np.testing.assert_array_equal(cols[name], ref[name], err_msg=f"{kind} {name}")
    mcap_file = next(bags["mcap"].glob("*.mcap"))  # the storage file alone reads too
    cols, _ = import_bag(mcap_file, "/joint_states", JOINTS, "/markers", latency=LATENCY)
    np.testing.assert_array_equal(cols["q_0"], ref["q_0"])


def test_max_gap_drops_frames_without_close_joints(bags: dict[str, Path]) -> None:
    # with samples 10 ms apart, a max_gap of 6 ms keeps only frames near the middle
    cols, step = import_bag(
        bags["ros2"], "/joint_states", JOINTS, "/markers", latency=LATENCY, max_gap=0.006
    )
    assert 0 < step["rows_dropped"] < step["frames_read"]
    assert step["rows"] == cols["q_0"].size == step["frames_read"] - step["rows_dropped"]


def test_cli_imports_a_bag_and_two_tables_the_same(
    rec: Recording, bags: dict[str, Path], tmp_path: Path, vmj: RunVmj
) -> None:
    out = tmp_path / "bag.parquet"
    r = vmj(
        "import", bags["ros2"], "-o", out, "--joints-topic", "/joint_states",
        "--joints", "wam_j*", "--features-topic", "/markers", "--latency", LATENCY,
    )  # fmt: skip
    assert r.code == 0, r.err
    assert "0 of 1198 frames without joint samples within 0.1 s dropped" in r.err
    assert r.err.rstrip().endswith(
        "clocks: joints header stamps, features receive times, latency 0.012 s applied"
    )
    joints = tmp_path / "joints.csv"
    names = ",".join(DRIVER_NAMES)
    lines = [f"time,{names}"] + [
        ",".join(repr(float(x)) for x in (t, *q))
        for t, q in zip(rec.t_joint, rec.q_driver, strict=True)
    ]
    joints.write_text("\n".join(lines) + "\n")
    feats = tmp_path / "features.csv"
    head = ",".join(f"m{i}_{c}" for i in range(8) for c in "uv")
    rows = [",".join(["time", head])] + [
        ",".join(repr(float(x)) for x in (t, *s)) for t, s in zip(rec.t_receive, rec.s, strict=True)
    ]
    feats.write_text("\n".join(rows) + "\n")
    out2 = tmp_path / "tables.parquet"
    r = vmj(
        "import", "--joints-file", joints, "--features-file", feats, "-o", out2,
        "--joints", "wam_j*", "--features", "m*", "--latency", LATENCY,
    )  # fmt: skip
    assert r.code == 0, r.err
    a, b = io.read_table(out), io.read_table(out2)
    np.testing.assert_array_equal(a.visible, b.visible)
    np.testing.assert_array_equal(a.s, b.s)
    np.testing.assert_allclose(a.q, b.q, atol=1e-6)  # the bag rounds times to ns
    np.testing.assert_allclose(a.columns["t"], b.columns["t"], atol=1e-6)
    assert b.provenance["steps"][-1]["inputs"]["joints_file"]["hash"] == io.file_hash(joints)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--joints-topic", "/nope", "--features-topic", "/markers"],
         "no topic '/nope' for joints_topic (its topics: /joint_states, /markers)"),
        (["--joints-topic", "/joint_states", "--features-topic", "/joint_states"],
         "topic '/joint_states' carries sensor_msgs/msg/JointState, expected"),
        (["--joints-topic", "/markers", "--features-topic", "/markers"],
         "topic '/markers' carries std_msgs/msg/Float64MultiArray, expected "
         "sensor_msgs/msg/JointState"),
        (["--joints-topic", "/joint_states", "--features-topic", "/markers", "--joints",
          "wam_j1,elbow"], "no joint 'elbow' (it has wam_j2, wam_j1, gripper_finger"),
        (["--joints-topic", "/joint_states", "--features-topic", "/markers", "--max-gap", "0"],
         "--max-gap must be"),
        (["--features-topic", "/markers"], "--joints-topic is required to import a bag"),
        (["--joints-topic", "/joint_states", "--features-topic", "/markers", "--latency",
          "-0.012"], "--latency must be a finite number >= 0"),
        (["--joints-topic", "/joint_states", "--features-topic", "/markers", "--degrees"],
         "sensor_msgs/JointState positions are in radians (ROS REP 103)"),
    ],
)  # fmt: skip
def test_bag_errors_are_one_line(
    bags: dict[str, Path], tmp_path: Path, vmj: RunVmj, args: list[str], message: str
) -> None:
    out = tmp_path / "out.parquet"
    if "--joints" not in args:
        args = [*args, "--joints", "wam_j*"]
    r = vmj("import", bags["ros2"], "-o", out, *args)
    assert r.code == 2
    assert r.err.startswith("vmj: error: ") and r.err.count("\n") == 1, r.err
    assert message in r.err
    assert not out.exists()


def test_an_empty_bag_and_a_file_that_is_not_a_bag(tmp_path: Path, vmj: RunVmj) -> None:
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    empty = tmp_path / "empty"
    store = get_typestore(Stores.ROS2_HUMBLE)
    with Writer(empty, version=9) as w:
        w.add_connection("/joint_states", "sensor_msgs/msg/JointState", typestore=store)
        w.add_connection("/markers", "std_msgs/msg/Float64MultiArray", typestore=store)
    out = tmp_path / "out.parquet"
    opts = ["--joints-topic", "/joint_states", "--joints", "a", "--features-topic", "/markers"]
    r = vmj("import", empty, "-o", out, *opts)
    assert r.code == 2 and r.err.count("\n") == 1
    assert "topic '/joint_states' has no messages" in r.err
    junk = tmp_path / "junk.bag"
    junk.write_bytes(b"not a bag at all")
    r = vmj("import", junk, "-o", out, *opts)
    assert r.code == 2 and r.err.count("\n") == 1
    assert f"vmj: error: {junk}: not a readable ROS bag" in r.err
    assert not out.exists()


def test_tables_need_both_files_and_a_time_column(tmp_path: Path, vmj: RunVmj) -> None:
    j = tmp_path / "j.csv"
    j.write_text("time,a\n0,1\n1,2\n")
    f = tmp_path / "f.csv"
    f.write_text("stamp,u,v\n0.5,1,2\n")
    out = tmp_path / "o.parquet"
    r = vmj("import", "--joints-file", j, "-o", out, "--joints", "a", "--features", "u,v")
    assert r.code == 2 and "--features-file is required with --joints-file" in r.err
    r = vmj(
        "import", "--joints-file", j, "--features-file", f, "-o", out,
        "--joints", "a", "--features", "u,v",
    )  # fmt: skip
    assert r.code == 2 and r.err.count("\n") == 1
    assert "no column 'time' for time" in r.err
    r = vmj(
        "import", "--joints-file", j, "--features-file", f, "-o", out,
        "--joints", "a", "--features", "u,v", "--time-column", "stamp",
    )  # fmt: skip
    assert r.code == 2 and "no column 'stamp' for time" in r.err
    assert not out.exists()


def test_tables_import_directly(tmp_path: Path) -> None:
    j = tmp_path / "j.csv"
    j.write_text("time,a,b\n0,0,10\n1,1,20\n2,2,30\n")
    f = tmp_path / "f.csv"
    f.write_text("time,u,v\n0.5,1,2\n1.25,NaN,4\n3,5,6\n")
    cols, step = import_tables(j, f, ["a", "b"], ["u", "v"], latency=0.0, max_gap=1.0)
    np.testing.assert_allclose(cols["q_0"], [0.5, 1.25])
    np.testing.assert_allclose(cols["q_1"], [15.0, 22.5])
    np.testing.assert_array_equal(cols["visible_0"], [True, False])
    np.testing.assert_array_equal(cols["s_0"], [1.0, 0.0])
    assert (step["rows_dropped"], step["markers_lost"]) == (1, 1)


def test_pose_array_features_and_a_visibility_topic(tmp_path: Path) -> None:
    """PoseArray features with header stamps, a UInt8MultiArray visibility a frame."""
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    T = store.types
    Header, Time = T["std_msgs/msg/Header"], T["builtin_interfaces/msg/Time"]
    Pose, Point, Quat = (
        T["geometry_msgs/msg/Pose"],
        T["geometry_msgs/msg/Point"],
        T["geometry_msgs/msg/Quaternion"],
    )
    JointState, PoseArray = T["sensor_msgs/msg/JointState"], T["geometry_msgs/msg/PoseArray"]
    U8, Layout = T["std_msgs/msg/UInt8MultiArray"], T["std_msgs/msg/MultiArrayLayout"]

    def header(t: float) -> Any:
        ns = round(t * 1e9)
        return Header(stamp=Time(sec=ns // 10**9, nanosec=ns % 10**9), frame_id="")

    path = tmp_path / "poses"
    with Writer(path, version=9) as w:
        cj = w.add_connection("/js", JointState.__msgtype__, typestore=store)
        cp = w.add_connection("/poses", PoseArray.__msgtype__, typestore=store)
        cv = w.add_connection("/seen", U8.__msgtype__, typestore=store)
        for i in range(5):  # joints at 10, 11, ..., 14 s: q = (t, -t)
            t = 10.0 + i
            msg = JointState(
                header=header(t), name=["b", "a"], position=np.array([-t, t]),
                velocity=np.zeros(0), effort=np.zeros(0),
            )  # fmt: skip
            w.write(cj, round(t * 1e9) + 5, store.serialize_cdr(msg, JointState.__msgtype__))
        for i, t in enumerate((10.5, 12.25)):  # two frames of two markers; stamped
            poses = [
                Pose(position=Point(x=x, y=x + 1, z=0.0), orientation=Quat(x=0, y=0, z=0, w=1))
                for x in (100.0 * i, 100.0 * i + 10)
            ]
            msg = PoseArray(header=header(t), poses=poses)
            w.write(cp, round(t * 1e9) + 99, store.serialize_cdr(msg, PoseArray.__msgtype__))
            seen = U8(layout=Layout(dim=[], data_offset=0), data=np.array([1, i == 0], np.uint8))
            w.write(cv, round(t * 1e9) + 99, store.serialize_cdr(seen, U8.__msgtype__))
    cols, step = import_bag(path, "/js", ["a", "b"], "/poses", "/seen", max_gap=1.0)
    assert step["time_source"] == {"joints": "header", "features": "header"}
    assert step["latency_applied"] == 0.0
    with pytest.raises(VmjError) as info:  # the stamps are capture times: no latency twice
        import_bag(path, "/js", ["a", "b"], "/poses", "/seen", max_gap=1.0, latency=0.012)
    assert str(info.value) == (
        f"{path}: latency 0.012 s: topic '/poses' (geometry_msgs/msg/PoseArray) is "
        "header-stamped, and its stamps are the capture times; no latency applies (give latency 0)"
    )
    np.testing.assert_allclose(cols["t"], [10.5, 12.25])
    np.testing.assert_allclose(cols["q_0"], [10.5, 12.25])
    np.testing.assert_allclose(cols["q_1"], [-10.5, -12.25])
    np.testing.assert_array_equal(cols["s_0"], [0.0, 100.0])
    np.testing.assert_array_equal(cols["s_3"], [11.0, 0.0])  # marker 1 unseen in frame 1
    np.testing.assert_array_equal(cols["visible_1"], [True, False])


def _small(tmp_path: Path, name: str = "small", **spoil: Any) -> Path:
    """A 20-sample, 5-frame bag of two joints and two markers; ``spoil`` replaces a stream."""
    t = 100.0 + np.arange(20) * 0.01
    streams: dict[str, Any] = {
        "t_joint": t,
        "q": np.column_stack([np.sin(t), np.cos(t)]),
        "t_frame": 100.005 + np.arange(5) * 0.03,
        "s": np.arange(20.0).reshape(5, 4),
    }
    streams |= spoil
    return write_small_bag(tmp_path / name, names=["a", "b"], **streams)


@pytest.mark.parametrize(
    ("spoil", "message"),
    [
        ({"q": np.where(np.arange(40).reshape(20, 2) == 13, np.nan, 0.5)},
         "message 6 on '/joint_states': joint 'b' is nan (joint positions must be finite)"),
        ({"q": np.where(np.arange(40).reshape(20, 2) == 0, np.inf, 0.5)},
         "message 0 on '/joint_states': joint 'a' is inf"),
        ({"s": np.empty((5, 0))}, "the messages on '/markers' are empty (no features)"),
        ({"s": np.full((5, 4), np.nan)}, "no marker is seen in any of the 5 frames"),
        ({"t_joint": np.r_[100.0, 100.0 + np.arange(19) * 0.01]},
         "two joint samples have the same time (100.0 s)"),
        ({"s": np.arange(15.0).reshape(5, 3)}, "must be (u, v) pairs per frame, got 3 values"),
    ],
)  # fmt: skip
def test_a_bad_bag_is_refused_naming_it(
    tmp_path: Path, vmj: RunVmj, spoil: dict[str, Any], message: str
) -> None:
    bag = _small(tmp_path, **spoil)
    with pytest.raises(VmjError) as exc:
        import_bag(bag, "/joint_states", ["a", "b"], "/markers")
    assert str(exc.value).startswith(f"{bag}: ") and message in str(exc.value), exc.value
    assert "np." not in str(exc.value)
    out = tmp_path / "out.parquet"
    out.write_bytes(b"an earlier output")
    r = vmj("import", bag, "-o", out, "--joints-topic", "/joint_states", "--joints", "a,b",
            "--features-topic", "/markers")  # fmt: skip
    assert r.code == 2 and r.err == f"vmj: error: {exc.value}\n"
    assert out.read_bytes() == b"an earlier output"  # not replaced


def test_the_small_bag_imports(tmp_path: Path) -> None:
    cols, step = import_bag(_small(tmp_path), "/joint_states", ["a", "b"], "/markers")
    np.testing.assert_allclose(cols["q_0"], np.sin(100.005 + np.arange(5) * 0.03), atol=1e-4)
    np.testing.assert_array_equal(cols["s_3"], [3.0, 7.0, 11.0, 15.0, 19.0])
    assert (step["rows"], step["rows_dropped"], step["markers_lost"]) == (5, 0, 0)


def test_a_folder_as_a_bag_or_a_table_is_named_a_folder(tmp_path: Path, vmj: RunVmj) -> None:
    folder = tmp_path / "plain"
    folder.mkdir()
    bagdir = tmp_path / "rec.bag"
    bagdir.mkdir()
    table = tmp_path / "j.csv"
    table.write_text("time,a\n0,1\n1,2\n")
    topics = ["--joints-topic", "/j", "--joints", "a", "--features-topic", "/m"]
    for path in (folder, bagdir):
        r = vmj("import", path, "-o", tmp_path / "o.parquet", *topics)
        assert r.err == (
            f"vmj: error: {path}: is a folder without metadata.yaml, so not a ROS 2 bag (a ROS 1 "
            "bag or an MCAP file is a .bag or .mcap file)\n"
        )
    ros2 = _small(tmp_path)
    for args in (["--joints-file", folder, "--features-file", table],
                 ["--joints-file", table, "--features-file", ros2]):  # fmt: skip
        r = vmj("import", *args, "-o", tmp_path / "o.parquet", "--joints", "a", "--features", "u")
        bad = args[1] if args[1] != table else args[3]
        kind = "a ROS bag, not a table" if bad == ros2 else "not a file"
        assert r.code == 2 and r.err == (
            f"vmj: error: {bad}: is a folder ({kind}); a table is a CSV, TSV, NPZ or Parquet file\n"
        )
    assert not (tmp_path / "o.parquet").exists()
