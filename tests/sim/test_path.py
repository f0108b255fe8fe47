"""The continuous babbling path, and collecting along it with a tracker."""

from __future__ import annotations

import numpy as np
import pytest

from vmj.errors import VmjError
from vmj.sim.babble import CollectOptions, collect
from vmj.sim.path import path_pieces, sample_path
from vmj.sim.scene import Scene

LO = np.array([-0.06, 0.555, -0.06, 1.255])
HI = np.array([0.06, 0.645, 0.06, 1.345])


@pytest.mark.parametrize("speed", [0.05, 1.0, 3.0])
def test_each_joint_moves_at_most_its_speed_bound_and_stays_in_the_box(speed: float) -> None:
    q, t = sample_path(np.random.default_rng(4), LO, HI, 3000, speed, 60.0)
    step = np.abs(np.diff(q, axis=0)).max(axis=0)
    assert (step <= speed / 60.0 + 1e-12).all()
    # the bound is reached (the moves are timed by it, not far below it)
    assert step.max() > 0.9 * speed / 60.0
    assert (q >= LO).all() and (q <= HI).all()
    np.testing.assert_array_equal(t, np.arange(3000) / 60.0)


def test_the_path_is_a_pure_function_of_the_seed_whatever_the_pieces() -> None:
    whole, t = sample_path(np.random.default_rng(9), LO, HI, 1000, 0.3, 30.0)
    for chunk in (1, 7, 250, 5000):
        pieces = list(path_pieces(np.random.default_rng(9), LO, HI, 1000, 0.3, 30.0, chunk))
        assert max(p[0].shape[0] for p in pieces) <= chunk
        np.testing.assert_array_equal(np.concatenate([p[0] for p in pieces]), whole)
        np.testing.assert_array_equal(np.concatenate([p[1] for p in pieces]), t)
    other, _ = sample_path(np.random.default_rng(10), LO, HI, 1000, 0.3, 30.0)
    assert not np.array_equal(other, whole)


def test_collect_along_the_path_records_t(scene: Scene) -> None:
    d = collect(scene, CollectOptions(n=50, seed=1, joint_speed=0.2, fps=30.0))
    np.testing.assert_array_equal(d["t"], np.arange(50) / 30.0)
    assert "episode" not in d and "labels" not in d
    assert np.abs(np.diff(d["q"], axis=0)).max() <= 0.2 / 30.0 + 1e-12


@pytest.mark.parametrize(
    ("opts", "message"),
    [
        ({"tracker": "template"}, "needs source 'image'"),
        ({"source": "image", "tracker": "dot"}, "give joint_speed"),
        ({"joint_speed": 0.1, "mode": "walk"}, "replaces mode 'walk'"),
        ({"source": "image", "tracker": "klt", "joint_speed": 0.1, "jobs": 2}, "jobs must be 1"),
        (
            {"source": "image", "tracker": "klt", "joint_speed": 0.1, "reference": "orthogonal"},
            "use reference 'exact'",
        ),
        ({"joint_speed": 0.0}, "joint_speed"),
        ({"fps": -1.0}, "fps"),
        ({"source": "image", "tracker": "template", "track_window": 9}, "smaller than"),
    ],
)
def test_a_tracker_that_cannot_follow_is_refused(
    scene: Scene, opts: dict[str, object], message: str
) -> None:
    with pytest.raises(VmjError, match=message):
        collect(scene, CollectOptions(n=4, seed=0, **opts))  # type: ignore[arg-type]


def test_given_poses_and_a_path_are_refused_together(scene: Scene) -> None:
    at = np.tile(scene.nominal, (3, 1))
    with pytest.raises(VmjError, match="given poses are followed as given"):
        collect(scene, CollectOptions(n=3, seed=0, joint_speed=0.1), at=at)


@pytest.mark.slow
def test_a_template_tracker_follows_slow_motion_on_rendered_frames(scene: Scene) -> None:
    opts = CollectOptions(n=12, seed=5, source="image", tracker="template", joint_speed=0.05)
    d = collect(scene, opts)
    assert (d["labels"] == 0).all()
    err = np.abs(d["s"] - d["s_true"])[np.repeat(d["visible"], 2, axis=1)]
    assert err.max() < 1.0
