"""Jacobian sources of the loop: the memory estimators, the secant updates, the exact J.

- :class:`MemorySource`: a :class:`~vmj.estimation.estimator.LocalJacobianEstimator`
  (given, or :func:`memory_estimator` of the options) over the visual-motor memory
  (A.2-A.7), the new pair appended every step; a memory of fewer than ``N + 1`` pairs
  is first topped up by ``2N`` orthogonal probing motions about the start (and the
  start itself); ``k_eff = min(k, P)`` neighbours.
- :class:`SecantSource`: Broyden or RLS (:mod:`vmj.servo.secant`) from an initial J
  measured by the same orthogonal motions.
- :class:`AnalyticSource`: the simulator's exact Jacobian (the calibrated ceiling).

``model="auto"`` (:func:`choose_model`): the memory estimator's local model is chosen once,
on the memory the run starts from, before the loop's first step.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Protocol

import numpy as np

from vmj import plugins
from vmj._types import Array, BoolArray, FeatureMap
from vmj.data.outliers import KINDS, corrupt_fraction, visible_from_features
from vmj.errors import VmjError
from vmj.estimation.estimator import LocalJacobianEstimator, method_norm
from vmj.estimation.kselect import KChoice, select_k
from vmj.estimation.models import AUTO
from vmj.estimation.one import predict_one
from vmj.estimation.params import check_k, resolve_backend
from vmj.estimation.result import Fit
from vmj.params import check
from vmj.servo.online import (
    FILTER_SOURCES,
    Estimate,
    OnlineSource,
    orthogonal_jacobian,
    probe_motions,
)
from vmj.servo.options import SERVO_CONSTRAINTS, OutlierSpec, ServoOptions
from vmj.servo.registry import GROUP, SOURCES
from vmj.servo.secant import broyden_update, rls_update
from vmj.sim.features import exact_jacobian
from vmj.sim.scene import Scene

__all__ = [
    "AnalyticSource",
    "Estimate",
    "JacobianSource",
    "MemorySource",
    "OnlineSource",
    "SecantSource",
    "check_memory",
    "choose_model",
    "clone",
    "make_jacobian_source",
    "memory_estimator",
    "plugin_source",
    "probe_motions",
]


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

    def start(self, q: Array, s: Array, probe: FeatureMap) -> int: ...

    def step(self, q: Array, s_query: Array, s_seen: Array) -> Estimate: ...

    def jump(self, q: Array, s_seen: Array) -> None: ...

    @property
    def memory_size(self) -> int: ...

    def corrupt_memory(
        self, spec: OutlierSpec, rng: np.random.Generator, shift_px: float
    ) -> int: ...


def check_memory(memory: tuple[Array, Array] | None, N: int, M: int) -> tuple[Array, Array] | None:
    """A copy of the memory ``(Q (P, N), S (P, M))``, checked against the scene's ``N``, ``M``."""
    if memory is None:
        return None
    Qm, Sm = (np.asarray(a, dtype=np.float64) for a in memory)
    if Qm.ndim != 2 or Qm.shape[1] != N or Sm.ndim != 2 or Sm.shape[1] != M:
        raise VmjError(
            f"the memory has N={Qm.shape[-1]} joints and M={Sm.shape[-1]} features "
            f"but the scene has N={N} and M={M}"
        )
    if Qm.shape[0] != Sm.shape[0]:
        raise VmjError(f"the memory has {Qm.shape[0]} joint rows but {Sm.shape[0]} feature rows")
    if not np.all(np.isfinite(Sm)):
        raise VmjError("the memory's features contain NaN or inf")
    return Qm.copy(), Sm.copy()


def _estimated_rows(fit: Fit, J: Array) -> BoolArray | None:
    """The rows of ``J`` (M, N) this fit estimated; None when it estimated them all.

    A row is estimated when it is finite and the fit's ``rows_ok`` (per-marker
    weighting; absent or None when every row is estimated) does not exclude it.
    """
    ok: BoolArray = np.all(np.isfinite(J), axis=1)
    if fit.rows_ok is not None:
        ok = ok & np.asarray(fit.rows_ok[0], dtype=bool)
    return None if bool(ok.all()) else ok


def clone(estimator: LocalJacobianEstimator) -> LocalJacobianEstimator:
    """A fresh, unfitted estimator with the same parameters (``sklearn.base.clone``'s rule:
    ``type(e)(**e.get_params())``)."""
    return type(estimator)(**estimator.get_params())


def memory_estimator(opts: ServoOptions) -> LocalJacobianEstimator:
    """The memory estimator ``opts`` describes: the one place the loop's options become a
    :class:`LocalJacobianEstimator` (the other parameters keep the estimator's defaults;
    ``model="auto"`` must first be resolved by :func:`choose_model`)."""
    if opts.model == AUTO:
        raise VmjError("model=auto is chosen on the memory first (vmj.servo.sources.choose_model)")
    return LocalJacobianEstimator(
        opts.estimator,
        k=opts.k,
        tol=opts.tol,
        max_iter=opts.max_iter,
        backend=opts.backend,
        weighting=opts.weighting,
        model=opts.model,
    )


def choose_model(
    opts: ServoOptions,
    memory: tuple[Array, Array] | None,
    estimator: LocalJacobianEstimator | None = None,
) -> tuple[ServoOptions, LocalJacobianEstimator | None, KChoice | None]:
    """``model="auto"`` resolved: the options (and the given ``estimator``, cloned) with the
    local model :func:`~vmj.estimation.kselect.select_k` chooses on ``memory`` for the
    run's ``k`` (seed 0, as ``vmj estimate``), and the choice; unchanged, with None, when
    the model is given or the source keeps no memory.  The choice is made once, on the
    memory the run starts from (memory outliers injected at a step come after it).
    Raises :class:`VmjError` without a memory, or with one too small to hold out.
    """
    if opts.model != AUTO or SOURCES[opts.estimator].kind != "memory":
        return opts, estimator, None
    local = memory_estimator(replace(opts, model="linear")) if estimator is None else estimator
    k = int(local.k or 0)
    if memory is None:
        raise VmjError(
            "model=auto chooses the local model on the starting memory, and this run has "
            "none: give a memory, or a model (linear, affine, quadratic)"
        )
    params = local.get_params() | {"model": AUTO}
    choice = select_k(params, memory[0], memory[1], ks=(k,))
    model = str(choice.model)
    chosen = None if estimator is None else clone(estimator).set_params(model=model)
    return replace(opts, model=model), chosen, choice


class MemorySource:
    """A :class:`LocalJacobianEstimator` over the visual-motor memory (A.2-A.7).

    The source works on a :func:`clone` of ``estimator`` (as scikit-learn's
    ``RANSACRegressor(estimator=...)``: the one given is never fitted); any of its
    parameters holds, but it must ask for ``k`` nearest neighbours (the loop uses
    ``min(k, P)`` of a memory of ``P`` pairs).  ``backend`` is resolved once
    (:func:`vmj.estimation.params.resolve_backend`, online: the loop calls the estimator
    every step; numpy for a norm without a kernel code) and the copy gets the concrete
    kernel.  Its ``k`` follows the memory
    through ``set_params``; it is never changed from outside otherwise.
    """

    def __init__(
        self,
        estimator: LocalJacobianEstimator,
        memory: tuple[Array, Array] | None,
        probe_step: float,
        lower: Array,
        upper: Array,
        warm_start: bool = True,
    ) -> None:
        self.est = clone(estimator)
        check("k", self.est.k, SERVO_CONSTRAINTS["k"])
        self.name = str(self.est.method)
        self.k = int(self.est.k or 0)  # checked: an integer
        self.memory = memory
        self.probe_step = probe_step
        self.lower, self.upper = lower, upper
        self.warm_start = warm_start and self.name != "lls"
        norm = method_norm(str(self.est.method))  # a plugin's norm runs on numpy
        online = resolve_backend(str(self.est.backend), 0, online=True, norm=norm)
        self.est.set_params(backend=online)
        self.J_prev: Array | None = None
        self._fitted = False

    def start(self, q: Array, s: Array, probe: FeatureMap) -> int:
        N = q.size
        check_k(self.k, N, model=str(self.est.model))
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
        self.load(Q, S)
        # load the compiled kernel now, outside the timed loop (the result is discarded)
        self.est.predict(q[None, :], s[None, :])
        return n_probe

    def load(self, Q: Array, S: Array) -> None:
        """Use the pairs ``(Q, S)`` as the memory (``k`` capped to its size)."""
        self.est.set_params(k=min(self.k, Q.shape[0]))
        self.est.fit(Q, S)
        self._fitted = True

    @property
    def memory_size(self) -> int:
        return self.est.memory_size_ if self._fitted else 0

    def step(self, q: Array, s_query: Array, s_seen: Array) -> Estimate:
        est = self.est
        k = min(self.k, est.memory_size_)
        if est.k != k:  # the memory is still smaller than k
            est.set_params(k=k)
        J0 = None
        if self.warm_start and self.J_prev is not None:
            J0 = self.J_prev
        fit = predict_one(est, q, s_query, J0)
        J = fit.J[0]
        rows_ok = _estimated_rows(fit, J)
        if rows_ok is None:
            self.J_prev = J
        elif self.J_prev is not None:
            J = np.where(rows_ok[:, None], J, self.J_prev)  # hold the last good rows
            if bool(rows_ok.any()):
                self.J_prev = J
        est.partial_fit(q[None, :], s_seen[None, :])
        return Estimate(
            J=J,
            status=int(fit.status[0]),
            iterations=int(fit.iterations[0]),
            n_inliers=int(fit.n_inliers[0]),
            rows_ok=rows_ok,
        )

    def jump(self, q: Array, s_seen: Array) -> None:
        return None

    def corrupt_memory(self, spec: OutlierSpec, rng: np.random.Generator, shift_px: float) -> int:
        Q = np.array(self.est.memory_q_)
        S = np.array(self.est.memory_s_)
        c = corrupt_fraction(
            S, visible_from_features(S), spec.fraction, KINDS[spec.kind], rng, shift_px
        )
        self.est.fit(Q, c.s)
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
        self.J: Array = np.zeros((0, 0))
        self.P: Array = np.zeros((0, 0))
        self.q_prev: Array | None = None
        self.s_prev: Array | None = None

    def start(self, q: Array, s: Array, probe: FeatureMap) -> int:
        plus, minus = probe_motions(q, self.probe_step, self.lower, self.upper)
        s_rows = probe(np.concatenate([plus, minus]))
        N = q.size
        self.J = orthogonal_jacobian(s_rows[:N], s_rows[N:], plus, minus)
        self.P = np.eye(N) / self.probe_step**2
        return 2 * N

    def start_from(self, J0: Array) -> None:
        """Start from a given J ``(M, N)`` instead of probing."""
        self.J = np.array(J0, dtype=np.float64)
        self.P = np.eye(self.J.shape[1]) / self.probe_step**2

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

    def start(self, q: Array, s: Array, probe: FeatureMap) -> int:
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


def plugin_source(name: str) -> type[OnlineSource]:
    """The class plugin ``name`` (entry-point group ``vmj.jacobian_sources``) points to:
    an :class:`OnlineSource` subclass whose ``name`` is ``name``."""
    cls = plugins.load(GROUP, name)
    if not (isinstance(cls, type) and issubclass(cls, OnlineSource)):
        raise plugins.PluginError(
            f"plugin {name!r} ({GROUP}) is {cls!r}, not a subclass of "
            "vmj.servo.sources.OnlineSource"
        )
    if cls.name != name:
        raise plugins.PluginError(
            f"plugin {name!r} ({GROUP}): its class is named {cls.name!r}; set name = {name!r}"
        )
    return cls


def make_jacobian_source(
    scene: Scene,
    opts: ServoOptions,
    memory: tuple[Array, Array] | None,
    estimator: LocalJacobianEstimator | None = None,
) -> JacobianSource:
    """The source ``opts.estimator`` names, set up from ``opts`` (``memory`` is not copied).

    The entry of :data:`vmj.servo.registry.SOURCES` says how: a memory estimator, an
    online update (secant, filter, or a plugin's :class:`OnlineSource`), the exact J.
    ``estimator`` replaces the memory estimator ``opts`` describes
    (:func:`memory_estimator`); ``opts.estimator`` must then name a memory estimator.
    """
    check("estimator", opts.estimator, SERVO_CONSTRAINTS["estimator"])
    lower, upper = scene.robot.lower_array, scene.robot.upper_array
    kind = SOURCES[opts.estimator].kind
    if estimator is not None and kind != "memory":
        memory_names = [e.name for e in SOURCES.values() if e.kind == "memory"]
        raise VmjError(
            f"an estimator object is a memory estimator, but the options' estimator is "
            f"{opts.estimator!r} (one of {', '.join(memory_names)} takes it)"
        )
    if kind == "memory":
        local = memory_estimator(opts) if estimator is None else estimator
        return MemorySource(local, memory, opts.probe_step, lower, upper, opts.warm_start)
    if kind in ("online", "plugin"):
        return online_source(opts, lower, upper)
    return AnalyticSource(scene)


def online_source(opts: ServoOptions, lower: Array, upper: Array) -> SecantSource | OnlineSource:
    """The online source ``opts.estimator`` names (a secant update, a filter, a plugin's
    :class:`OnlineSource`), for joints within ``lower``, ``upper`` (its probing motions)."""
    name = opts.estimator
    if name in ("broyden", "rls"):
        return SecantSource(name == "rls", opts.alpha, opts.rho, opts.probe_step, lower, upper)
    if SOURCES[name].kind == "plugin":
        return plugin_source(name)(opts, lower, upper)
    return FILTER_SOURCES[name](opts, lower, upper)
