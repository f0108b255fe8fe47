"""Closed-loop uncalibrated visual servoing with the online visual-motor memory.

The library layer of ``vmj servo`` (no printing, no files): :func:`servo` runs one
closed loop and returns the per-step log (columns ready for :func:`vmj.data.io.write_table`)
and a summary.  See ``docs/servo.md`` for the full definitions; in short:

- Control (eq. 4), once per camera frame (60 Hz): ``dq = -gain pinv(J_hat) (s - s*)``
  over the features visible both now and at the goal, scaled down so that
  ``max|dq_j| <= max_step``, then clipped to the joint limits
  (:func:`vmj.servo.control.control_step`).
- The goal ``s*`` is taught by showing: the arm is put at ``q_goal`` and the feature
  source records what it sees.
- Jacobian sources (:mod:`vmj.servo.sources`): every memory estimator of
  :data:`vmj.estimation.params.METHODS` (memory + K nearest neighbours, the new pair
  appended every step, A.7); ``broyden`` (rank-one secant updates from an initial J
  by orthogonal motions); ``rls`` (recursive least squares with forgetting, same
  initial J); ``analytic`` (the simulator's exact Jacobian).
- Small memories: with fewer than ``N + 1`` pairs the loop first makes ``2N``
  orthogonal probing motions about the start and stores them (with the start) in
  the memory; it then always uses ``k_eff = min(k, P)`` neighbours.
- ``model="auto"``: the memory estimator's local model is chosen once, on the starting
  memory, by the held-out loss of ``vmj estimate --model auto`` for the run's ``k``
  (:func:`vmj.servo.sources.choose_model`); the summary records it (``model``,
  ``model_choice``).
- Memory outliers (``outliers``: ``occlusion:F@T``, ``mistracking:F@T``, ...) corrupt
  only what the estimator stores: at step ``T`` a fraction ``F`` of the memory, and
  from then on each new pair with probability ``F``.
- Measurement outliers (``measurement_outliers``, same grammar) corrupt what the
  controller sees (:class:`vmj.servo.observe.Measurement`): the seen features make
  the control error and the estimator's query, and the seen pair enters the memory.
  The log keeps the truth (``s_*``, ``image_error_px``) beside what was seen
  (``seen_s_*``, ``seen_error_px``).
- Control (``control``): ``plain`` is eq. (4); ``robust`` weighs the markers
  (:mod:`vmj.servo.robust`) and judges convergence on the weighted error
  (:mod:`vmj.servo.stepper`).  ``reset_at = T`` puts the arm back at the start at
  step ``T`` whatever it reached (the paper's common reset time, Fig. 7).
- Endings: ``converged`` (control error below ``threshold_px`` with every goal marker
  seen, or enough markers of high weight for ``robust``), ``diverged``
  (:func:`vmj.servo.control.is_diverging`), ``lost`` (no marker seen that the goal
  sees: the arm is held), ``max_steps``.

The options are :class:`vmj.servo.options.ServoOptions`, the log a
:class:`vmj.servo.log.RunLog` that grows with the steps run.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from vmj._types import Array, FeatureSource
from vmj.errors import VmjError
from vmj.estimation.estimator import LocalJacobianEstimator
from vmj.servo.log import RunLog
from vmj.servo.observe import (
    LiveTracker,
    Measurement,
    feature_source,
    goal_source,
    observer,
    single_threaded_kernels,
    teach_goal,
)
from vmj.servo.options import ServoOptions, parse_outliers
from vmj.servo.poses import start_and_goal
from vmj.servo.sources import (
    JacobianSource,
    check_memory,
    choose_model,
    make_jacobian_source,
)
from vmj.servo.stepper import Stepper
from vmj.servo.tasks import MovingGoalStepper
from vmj.sim.scene import Scene

# ServoOptions, parse_outliers (vmj.servo.options) and make_jacobian_source
# (vmj.servo.sources) are importable from here too
__all__ = [
    "ServoOptions",
    "ServoResult",
    "acceleration_limits",
    "make_jacobian_source",
    "parse_outliers",
    "servo",
    "single_threaded_kernels",
]


@dataclass
class ServoResult:
    """The log (one row per step, :meth:`columns`) and the run summary."""

    log: dict[str, NDArray[Any]]
    summary: dict[str, Any]
    start: Array
    goal: Array
    s_goal: Array
    timing: dict[str, float] = field(default_factory=dict)

    @property
    def status(self) -> str:
        return str(self.summary["status"])


# --------------------------------------------------------------------------- the loop


def _result(scene: Scene, loop: Stepper, status: str, q_goal: Array, n_probe: int) -> ServoResult:
    """The log's columns, the summary and the timings of a finished loop."""
    log, source = loop.log, loop.source
    n = len(log)
    p_goal = scene.robot.tool_pose(q_goal[None, :])[0, :3, 3]
    p_now = scene.robot.tool_pose(log.view("q"))[:, :3, 3]
    pos_err = np.linalg.norm(p_now - p_goal[None, :], axis=1)
    err = log.view("image_error_px")
    n_commands = log.n_commands
    summary: dict[str, Any] = {
        "status": status,
        "estimator": source.name,
        "steps": n_commands,
        "frames": int(n_probe) + n_commands,
        "legs_completed": sum(s >= 0 for s in loop.leg_steps),
        "leg_steps": loop.leg_steps,
        "final_image_error_px": float(err[n - 1]),
        "final_position_error_m": float(pos_err[-1]),
        "initial_image_error_px": float(err[0]),
        "memory_size_start": int(log.view("memory_size")[0]),
        "memory_size_end": int(source.memory_size),
        "probing_frames": int(n_probe),
        "corrupted_memory_rows": int(loop.n_corrupted_memory),
        "corrupted_new_pairs": int(log.view("outlier").sum()),
        "measurement_outliers": int(log.view("measurement_outlier").sum()),
        "control": loop.opts.control,
        "final_seen_error_px": float(log.view("seen_error_px")[n - 1]),
        "final_control_error_px": float(log.view("control_error_px")[n - 1]),
        "start": [float(x) for x in loop.q0],
        "goal": [float(x) for x in q_goal],
    }
    t = loop.loop_time
    timing = {
        "loop_s": t,
        "estimator_s": loop.est_time,
        "steps_per_s": n / t if t > 0 else float("inf"),
        "estimator_ms_per_step": 1e3 * loop.est_time / max(n_commands, 1),
        "control_ms_per_step": 1e3 * loop.control_time / max(n_commands, 1),
    }
    return ServoResult(
        log=log.columns(source.name, pos_err, int(n_probe)),
        summary=summary,
        start=loop.q0,
        goal=q_goal,
        s_goal=loop.s_goal,
        timing=timing,
    )


def acceleration_limits(scene: Scene, opts: ServoOptions) -> Array | None:
    """The joint acceleration limits the loop enforces (rad/s^2): the scene's arm's with
    ``opts.acceleration_limits``, else None; asked for on an arm that has none, an error."""
    if not opts.acceleration_limits:
        return None
    if not scene.acceleration_limits:
        raise VmjError(
            f"acceleration_limits: the robot {scene.robot.name!r} has no acceleration limits "
            "(a preset's, vmj.sim.robots)"
        )
    return np.asarray(scene.acceleration_limits, dtype=np.float64)


def servo(
    scene: Scene,
    opts: ServoOptions,
    start: Array | None = None,
    goal: Array | None = None,
    memory: tuple[Array, Array] | None = None,
    *,
    features: FeatureSource | None = None,
    jacobian_source: JacobianSource | None = None,
    estimator: LocalJacobianEstimator | None = None,
    s_goal: Array | None = None,
    progress: Callable[[int], None] | None = None,
    goal_path: Array | None = None,
) -> ServoResult:
    """Run one closed loop; see the module docstring.

    ``start``/``goal`` default to a draw from the babbling region (the ``seed``'s pose
    stream).  ``memory`` is ``(Q (P, N), S (P, M))`` (copied, never modified).
    ``features`` replaces the feature source (``q (B, N) -> (s, visible)``, e.g. to
    inject lost frames), ``jacobian_source`` the Jacobian source, ``estimator`` (as
    scikit-learn's ``RANSACRegressor(estimator=...)``; copied, never fitted itself) the
    memory estimator ``opts`` describes (its ``estimator``, ``k``, ``tol``, ``max_iter``,
    ``backend``, ``weighting``: any :class:`LocalJacobianEstimator`, ``init`` and ``scale``
    too), ``s_goal`` the taught goal features (the goal pose is then only used for the
    position error).  ``goal_path`` ``(T, M)``: the goal's features frame by frame
    (a moving target, :mod:`vmj.servo.tasks`; its last row is the goal the run must reach).
    """
    N, M = scene.n_joints, scene.n_features
    opts.validate(N)
    ss = np.random.SeedSequence(opts.seed)
    # the first three streams are those of every earlier version: same seed, same run
    rng_pose, rng_noise, rng_outlier, rng_measure = (np.random.default_rng(x) for x in ss.spawn(4))
    q0, q_goal = start_and_goal(scene, start, goal, rng_pose, goal_taught=s_goal is None)
    memory = check_memory(memory, N, M)
    choice = None
    if jacobian_source is None:
        opts, estimator, choice = choose_model(opts, memory, estimator)
    source = (
        jacobian_source
        if jacobian_source is not None
        else make_jacobian_source(scene, opts, memory, estimator)
    )
    with contextlib.ExitStack() as stack:
        stack.enter_context(single_threaded_kernels())
        raw = feature_source(scene, opts, features, stack)
        observe = observer(raw, opts.noise_px, rng_noise)
        teach = observer(goal_source(raw), opts.noise_px, rng_noise)
        s_star, vis_goal = teach_goal(teach, q_goal, s_goal, N, M)
        moving = {} if goal_path is None else {"goal_path": np.asarray(goal_path, dtype=np.float64)}
        loop = (Stepper if goal_path is None else MovingGoalStepper)(
            **moving,  # type: ignore[arg-type]
            opts=opts,
            source=source,
            observe=observe,
            measurement=Measurement(opts.measurement_outliers, rng_measure, opts.shift_px),
            rng_outlier=rng_outlier,
            lower=scene.robot.lower_array,
            upper=scene.robot.upper_array,
            q0=q0,
            s_goal=s_star,
            vis_goal=vis_goal,
            log=RunLog(N, M),
            step_limits=scene.step_limits(opts.max_step),
            max_acceleration=acceleration_limits(scene, opts),
        )
        n_probe = source.start(q0, loop.s, lambda rows: observe(rows)[0])
        status = loop.run(progress)
    result = _result(scene, loop, status, q_goal, n_probe)
    if choice is not None:  # model=auto: the model chosen on the starting memory
        result.summary["model"] = opts.model
        result.summary["model_choice"] = choice.to_dict()
    if isinstance(raw, LiveTracker):
        result.summary["tracker"] = opts.tracker
        result.summary["natural_outliers"] = raw.natural_outliers()
    return result
