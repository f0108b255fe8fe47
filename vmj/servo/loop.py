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
- Jacobian sources: every :data:`vmj.estimation.estimator.METHODS` (memory + K nearest
  neighbours, the new pair appended every step, A.7); ``broyden`` (rank-one secant
  updates from an initial J by orthogonal motions); ``rls`` (recursive least squares
  with forgetting, same initial J); ``analytic`` (the simulator's exact Jacobian).
- Small memories: with fewer than ``N + 1`` pairs the loop first makes ``2N``
  orthogonal probing motions about the start and stores them (with the start) in
  the memory; it then always uses ``k_eff = min(k, P)`` neighbours.
- Outliers (``occlusion:F@T``, ``mistracking:F@T``) corrupt only what the estimator
  sees: at step ``T`` a fraction ``F`` of the memory, and from then on each new
  pair with probability ``F``.  The control error, and the estimator's query pair,
  use the tracked features.
- Endings: ``converged`` (image error below ``threshold_px`` with every goal marker
  visible), ``diverged`` (:func:`vmj.servo.control.is_diverging`), ``lost`` (no
  marker visible that the goal sees: the arm is held), ``max_steps``.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from vmj.servo.secant import broyden_update, rls_update
from vmj.servo.control import DivergenceMonitor, control_step
from vmj.data.outliers import KINDS, corrupt_fraction, corrupt_rows
from vmj.errors import VmjError
from vmj.estimation.estimator import METHODS, LocalJacobianEstimator
from vmj.sim.features import exact_jacobian, geometric_features
from vmj.sim.scene import Scene

Array = NDArray[np.float64]
BoolArray = NDArray[np.bool_]
FeatureFn = Callable[[Array], tuple[Array, BoolArray]]

__all__ = [
    "CAMERA_HZ",
    "ESTIMATORS",
    "SOURCES",
    "STATUSES",
    "Estimate",
    "JacobianSource",
    "OutlierSpec",
    "ServoOptions",
    "ServoResult",
    "draw_start_goal",
    "make_jacobian_source",
    "parse_outliers",
    "servo",
]

CAMERA_HZ = 60.0
ESTIMATORS: tuple[str, ...] = (*METHODS, "broyden", "rls", "analytic")
MEMORY_ESTIMATORS: tuple[str, ...] = METHODS
SOURCES = ("geometric", "image")
STATUSES = ("converged", "diverged", "lost", "max_steps")
#: status column value of a log row without an estimate (the final row)
NO_ESTIMATE = -1


# --------------------------------------------------------------------------- options


@dataclass(frozen=True)
class OutlierSpec:
    """``kind:fraction@step``: from ``step`` on, the estimator's data is corrupted."""

    kind: str
    fraction: float
    start: int

    def __str__(self) -> str:
        return f"{self.kind}:{self.fraction:g}@{self.start}"


def parse_outliers(text: str | None) -> tuple[OutlierSpec, ...]:
    """``"occlusion:0.3@60"`` (several joined by commas; ``"none"`` or empty: none)."""
    if text is None or text.strip().lower() in ("", "none"):
        return ()
    specs = []
    for part in text.split(","):
        part = part.strip()
        try:
            kind, rest = part.split(":", 1)
            frac_text, step_text = rest.split("@", 1)
            fraction = float(frac_text)
            step = int(step_text)
        except ValueError:
            raise VmjError(
                f"--outliers: expected KIND:FRACTION@STEP (e.g. occlusion:0.3@60), got {part!r}"
            ) from None
        kind = kind.strip().lower()
        if kind not in KINDS:
            raise VmjError(f"--outliers: unknown kind {kind!r}; choose {' or '.join(KINDS)}")
        if not 0.0 <= fraction <= 1.0:
            raise VmjError(f"--outliers: fraction must be in [0, 1], got {fraction:g}")
        if step < 0:
            raise VmjError(f"--outliers: the start step must be >= 0, got {step}")
        specs.append(OutlierSpec(kind, fraction, step))
    return tuple(specs)


@dataclass(frozen=True)
class ServoOptions:
    """Every parameter of one run (all of them go into the provenance)."""

    estimator: str = "irls-gm"
    k: int = 200
    steps: int = 400
    seed: int = 0
    gain: float = 0.3
    max_step: float = 0.02
    threshold_px: float = 1.0
    source: str = "geometric"
    noise_px: float = 0.0
    outliers: tuple[OutlierSpec, ...] = ()
    shift_px: float = 100.0
    legs: int = 1
    probe_step: float = 0.01
    alpha: float = 1.0
    rho: float = 0.99
    warm_start: bool = True
    diverge_window: int = 10
    diverge_ratio: float = 2.0
    diverge_margin_px: float = 5.0
    detect_divergence: bool = True
    tol: float = 1e-6
    max_iter: int = 100
    backend: str = "auto"

    def validate(self, n_joints: int | None = None) -> None:
        if self.estimator not in ESTIMATORS:
            raise VmjError(
                f"unknown --estimator {self.estimator!r}; choose one of {', '.join(ESTIMATORS)}"
            )
        if self.source not in SOURCES:
            raise VmjError(f"unknown --source {self.source!r}; choose one of {', '.join(SOURCES)}")
        if int(self.k) != self.k or self.k < 1 or (n_joints is not None and self.k < n_joints + 1):
            need = 1 if n_joints is None else n_joints + 1
            raise VmjError(f"--k must be an integer >= {need}, got {self.k}")
        if self.steps < 0:
            raise VmjError(f"--steps must be >= 0, got {self.steps}")
        if self.seed < 0:
            raise VmjError(f"--seed must be >= 0, got {self.seed}")
        for name, value in (
            ("--gain", self.gain),
            ("--max-step", self.max_step),
            ("--threshold-px", self.threshold_px),
            ("--probe-step", self.probe_step),
            ("--shift-px", self.shift_px),
            ("--diverge-ratio", self.diverge_ratio),
        ):
            if not (np.isfinite(value) and value > 0):
                raise VmjError(f"{name} must be a finite number > 0, got {value}")
        if not (np.isfinite(self.noise_px) and self.noise_px >= 0):
            raise VmjError(f"--noise-px must be >= 0, got {self.noise_px}")
        if not (np.isfinite(self.diverge_margin_px) and self.diverge_margin_px >= 0):
            raise VmjError(f"--diverge-margin-px must be >= 0, got {self.diverge_margin_px}")
        if self.diverge_window < 1:
            raise VmjError(f"--diverge-window must be >= 1, got {self.diverge_window}")
        if self.legs < 1:
            raise VmjError(f"--legs must be >= 1, got {self.legs}")
        if not 0.0 < self.alpha <= 1.0:
            raise VmjError(f"--alpha must be in (0, 1], got {self.alpha}")
        if not 0.0 < self.rho <= 1.0:
            raise VmjError(f"--rho must be in (0, 1], got {self.rho}")

    def to_dict(self) -> dict[str, Any]:
        d = {k: getattr(self, k) for k in self.__dataclass_fields__}
        d["outliers"] = [str(o) for o in self.outliers]
        return d


# --------------------------------------------------------------------------- sources


@dataclass
class Estimate:
    """What a Jacobian source returns each step."""

    J: Array  # (M, N)
    status: int = 0
    iterations: int = -1
    n_inliers: int = -1


class JacobianSource(Protocol):
    """A Jacobian source in the loop.

    ``start`` is called once before step 0 with the start pose and a probe function
    (``q rows -> features``, the arm's orthogonal motions through the feature
    source); it returns the number of probing frames used.  ``step`` gets the
    tracked pair (the query) and the pair as the estimator sees it (maybe
    corrupted) and returns the Jacobian for this step's command.  ``jump`` tells it
    the arm was put somewhere without servoing (a new leg).
    """

    name: str

    def start(self, q: Array, s: Array, probe: Callable[[Array], Array]) -> int: ...

    def step(self, q: Array, s_query: Array, s_seen: Array) -> Estimate: ...

    def jump(self, q: Array, s_seen: Array) -> None: ...

    @property
    def memory_size(self) -> int: ...

    def corrupt_memory(
        self, spec: OutlierSpec, rng: np.random.Generator, shift_px: float
    ) -> int: ...


def probe_motions(q: Array, h: float, lower: Array, upper: Array) -> tuple[Array, Array]:
    """Orthogonal motions ``q +- h e_j`` (clipped to the limits): ``(plus, minus)`` ``(N, N)``."""
    N = q.size
    plus = np.minimum(q[None, :] + h * np.eye(N), upper)
    minus = np.maximum(q[None, :] - h * np.eye(N), lower)
    return plus, minus


def _orthogonal_jacobian(
    q: Array, s_plus: Array, s_minus: Array, plus: Array, minus: Array
) -> Array:
    """Central differences ``(s(q + h e_j) - s(q - h e_j)) / (q+_j - q-_j)`` ``(M, N)``."""
    width = np.diag(plus) - np.diag(minus)
    return ((s_plus - s_minus) / width[:, None]).T


def _visible_from_s(s: Array) -> BoolArray:
    """Markers whose (u, v) is not exactly (0, 0): the lost-marker convention."""
    return ~((s[:, 0::2] == 0.0) & (s[:, 1::2] == 0.0))


class MemorySource:
    """A :class:`LocalJacobianEstimator` over the visual-motor memory (A.2-A.7)."""

    def __init__(
        self,
        method: str,
        k: int,
        memory: tuple[Array, Array] | None,
        probe_step: float,
        lower: Array,
        upper: Array,
        warm_start: bool = True,
        tol: float = 1e-6,
        max_iter: int = 100,
        backend: str = "auto",
    ) -> None:
        self.name = method
        self.k = int(k)
        self.memory = memory
        self.probe_step = probe_step
        self.lower, self.upper = lower, upper
        self.warm_start = warm_start and method != "lls"
        self.est = LocalJacobianEstimator(
            method, k=self.k, tol=tol, max_iter=max_iter, backend=backend
        )
        self.J_prev: Array | None = None
        self._fitted = False

    def start(self, q: Array, s: Array, probe: Callable[[Array], Array]) -> int:
        N = q.size
        if self.memory is not None:
            Q, S = self.memory
        else:
            Q, S = np.empty((0, N)), np.empty((0, s.size))
        n_probe = 0
        if Q.shape[0] < N + 1:
            # too small to estimate from: orthogonal motions about the start (and the start)
            plus, minus = probe_motions(q, self.probe_step, self.lower, self.upper)
            rows = np.concatenate([plus, minus])
            Q = np.concatenate([Q, rows, q[None, :]])
            S = np.concatenate([S, probe(rows), s[None, :]])
            n_probe = rows.shape[0]
        self.est.k = min(self.k, Q.shape[0])
        self.est.fit(Q, S)
        self._fitted = True
        # load the compiled kernel now, outside the timed loop (the result is discarded)
        self.est.predict(q[None, :], s[None, :])
        return n_probe

    @property
    def memory_size(self) -> int:
        return self.est.memory_size_ if self._fitted else 0

    def step(self, q: Array, s_query: Array, s_seen: Array) -> Estimate:
        est = self.est
        est.k = min(self.k, est.memory_size_)
        J0 = None
        if self.warm_start and self.J_prev is not None:
            J0 = self.J_prev[None]
        fit = est.predict(q[None, :], s_query[None, :], J0=J0)
        J = fit.J[0]
        if np.all(np.isfinite(J)):
            self.J_prev = J
        elif self.J_prev is not None:
            J = self.J_prev  # hold the last good estimate
        est.partial_fit(q[None, :], s_seen[None, :])
        return Estimate(
            J=J,
            status=int(fit.status[0]),
            iterations=int(fit.iterations[0]),
            n_inliers=int(fit.n_inliers[0]),
        )

    def jump(self, q: Array, s_seen: Array) -> None:
        return None

    def corrupt_memory(self, spec: OutlierSpec, rng: np.random.Generator, shift_px: float) -> int:
        Q = np.array(self.est.memory_q_)
        S = np.array(self.est.memory_s_)
        c = corrupt_fraction(S, _visible_from_s(S), spec.fraction, KINDS[spec.kind], rng, shift_px)
        k = self.est.k
        self.est.fit(Q, c.s)
        self.est.k = k
        return int(c.rows.size)


class SecantSource:
    """Broyden (``rls=False``) or RLS (``rls=True``): one J updated from the last motion.

    The initial J is measured by orthogonal motions of each joint about the start
    (central differences through the feature source).  RLS starts from
    ``P = I / probe_step**2`` (the information of one probing motion per joint).
    """

    def __init__(
        self, rls: bool, alpha: float, rho: float, probe_step: float, lower: Array, upper: Array
    ) -> None:
        self.name = "rls" if rls else "broyden"
        self.rls = rls
        self.alpha, self.rho = alpha, rho
        self.probe_step = probe_step
        self.lower, self.upper = lower, upper
        self.J = np.zeros((0, 0))
        self.P = np.zeros((0, 0))
        self.q_prev: Array | None = None
        self.s_prev: Array | None = None

    def start(self, q: Array, s: Array, probe: Callable[[Array], Array]) -> int:
        plus, minus = probe_motions(q, self.probe_step, self.lower, self.upper)
        s_rows = probe(np.concatenate([plus, minus]))
        N = q.size
        self.J = _orthogonal_jacobian(q, s_rows[:N], s_rows[N:], plus, minus)
        self.P = np.eye(N) / self.probe_step**2
        return 2 * N

    @property
    def memory_size(self) -> int:
        return 0

    def step(self, q: Array, s_query: Array, s_seen: Array) -> Estimate:
        if self.q_prev is not None and self.s_prev is not None:
            dq = q - self.q_prev
            ds = s_seen - self.s_prev
            if self.rls:
                self.J, self.P = rls_update(self.J, self.P, dq, ds, self.rho)
            else:
                self.J = broyden_update(self.J, dq, ds, self.alpha)
        self.q_prev, self.s_prev = q.copy(), s_seen.copy()
        return Estimate(J=self.J)

    def jump(self, q: Array, s_seen: Array) -> None:
        self.q_prev, self.s_prev = None, None

    def corrupt_memory(self, spec: OutlierSpec, rng: np.random.Generator, shift_px: float) -> int:
        return 0


class AnalyticSource:
    """The simulator's exact Jacobian (the calibrated IBVS ceiling)."""

    name = "analytic"

    def __init__(self, scene: Scene) -> None:
        self.scene = scene

    def start(self, q: Array, s: Array, probe: Callable[[Array], Array]) -> int:
        return 0

    @property
    def memory_size(self) -> int:
        return 0

    def step(self, q: Array, s_query: Array, s_seen: Array) -> Estimate:
        return Estimate(J=exact_jacobian(self.scene, q[None, :])[0])

    def jump(self, q: Array, s_seen: Array) -> None:
        return None

    def corrupt_memory(self, spec: OutlierSpec, rng: np.random.Generator, shift_px: float) -> int:
        return 0


def make_jacobian_source(
    scene: Scene, opts: ServoOptions, memory: tuple[Array, Array] | None
) -> JacobianSource:
    lower, upper = scene.robot.lower_array, scene.robot.upper_array
    if opts.estimator in MEMORY_ESTIMATORS:
        return MemorySource(
            opts.estimator,
            opts.k,
            memory,
            opts.probe_step,
            lower,
            upper,
            warm_start=opts.warm_start,
            tol=opts.tol,
            max_iter=opts.max_iter,
            backend=opts.backend,
        )
    if opts.estimator in ("broyden", "rls"):
        return SecantSource(
            opts.estimator == "rls", opts.alpha, opts.rho, opts.probe_step, lower, upper
        )
    if opts.estimator == "analytic":
        return AnalyticSource(scene)
    raise VmjError(f"unknown --estimator {opts.estimator!r}; choose one of {', '.join(ESTIMATORS)}")


# --------------------------------------------------------------------------- poses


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


def _check_pose(scene: Scene, q: Array, what: str) -> Array:
    q = np.asarray(q, dtype=np.float64).reshape(-1)
    if q.size != scene.n_joints:
        raise VmjError(f"{what}: expected {scene.n_joints} joint values, got {q.size}")
    if not np.all(np.isfinite(q)):
        raise VmjError(f"{what}: values must be finite")
    robot = scene.robot
    bad = (q < robot.lower_array) | (q > robot.upper_array)
    if bad.any():
        j = int(np.argmax(bad))
        raise VmjError(
            f"{what}: joint {j} = {q[j]:.4g} rad is outside its limits "
            f"[{robot.lower[j]}, {robot.upper[j]}]"
        )
    return q


# --------------------------------------------------------------------------- the loop


@dataclass
class ServoResult:
    """The log (one row per step, :meth:`columns`) and the run summary."""

    log: dict[str, np.ndarray]
    summary: dict[str, Any]
    start: Array
    goal: Array
    s_goal: Array
    timing: dict[str, float] = field(default_factory=dict)

    @property
    def status(self) -> str:
        return str(self.summary["status"])


@contextlib.contextmanager
def single_threaded_kernels() -> Iterator[None]:
    """Run numba's parallel kernels on one thread inside the block.

    The loop asks for one Jacobian a step (a batch of one query): the parallel IRLS
    kernel's thread team has nothing to share out, and on a busy machine its
    synchronisation cost 8 ms a call against 0.3 ms on one thread (measured).
    """
    try:
        import numba
    except ImportError:  # pragma: no cover - numba is a dependency
        yield
        return
    before = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        yield
    finally:
        numba.set_num_threads(before)


def _image_source_features(scene: Scene, stack: contextlib.ExitStack) -> FeatureFn:
    from vmj.sim.image_source import ImageSource

    src = stack.enter_context(ImageSource(scene))

    def feats(q: Array) -> tuple[Array, BoolArray]:
        s, vis = src.features(q)
        return np.asarray(s, dtype=np.float64), np.asarray(vis, dtype=bool)

    return feats


def servo(
    scene: Scene,
    opts: ServoOptions,
    start: Array | None = None,
    goal: Array | None = None,
    memory: tuple[Array, Array] | None = None,
    *,
    features: FeatureFn | None = None,
    jacobian_source: JacobianSource | None = None,
    s_goal: Array | None = None,
    progress: Callable[[int], None] | None = None,
) -> ServoResult:
    """Run one closed loop; see the module docstring.

    ``start``/``goal`` default to a draw from the babbling region (the ``seed``'s pose
    stream).  ``memory`` is ``(Q (P, N), S (P, M))`` (copied, never modified).
    ``features`` replaces the feature source (``q (B, N) -> (s, visible)``, e.g. to
    inject lost frames), ``jacobian_source`` the estimator, ``s_goal`` the taught goal
    features (the goal pose is then only used for the position error).
    """
    N, M = scene.n_joints, scene.n_features
    L = M // 2
    opts.validate(N)
    robot = scene.robot
    lower, upper = robot.lower_array, robot.upper_array
    ss = np.random.SeedSequence(opts.seed)
    rng_pose, rng_noise, rng_outlier = (np.random.default_rng(x) for x in ss.spawn(3))
    if start is None or goal is None:
        d_start, d_goal = draw_start_goal(scene, rng_pose)
        start = d_start if start is None else start
        goal = d_goal if goal is None else goal
    q0 = _check_pose(scene, start, "--start")
    if s_goal is None:
        q_goal = _check_pose(scene, goal, "--goal")
    else:
        q_goal = np.asarray(goal, dtype=np.float64).reshape(-1)
        if q_goal.size != N:
            raise VmjError(f"--goal: expected {N} joint values, got {q_goal.size}")
    if memory is not None:
        Qm, Sm = (np.asarray(a, dtype=np.float64) for a in memory)
        if Qm.ndim != 2 or Qm.shape[1] != N or Sm.ndim != 2 or Sm.shape[1] != M:
            raise VmjError(
                f"the memory has N={Qm.shape[-1]} joints and M={Sm.shape[-1]} features "
                f"but the scene has N={N} and M={M}"
            )
        if Qm.shape[0] != Sm.shape[0]:
            raise VmjError(
                f"the memory has {Qm.shape[0]} joint rows but {Sm.shape[0]} feature rows"
            )
        if not np.all(np.isfinite(Sm)):
            raise VmjError("the memory's features contain NaN or inf")
        memory = (Qm.copy(), Sm.copy())
    source = (
        jacobian_source
        if jacobian_source is not None
        else make_jacobian_source(scene, opts, memory)
    )

    with contextlib.ExitStack() as stack:
        stack.enter_context(single_threaded_kernels())
        if features is not None:
            raw = features
        elif opts.source == "image":
            raw = _image_source_features(scene, stack)
        else:

            def raw(q: Array) -> tuple[Array, BoolArray]:
                return geometric_features(scene, q)

        def observe(q: Array) -> tuple[Array, BoolArray]:
            """Tracked features of joint rows ``q`` (B, N), with the optional pixel noise."""
            s, vis = raw(np.atleast_2d(q))
            if opts.noise_px > 0:
                noise = rng_noise.normal(0.0, opts.noise_px, size=s.shape)
                s = np.where(np.repeat(vis, 2, axis=1), s + noise, 0.0)
            return s, vis

        # teach the goal by showing
        if s_goal is None:
            sg, vis_goal = observe(q_goal[None, :])
            s_goal = sg[0]
            vis_goal = vis_goal[0]
        else:
            s_goal = np.asarray(s_goal, dtype=np.float64).reshape(-1)
            if s_goal.size != M:
                raise VmjError(f"the goal features have {s_goal.size} values, the scene {M}")
            vis_goal = ~((s_goal[0::2] == 0.0) & (s_goal[1::2] == 0.0))
        if 2 * int(vis_goal.sum()) < N:
            raise VmjError(
                f"the camera sees only {int(vis_goal.sum())} of {L} markers at the goal; "
                f"at least {-(-N // 2)} are needed to servo {N} joints"
            )
        rows_goal = np.repeat(vis_goal, 2)
        p_goal = robot.tool_pose(q_goal[None, :])[0, :3, 3]

        s, vis = observe(q0[None, :])
        s, vis = s[0], vis[0]
        n_probe = source.start(q0, s, lambda rows: observe(rows)[0])

        n_rows = opts.steps + 1
        log_q = np.full((n_rows, N), np.nan)
        log_s = np.full((n_rows, M), np.nan)
        log_vis = np.zeros((n_rows, L), dtype=bool)
        log_dq = np.zeros((n_rows, N))
        log_err = np.full(n_rows, np.nan)
        log_cond = np.full(n_rows, np.nan)
        log_mem = np.zeros(n_rows, dtype=np.int64)
        log_inl = np.full(n_rows, -1, dtype=np.int64)
        log_it = np.full(n_rows, -1, dtype=np.int64)
        log_status = np.full(n_rows, NO_ESTIMATE, dtype=np.int8)
        log_leg = np.zeros(n_rows, dtype=np.int64)
        log_out = np.zeros(n_rows, dtype=bool)
        log_clamped = np.zeros(n_rows, dtype=bool)
        log_limited = np.zeros(n_rows, dtype=bool)

        monitor = DivergenceMonitor(opts.diverge_window, opts.diverge_ratio, opts.diverge_margin_px)
        pending = sorted(opts.outliers, key=lambda o: o.start)
        active: list[OutlierSpec] = []
        n_corrupted_memory = 0
        leg = 0
        leg_steps: list[int] = []
        leg_start_step = 0
        status = "max_steps"
        q = q0.copy()
        est_time = 0.0
        t_loop = time.perf_counter()
        last = 0
        for step in range(n_rows):
            last = step
            log_q[step] = q
            log_s[step] = s
            log_vis[step] = vis
            log_leg[step] = leg
            log_mem[step] = source.memory_size
            rows = rows_goal & np.repeat(vis, 2)
            err_vec = s[rows] - s_goal[rows]
            err = float(np.sqrt(err_vec @ err_vec))
            log_err[step] = err
            if progress is not None:
                progress(1)
            if not rows.any():
                status = "lost"
                break
            if err < opts.threshold_px and bool(np.all(vis[vis_goal])):
                leg_steps.append(step - leg_start_step)
                if leg + 1 < opts.legs:
                    if step == opts.steps:
                        break  # legs left but no steps: max_steps
                    # the arm is put back at the start; the memory keeps what it learned
                    leg += 1
                    leg_start_step = step + 1
                    q = q0.copy()
                    s1, v1 = observe(q[None, :])
                    s, vis = s1[0], v1[0]
                    source.jump(q, s)
                    monitor.reset()
                    continue
                status = "converged"
                break
            if opts.detect_divergence and monitor.push(err):
                status = "diverged"
                break
            if step == opts.steps:
                break
            # outliers: the estimator's view of the data
            while pending and pending[0].start <= step:
                spec = pending.pop(0)
                n_corrupted_memory += source.corrupt_memory(spec, rng_outlier, opts.shift_px)
                active.append(spec)
            s_seen = s
            for spec in active:
                if rng_outlier.random() < spec.fraction:
                    c = corrupt_rows(
                        s_seen[None, :],
                        vis[None, :],
                        np.zeros(1, dtype=np.int64),
                        KINDS[spec.kind],
                        rng_outlier,
                        opts.shift_px,
                    )
                    s_seen = c.s[0]
                    log_out[step] = True
            t0 = time.perf_counter()
            est = source.step(q, s, s_seen)
            est_time += time.perf_counter() - t0
            J = np.asarray(est.J, dtype=np.float64)
            res = control_step(q, J[rows], err_vec, opts.gain, opts.max_step, lower, upper)
            if not (np.all(res.q_next >= lower) and np.all(res.q_next <= upper)):
                raise AssertionError("internal error: a command outside the joint limits")
            log_cond[step] = res.cond
            log_inl[step] = est.n_inliers
            log_it[step] = est.iterations
            log_status[step] = est.status
            log_dq[step] = res.q_next - q
            log_clamped[step] = res.clamped
            log_limited[step] = res.limited
            q = res.q_next
            s1, v1 = observe(q[None, :])
            s, vis = s1[0], v1[0]
        loop_time = time.perf_counter() - t_loop

    n = last + 1
    p_now = robot.tool_pose(log_q[:n])[:, :3, 3]
    pos_err = np.linalg.norm(p_now - p_goal[None, :], axis=1)
    log: dict[str, np.ndarray] = {
        "step": np.arange(n, dtype=np.int64),
        "t": np.arange(n, dtype=np.float64) / CAMERA_HZ,
        "leg": log_leg[:n],
    }
    for j in range(N):
        log[f"q_{j}"] = np.ascontiguousarray(log_q[:n, j])
    for i in range(M):
        log[f"s_{i}"] = np.ascontiguousarray(log_s[:n, i])
    for i in range(L):
        log[f"visible_{i}"] = np.ascontiguousarray(log_vis[:n, i])
    for j in range(N):
        log[f"dq_{j}"] = np.ascontiguousarray(log_dq[:n, j])
    log.update(
        image_error_px=log_err[:n],
        position_error_m=pos_err,
        cond=log_cond[:n],
        memory_size=log_mem[:n],
        estimator=np.array([source.name] * n, dtype=object),
        n_inliers=log_inl[:n],
        iterations=log_it[:n],
        status=log_status[:n],
        n_visible=log_vis[:n].sum(axis=1).astype(np.int64),
        outlier=log_out[:n],
        clamped=log_clamped[:n],
        limited=log_limited[:n],
    )
    n_commands = int(np.count_nonzero(log_status[:n] != NO_ESTIMATE))
    summary: dict[str, Any] = {
        "status": status,
        "estimator": source.name,
        "steps": n_commands,
        "legs_completed": len(leg_steps),
        "leg_steps": leg_steps,
        "final_image_error_px": float(log_err[n - 1]),
        "final_position_error_m": float(pos_err[-1]),
        "initial_image_error_px": float(log_err[0]),
        "memory_size_start": int(log_mem[0]),
        "memory_size_end": int(source.memory_size),
        "probing_frames": int(n_probe),
        "corrupted_memory_rows": int(n_corrupted_memory),
        "corrupted_new_pairs": int(log_out[:n].sum()),
        "start": [float(x) for x in q0],
        "goal": [float(x) for x in q_goal],
    }
    timing = {
        "loop_s": loop_time,
        "estimator_s": est_time,
        "steps_per_s": n / loop_time if loop_time > 0 else float("inf"),
        "estimator_ms_per_step": 1e3 * est_time / max(n_commands, 1),
    }
    return ServoResult(
        log=log, summary=summary, start=q0, goal=q_goal, s_goal=s_goal, timing=timing
    )
