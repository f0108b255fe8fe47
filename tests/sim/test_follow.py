"""The follower: the exposure's sub-frame rows, and the live tracker's frames in order."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from vmj._types import Array, BoolArray
from vmj.sim.babble import CollectOptions
from vmj.sim.follow import Follower, follows
from vmj.sim.trackers import TrackerOptions


class Blurred:
    """A world that records the sub-frame rows it is asked to render."""

    offsets = np.array([-0.004, 0.0, 0.004])
    fps = 50.0

    def __init__(self) -> None:
        self.asked: list[Array] = []

    def render(self, q_exposure: Array, frame: int) -> NDArray[np.uint8]:
        self.asked.append(np.array(q_exposure))
        return np.full((40, 40), 255, dtype=np.uint8)

    def truth(self, q: Array, frame: int) -> tuple[Array, BoolArray]:
        return np.array([20.0, 20.0]), np.array([True])

    def targets(self, q: Array, frame: int) -> Array:
        return np.array([[20.0, 20.0]])


def test_the_exposure_follows_the_joint_velocity_since_the_previous_frame() -> None:
    world = Blurred()
    q = np.array([[0.0, 1.0], [0.1, 1.0], [0.1, 0.8]])
    Follower(TrackerOptions(), world, ids=(0,)).follow(q)
    np.testing.assert_array_equal(world.asked[0], np.tile(q[0], (3, 1)))  # no blur at first
    v = (q[1] - q[0]) * 50.0  # 5 rad/s on joint 0
    np.testing.assert_allclose(world.asked[1], q[1] + Blurred.offsets[:, None] * v, atol=1e-15)
    np.testing.assert_allclose(world.asked[2][:, 1], [0.84, 0.8, 0.76], atol=1e-12)


def test_only_options_beyond_todays_image_source_ask_for_a_follower() -> None:
    assert not follows(CollectOptions(n=1, seed=0, source="image"))
    assert follows(CollectOptions(n=1, seed=0, tracker="klt"))
    assert follows(CollectOptions(n=1, seed=0, occluder="bar"))
    assert not follows(CollectOptions(n=1, seed=0, label_px=2.0))  # a threshold only
