"""Start and goal poses of a run: drawn from the babbling region, or given and checked."""

from __future__ import annotations

import numpy as np

from vmj._types import Array
from vmj.errors import VmjError
from vmj.servo.options import InputError
from vmj.sim.features import geometric_features
from vmj.sim.robot import check_joint_rows
from vmj.sim.scene import Scene

__all__ = ["check_pose", "draw_start_goal", "start_and_goal"]


def draw_start_goal(
    scene: Scene,
    rng: np.random.Generator,
    need_start: bool = True,
    need_goal: bool = True,
    max_tries: int = 1000,
) -> tuple[Array, Array]:
    """Start and goal uniformly from the babbling region, both seeing every marker.

    Draws pairs until both see all markers (redraws are rare in the default region);
    always draws both so that the stream does not depend on which one is asked for.
    """
    lo, hi = scene.region
    for _ in range(max_tries):
        pair = lo + (hi - lo) * rng.random((2, lo.size))
        _, vis = geometric_features(scene, pair)
        if vis.all():
            return pair[0], pair[1]
    raise VmjError("no start/goal pair in the babbling region sees every marker; move the region")


def check_pose(scene: Scene, q: Array, what: str, *, within_limits: bool = True) -> Array:
    """``q`` as a float vector of the scene's joints: finite and (by default) inside the limits.

    ``what`` names the parameter (``"start"``, ``"goal"``) in the :class:`InputError`.
    """
    q = np.asarray(q, dtype=np.float64).reshape(-1)
    if q.size != scene.n_joints:
        raise InputError(what, q, f"expected {scene.n_joints} joint values, got {q.size}")
    if not within_limits:
        return q
    try:
        check_joint_rows(scene.robot, q)
    except VmjError as exc:
        raise InputError(what, q, str(exc)) from None
    return q


def start_and_goal(
    scene: Scene,
    start: Array | None,
    goal: Array | None,
    rng: np.random.Generator,
    goal_taught: bool,
) -> tuple[Array, Array]:
    """Start and goal: given, or drawn together from the babbling region (``rng``).

    A goal to be taught by showing (``goal_taught``) must lie inside the limits; a goal
    whose features are given is only used for the position error.
    """
    if start is None or goal is None:
        d_start, d_goal = draw_start_goal(scene, rng)
        start = d_start if start is None else start
        goal = d_goal if goal is None else goal
    q0 = check_pose(scene, start, "start")
    q_goal = check_pose(scene, goal, "goal", within_limits=goal_taught)
    return q0, q_goal
