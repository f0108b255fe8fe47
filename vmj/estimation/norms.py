"""M-estimators on the standardized residual ``z = e / sigma``.

Small classes in the style of ``statsmodels.robust.norms``: ``rho(z)`` is the loss,
``psi(z) = d rho / dz`` the influence function and ``weights(z) = psi(z) / z`` the
IRLS weight function (with its finite limit at ``z = 0``).  The residuals used by
the Jacobian estimator are non-negative norms ``e_k = ||ds_k - J dq_k||``, but every
function accepts any real ``z`` and is symmetric (``rho``, ``weights`` even, ``psi``
odd).

Each class stores its tuning constant unchanged as an attribute.  ``KERNEL_CODE``
and :meth:`Norm.kernel_params` describe the norm to the compiled (numba) kernel, whose
``weight`` has one branch per code; a norm without a code (``-1``) runs on the numpy
backend only, and a code the kernel does not know is an error, never another norm.

A new norm is one class here and one entry in :data:`NORMS` (plus, to run compiled, a
code and one branch in ``weight`` of :mod:`vmj.estimation._kernel`).
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np
from numpy.typing import ArrayLike

from vmj import plugins
from vmj._types import Array

__all__ = [
    "L1",
    "NORMS",
    "Cauchy",
    "GemanMcClure",
    "Huber",
    "LeastSquares",
    "Norm",
    "TukeyBiweight",
    "method_label",
    "report_order",
]


def _f(z: ArrayLike) -> Array:
    return np.asarray(z, dtype=np.float64)


class Norm:
    """Base class: subclasses implement ``rho``, ``psi`` and ``weights``."""

    #: the registry key: the method is ``irls-<name>``
    name: str = "norm"
    #: the short label of reports and figures (``IRLS-<label>``)
    label: str = "NORM"
    #: where reports list the norm's estimator (ascending; ties by name)
    report_order: int = 99
    #: integer id understood by the fused numba kernel (-1: numpy backend only)
    KERNEL_CODE: ClassVar[int] = -1

    def rho(self, z: ArrayLike) -> Array:
        raise NotImplementedError

    def psi(self, z: ArrayLike) -> Array:
        raise NotImplementedError

    def weights(self, z: ArrayLike) -> Array:
        raise NotImplementedError

    def kernel_params(self) -> tuple[float, float]:
        """Two floats the compiled kernel needs (meaning depends on the norm)."""
        return (0.0, 0.0)

    def inlier_weight(self) -> float:
        """Weight at or above which a neighbour counts as an inlier: ``0.5 * weights(0)``."""
        return 0.5 * float(self.weights(0.0))

    def __repr__(self) -> str:
        params = ", ".join(f"{k}={v!r}" for k, v in vars(self).items())
        return f"{type(self).__name__}({params})"


class LeastSquares(Norm):
    """``rho = z**2 / 2``, ``psi = z``, ``w = 1``."""

    name = "ls"
    report_order = 1
    label = "LS"
    KERNEL_CODE = 0

    def rho(self, z: ArrayLike) -> Array:
        z = _f(z)
        return 0.5 * z * z

    def psi(self, z: ArrayLike) -> Array:
        return _f(z).copy()

    def weights(self, z: ArrayLike) -> Array:
        return np.ones_like(_f(z))


class L1(Norm):
    """``rho = |z|``, ``psi = sign(z)``, ``w = 1 / max(|z|, eps)``.

    The weight is unbounded at 0; it is capped at ``1 / eps`` (``eps = 1e-6`` by
    default).  ``weights(0)`` is therefore ``1 / eps`` and the usual inlier rule
    ``w >= weights(0) / 2`` would count almost no one, so :meth:`inlier_weight` is
    ``0.5`` here (``|z| <= 2``).
    """

    name = "l1"
    report_order = 2
    label = "L1"
    KERNEL_CODE = 1

    def __init__(self, eps: float = 1e-6) -> None:
        self.eps = eps

    def rho(self, z: ArrayLike) -> Array:
        return np.abs(_f(z))

    def psi(self, z: ArrayLike) -> Array:
        return np.sign(_f(z))

    def weights(self, z: ArrayLike) -> Array:
        return 1.0 / np.maximum(np.abs(_f(z)), self.eps)

    def kernel_params(self) -> tuple[float, float]:
        return (float(self.eps), 0.0)

    def inlier_weight(self) -> float:
        return 0.5


class Huber(Norm):
    """``rho = z**2/2`` for ``|z| <= t``, else ``t|z| - t**2/2``; ``w = min(1, t/|z|)``."""

    name = "huber"
    report_order = 3
    label = "HUBER"
    KERNEL_CODE = 2

    def __init__(self, t: float = 1.345) -> None:
        self.t = t

    def rho(self, z: ArrayLike) -> Array:
        a = np.abs(_f(z))
        t = self.t
        return np.where(a <= t, 0.5 * a * a, t * a - 0.5 * t * t)

    def psi(self, z: ArrayLike) -> Array:
        return np.clip(_f(z), -self.t, self.t)

    def weights(self, z: ArrayLike) -> Array:
        a = np.abs(_f(z))
        return self.t / np.maximum(a, self.t)

    def kernel_params(self) -> tuple[float, float]:
        return (float(self.t), 0.0)


class TukeyBiweight(Norm):
    """``rho = c**2/6 (1 - (1 - (z/c)**2)**3)`` for ``|z| <= c`` else ``c**2/6``;
    ``w = (1 - (z/c)**2)**2`` inside, 0 outside (``c = 4.6851``: 95 % Gaussian efficiency)."""

    name = "bw"
    report_order = 5
    label = "BW"
    KERNEL_CODE = 3

    def __init__(self, c: float = 4.6851) -> None:
        self.c = c

    def rho(self, z: ArrayLike) -> Array:
        z = _f(z)
        c = self.c
        u = np.minimum((z / c) ** 2, 1.0)
        return c * c / 6.0 * (1.0 - (1.0 - u) ** 3)

    def psi(self, z: ArrayLike) -> Array:
        z = _f(z)
        return z * self.weights(z)

    def weights(self, z: ArrayLike) -> Array:
        z = _f(z)
        u = (z / self.c) ** 2
        return np.where(u <= 1.0, (1.0 - np.minimum(u, 1.0)) ** 2, 0.0)

    def kernel_params(self) -> tuple[float, float]:
        return (float(self.c), 0.0)


class GemanMcClure(Norm):
    """The paper's ``rho = z**2 / (c**2 + z**2)`` (``c = 1``: ``e**2 / (e**2 + sigma**2)``);
    ``psi = 2 c**2 z / (c**2 + z**2)**2``, ``w = 2 c**2 / (c**2 + z**2)**2``."""

    name = "gm"
    report_order = 6
    label = "GM"
    KERNEL_CODE = 4

    def __init__(self, c: float = 1.0) -> None:
        self.c = c

    def rho(self, z: ArrayLike) -> Array:
        z2 = _f(z) ** 2
        return z2 / (self.c**2 + z2)

    def psi(self, z: ArrayLike) -> Array:
        z = _f(z)
        return z * self.weights(z)

    def weights(self, z: ArrayLike) -> Array:
        c2 = self.c**2
        d = c2 + _f(z) ** 2
        return 2.0 * c2 / (d * d)

    def kernel_params(self) -> tuple[float, float]:
        return (float(self.c), 0.0)


class Cauchy(Norm):
    """``rho = c**2/2 log(1 + (z/c)**2)``, ``psi = z / (1 + (z/c)**2)``,
    ``w = 1 / (1 + (z/c)**2)`` (``c = 2.3849``: 95 % Gaussian efficiency)."""

    name = "cauchy"
    report_order = 4
    label = "CAUCHY"
    KERNEL_CODE = 5

    def __init__(self, c: float = 2.3849) -> None:
        self.c = c

    def rho(self, z: ArrayLike) -> Array:
        c = self.c
        return 0.5 * c * c * np.log1p((_f(z) / c) ** 2)

    def psi(self, z: ArrayLike) -> Array:
        z = _f(z)
        return z * self.weights(z)

    def weights(self, z: ArrayLike) -> Array:
        return 1.0 / (1.0 + (_f(z) / self.c) ** 2)

    def kernel_params(self) -> tuple[float, float]:
        return (float(self.c), 0.0)


#: the norm registry: method names (``irls-<name>``), CLI choices, the servo's control
#: norms and report labels all derive from it; a norm with a ``KERNEL_CODE`` of
#: :data:`vmj.estimation._kernel.KERNEL_CODES` also runs compiled
NORMS: dict[str, Norm] = {
    "ls": LeastSquares(),
    "l1": L1(),
    "huber": Huber(),
    "bw": TukeyBiweight(),
    "gm": GemanMcClure(),
    "cauchy": Cauchy(),
}
# the norms installed plugins add (entry-point group ``vmj.norms``: a Norm, numpy only)
plugins.extend("vmj.norms", NORMS, Norm)


def report_order() -> tuple[str, ...]:
    """The estimators in the order reports list them: ``lls``, then ``irls-<name>`` by
    each norm's ``report_order`` (the paper's Table I, least robust first)."""
    norms = sorted(NORMS.values(), key=lambda n: (n.report_order, n.name))
    return ("lls", *(f"irls-{n.name}" for n in norms))


def method_label(method: str) -> str:
    """The report label of an estimator: ``LLS`` or ``IRLS-<norm label>``; a variant's
    tags (``irls-gm[model=quadratic]``: a local model, a sweep's estimate axes) follow."""
    base, bracket, rest = method.partition("[")
    tail = f" [{rest}" if bracket else ""
    if base == "lls":
        return "LLS" + tail
    return f"IRLS-{NORMS[base.removeprefix('irls-')].label}" + tail
