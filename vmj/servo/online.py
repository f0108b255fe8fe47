"""Online Jacobian sources: one J updated from the last motion, the filters' loop side.

:class:`OnlineSource` is what every online source of the loop shares, and what a
plugin subclasses: the start of Broyden's (the initial J by ``2N`` orthogonal probing
motions about the start, central differences through the feature source), the last
pair kept, and each step one :meth:`OnlineSource.update` from the motion ``dq`` and
the feature change ``ds`` it caused.  A subclass sets ``name`` and writes ``update``
(and ``begin``, to set up its state once J0 is known); its constructor takes the
loop's options (:class:`~vmj.servo.options.ServoOptions`) and the joint limits.

The filters of :mod:`vmj.servo.filters` are the subclasses here: ``kf``, ``mckf``,
``rmckf``, ``broyden-forget`` and ``broyden-dynamic``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vmj._types import Array, BoolArray, FeatureMap
from vmj.servo.filters import (
    dynamic_broyden_update,
    kf_update,
    mckf_update,
    prior_blocks,
    rmckf_update,
)
from vmj.servo.options import OutlierSpec, ServoOptions
from vmj.servo.secant import rls_update

__all__ = [
    "FILTER_SOURCES",
    "DynamicBroydenSource",
    "Estimate",
    "ForgetfulBroydenSource",
    "KalmanSource",
    "OnlineSource",
    "orthogonal_jacobian",
    "probe_motions",
]


@dataclass
class Estimate:
    """What a Jacobian source returns each step."""

    J: Array  # (M, N)
    status: int = 0
    iterations: int = -1
    n_inliers: int = -1
    #: (M,) False where this step's estimate has no value for a row of J (that row of
    #: ``J`` then holds the last good estimate's); None when every row was estimated
    rows_ok: BoolArray | None = None


def probe_motions(q: Array, h: float, lower: Array, upper: Array) -> tuple[Array, Array]:
    """Orthogonal motions ``q +- h e_j`` (clipped to the limits): ``(plus, minus)`` ``(N, N)``."""
    N = q.size
    plus = np.minimum(q[None, :] + h * np.eye(N), upper)
    minus = np.maximum(q[None, :] - h * np.eye(N), lower)
    return plus, minus


def orthogonal_jacobian(s_plus: Array, s_minus: Array, plus: Array, minus: Array) -> Array:
    """Central differences ``(s(q + h e_j) - s(q - h e_j)) / (q+_j - q-_j)`` ``(M, N)``."""
    width = np.diag(plus) - np.diag(minus)
    J: Array = ((s_plus - s_minus) / width[:, None]).T
    return J


class OnlineSource:
    """A Jacobian source that updates one J from the last motion (no memory)."""

    name: str = "online"

    def __init__(self, opts: ServoOptions, lower: Array, upper: Array) -> None:
        self.opts = opts
        self.lower, self.upper = lower, upper
        self.J: Array = np.zeros((0, 0))
        self.q_prev: Array | None = None
        self.s_prev: Array | None = None
        #: fixed-point passes of the last update (-1: the source does not iterate)
        self.iterations = -1

    def start(self, q: Array, s: Array, probe: FeatureMap) -> int:
        plus, minus = probe_motions(q, self.opts.probe_step, self.lower, self.upper)
        s_rows = probe(np.concatenate([plus, minus]))
        N = q.size
        self.J = orthogonal_jacobian(s_rows[:N], s_rows[N:], plus, minus)
        self.begin(self.J)
        return 2 * N

    def begin(self, J0: Array) -> None:
        """Set up the state once the initial J ``(M, N)`` is known (nothing by default)."""
        return None

    def start_from(self, J0: Array) -> None:
        """Start from a given J ``(M, N)`` instead of probing."""
        self.J = np.array(J0, dtype=np.float64)
        self.begin(self.J)

    def update(self, dq: Array, ds: Array) -> None:
        """Update ``self.J`` from the motion ``dq`` ``(N,)`` and feature change ``ds``."""
        raise NotImplementedError

    @property
    def memory_size(self) -> int:
        return 0

    def step(self, q: Array, s_query: Array, s_seen: Array) -> Estimate:
        if self.q_prev is not None and self.s_prev is not None:
            self.update(q - self.q_prev, s_seen - self.s_prev)
        self.q_prev, self.s_prev = q.copy(), s_seen.copy()
        return Estimate(J=self.J, iterations=self.iterations)

    def jump(self, q: Array, s_seen: Array) -> None:
        self.q_prev, self.s_prev = None, None

    def corrupt_memory(self, spec: OutlierSpec, rng: np.random.Generator, shift_px: float) -> int:
        return 0


def _prior_variance(opts: ServoOptions) -> float:
    """The variance of a probed J0's entry: a central difference of two features of
    variance ``r`` over ``2h``, ``2 r / (2h)^2``."""
    return 2.0 * opts.measurement_noise / (2.0 * opts.probe_step) ** 2


class KalmanSource(OnlineSource):
    """``kf``, ``mckf`` or ``rmckf``: J's rows filtered, one ``N x N`` covariance block each."""

    name: str = "kf"

    def begin(self, J0: Array) -> None:
        M, N = J0.shape
        self.P = prior_blocks(M, N, _prior_variance(self.opts))

    def update(self, dq: Array, ds: Array) -> None:
        o = self.opts
        q, r = o.process_noise, o.measurement_noise
        if self.name == "kf":
            self.J, self.P = kf_update(self.J, self.P, dq, ds, q, r)
            return
        filt = mckf_update if self.name == "mckf" else rmckf_update
        self.J, self.P, self.iterations = filt(
            self.J, self.P, dq, ds, q, r, o.kernel_bw, o.fpi_tol, o.fpi_max_iter
        )


class CorrentropySource(KalmanSource):
    """``mckf``: the maximum-correntropy Kalman filter."""

    name: str = "mckf"


class RegularisedCorrentropySource(KalmanSource):
    """``rmckf``: the regularised maximum-correntropy Kalman filter."""

    name: str = "rmckf"


class ForgetfulBroydenSource(OnlineSource):
    """``broyden-forget``: Broyden with a forgetting factor, the exponentially weighted RLS
    of Hosoda and Asada (``forget``; ``P0 = I / probe_step^2`` as ``rls``)."""

    name: str = "broyden-forget"

    def begin(self, J0: Array) -> None:
        self.P = np.eye(J0.shape[1]) / self.opts.probe_step**2

    def update(self, dq: Array, ds: Array) -> None:
        self.J, self.P = rls_update(self.J, self.P, dq, ds, self.opts.forget)


class DynamicBroydenSource(OnlineSource):
    """``broyden-dynamic``: Piepmeier's dynamic Broyden update, step ``alpha``.

    Its target term is the feature change the target's own motion caused.  The loop's
    features are the arm's (a moving target moves the goal ``s*``, not ``s``), so the
    term is zero here and the update is Broyden's; a loop whose features move with the
    target sets :attr:`target_ds` before each step.
    """

    name: str = "broyden-dynamic"

    def begin(self, J0: Array) -> None:
        self.target_ds: Array = np.zeros(J0.shape[0])

    def update(self, dq: Array, ds: Array) -> None:
        self.J = dynamic_broyden_update(self.J, dq, ds, self.target_ds, self.opts.alpha)


#: the filters' sources by name (:data:`vmj.servo.registry.FILTERS`)
FILTER_SOURCES: dict[str, type[OnlineSource]] = {
    c.name: c
    for c in (
        KalmanSource,
        CorrentropySource,
        RegularisedCorrentropySource,
        ForgetfulBroydenSource,
        DynamicBroydenSource,
    )
}
