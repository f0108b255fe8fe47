"""The estimation layer's parameter rules: one table, one K rule, one backend rule.

:data:`ESTIMATOR_CONSTRAINTS` is the table (:mod:`vmj.params`) of the parameters of
:class:`vmj.estimation.estimator.LocalJacobianEstimator`, which :func:`vmj.estimation.irls.irls`,
``vmj estimate`` (:mod:`vmj.estimation.batch`), the servo and the CLI all check against.
:func:`check_k` is the one data-dependent rule for ``k`` and :func:`resolve_backend` the
one meaning of ``backend="auto"``.

Pure: no I/O, nothing printed; numba is not imported at module level.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from typing import Any, Literal

from vmj.errors import ParameterError, VmjError
from vmj.estimation.layouts import LAYOUTS
from vmj.estimation.models import MODELS
from vmj.estimation.norms import NORMS, Norm
from vmj.estimation.scale import SCALES
from vmj.estimation.starts import STARTS
from vmj.params import SEED, InstanceOf, Interval, OneOf, Table, check, validate

__all__ = [
    "BACKENDS",
    "ESTIMATOR_CONSTRAINTS",
    "INITS",
    "METHODS",
    "MODEL_NAMES",
    "NUMBA_MIN_WORK",
    "SCALES",
    "WEIGHTINGS",
    "KCappedWarning",
    "check_estimator_params",
    "check_k",
    "check_weighting",
    "kernels_compiled",
    "numba_available",
    "resolve_backend",
]

#: the estimators: local least squares (eq. 5) and IRLS (eq. 6) with each norm of the
#: registry :data:`vmj.estimation.norms.NORMS`, ``irls-<name>``
METHODS: tuple[str, ...] = ("lls", *(f"irls-{name}" for name in NORMS))
#: initial weights of IRLS, the keys of :data:`vmj.estimation.starts.STARTS`: centred cut,
#: the paper's literal cut, all ones, and the high-breakdown start from random minimal
#: subsets (not in the paper)
INITS: tuple[str, ...] = tuple(STARTS)
#: IRLS weights, the keys of :data:`vmj.estimation.layouts.LAYOUTS`: one per neighbour
#: (the paper), per (neighbour, marker) or per (neighbour, feature)
WEIGHTINGS: tuple[str, ...] = tuple(LAYOUTS)
#: local models, the keys of :data:`vmj.estimation.models.MODELS` (``linear``: the paper)
MODEL_NAMES: tuple[str, ...] = tuple(MODELS)
#: IRLS kernels; ``auto`` is resolved by :func:`resolve_backend`
BACKENDS: tuple[str, ...] = ("auto", "numpy", "numba")

#: with ``backend="auto"``, a one-shot batch uses the compiled kernel from this many
#: queries x neighbours on (see :func:`resolve_backend`)
NUMBA_MIN_WORK: int = 2_000_000

ESTIMATOR_CONSTRAINTS: Table = {
    "method": [OneOf(*METHODS)],
    "k": [Interval(int, 1, None), None],
    "radius": [Interval(float, 0, None, closed="neither"), None],
    "tol": [Interval(float, 0, None)],
    "max_iter": [Interval(int, 1, None)],
    "init": [OneOf(*INITS)],
    "scale": [OneOf(*SCALES)],
    "backend": [OneOf(*BACKENDS)],
    "exclude_self": [InstanceOf(bool)],
    "weighting": [OneOf(*WEIGHTINGS)],
    "seed": SEED,
    "model": [OneOf(*MODEL_NAMES)],
}


def check_estimator_params(params: Mapping[str, Any]) -> None:
    """Check ``params`` against :data:`ESTIMATOR_CONSTRAINTS` and "exactly one of k, radius".

    Names the table does not know are an error.  The cross rule applies when both
    ``k`` and ``radius`` are in ``params`` (an absent one counts as ``None`` when the
    other is given).
    """
    validate(params, ESTIMATOR_CONSTRAINTS)
    if "k" in params or "radius" in params:
        k, radius = params.get("k"), params.get("radius")
        if (k is None) == (radius is None):
            raise VmjError(
                "give exactly one of k (nearest neighbours) and radius (open ball), "
                f"got k={k!r}, radius={radius!r}"
            )


class KCappedWarning(UserWarning):
    """``k`` is more than the memory holds: every pair of the memory is a neighbour
    (:class:`~vmj.estimation.estimator.LocalJacobianEstimator` uses ``min(k, P)``)."""


def check_k(k: int, n_joints: int, n_rows: int | None = None, model: str = "linear") -> None:
    """The data-dependent rule for ``k``: at least the ``model``'s unknowns, at most ``n_rows``.

    A fit of an ``(M, N)`` Jacobian with the local ``model`` needs at least as many
    differences as the model has unknowns a feature (``N`` for the paper's linear model,
    ``N + 1`` affine, more for the curvature models: fewer would leave every estimate
    NaN, ``too_few_neighbours``); a memory of ``n_rows`` pairs has no more than ``n_rows``
    neighbours.  ``model="auto"`` is checked by :func:`vmj.estimation.kselect.check_auto`.
    Raises :class:`~vmj.errors.ParameterError` naming ``k``.
    """
    check("k", k, [Interval(int, 1, None)])
    if k < n_joints:
        raise ParameterError(
            "k",
            k,
            f"at least {n_joints}, the number of joints "
            "(fewer neighbours cannot determine the Jacobian)",
        )
    p = MODELS[model].n_unknowns(n_joints) if model in MODELS else n_joints
    if k < p:
        raise ParameterError(
            "k",
            k,
            f"at least {p}, the unknowns of the {model} model for {n_joints} joints "
            "(fewer neighbours cannot determine it; a simpler model needs fewer)",
        )
    if n_rows is not None and k > n_rows:
        raise ParameterError("k", k, f"at most {n_rows}, the number of pairs in the memory")


def check_weighting(weighting: str, n_features: int) -> None:
    """The data-dependent rule for ``weighting``: its layout must cut ``n_features`` rows
    (``marker`` needs an even ``n_features``).  Raises :class:`~vmj.errors.ParameterError`
    naming ``weighting``."""
    check("weighting", weighting, ESTIMATOR_CONSTRAINTS["weighting"])
    why = LAYOUTS[weighting].check(n_features)
    if why is not None:
        fits = [name for name, lay in LAYOUTS.items() if lay.check(n_features) is None]
        raise ParameterError(
            "weighting",
            weighting,
            f"{' or '.join(map(repr, fits))} for {n_features} features ({why})",
        )


def kernels_compiled() -> bool:
    """Whether numba's on-disk cache already holds the compiled IRLS kernel.

    ``False`` means the first ``backend="numba"`` call of this process will compile
    (several seconds; the CLI can say so first).  Looks for the ``cache=True`` index
    files numba writes beside (or, for a read-only install, instead of) the kernel's
    ``__pycache__``; imports neither numba nor numpy.
    """
    import sys
    from pathlib import Path

    here = Path(__file__).resolve().parent
    source = here / "_kernel.py"
    try:
        lines = source.read_text(encoding="utf-8").splitlines()
        # numba keys the cache on this file alone (not on the modules it calls into)
        mtime = source.stat().st_mtime
    except OSError:
        return False
    # numba names the index "<module>.<function>-<first line, decorator included>.pyXY.nbi"
    first = next((i for i, ln in enumerate(lines) if ln.startswith("def _kernel(")), None)
    if first is None:
        return False
    while first > 0 and lines[first - 1].startswith("@"):
        first -= 1
    name = f"_kernel._kernel-{first + 1}.py{sys.version_info[0]}{sys.version_info[1]}.nbi"
    dirs = [here / "__pycache__"]
    cache_dir = os.environ.get("NUMBA_CACHE_DIR")
    if cache_dir:
        dirs.append(Path(cache_dir))
    for d in dirs:
        for index in [d / name, *d.glob(f"**/{name}")]:
            try:
                if index.stat().st_mtime >= mtime:
                    return True
            except OSError:
                continue
    return False


def numba_available() -> bool:
    """Whether numba can be imported (imports it on the first call: about 0.5 s)."""
    try:
        import numba  # noqa: F401
    except ImportError:
        return False
    return True


def resolve_backend(
    backend: str, work: int, *, online: bool = False, norm: Norm | None = None
) -> Literal["numpy", "numba"]:
    """The IRLS kernel for ``backend``: ``"numpy"`` or ``"numba"``, the one rule.

    ``"numpy"`` and ``"numba"`` are returned as given (``"numba"`` without numba is a
    :class:`~vmj.errors.VmjError`).  ``"auto"`` is ``"numba"`` when numba is importable
    and either ``online`` or ``work`` (queries x neighbours of one batch) is at least
    :data:`NUMBA_MIN_WORK`; ``"numpy"`` otherwise.  Why: loading numba and its cached
    compiled code costs about 0.5 s per process; a one-shot batch below the threshold
    finishes sooner in numpy, while an online estimator (the servo: hundreds of calls
    in one process) repays the load.  Numba is imported only when it would be used.
    Every start, layout and norm with a kernel code runs on both; ``norm``, the IRLS
    norm to run (None: one with a kernel code, or ``lls``), without one
    (``KERNEL_CODE < 0``, a plugin's) runs on numpy: ``"auto"`` is ``"numpy"`` and
    ``"numba"`` an error.
    """
    check("backend", backend, ESTIMATOR_CONSTRAINTS["backend"])
    compiled = norm is None or type(norm).KERNEL_CODE >= 0
    if backend == "numpy":
        return "numpy"
    if backend == "numba":
        if not compiled:
            raise VmjError(f"the numba backend does not know the norm {type(norm).__name__}")
        if not numba_available():
            raise VmjError("backend 'numba' needs the numba package, which is not importable")
        return "numba"
    if compiled and (online or work >= NUMBA_MIN_WORK) and numba_available():
        return "numba"
    return "numpy"
