"""vmj: robust visual-motor Jacobian estimation for uncalibrated visual servoing.

The public names are importable from here (``from vmj import LocalJacobianEstimator``)
but loaded lazily, on first use, so that ``import vmj`` (and the CLI's start-up) does
not import numpy, scipy or pyarrow.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

__version__ = "0.1.0"
SCHEMA_VERSION = 1

if TYPE_CHECKING:
    from vmj.data.io import Table, read_table, write_table
    from vmj.errors import NotFittedError, ParameterError, VmjError
    from vmj.estimation.estimator import LocalJacobianEstimator
    from vmj.estimation.irls import differences, irls, lls
    from vmj.estimation.norms import (
        L1,
        NORMS,
        Cauchy,
        GemanMcClure,
        Huber,
        LeastSquares,
        Norm,
        TukeyBiweight,
    )
    from vmj.estimation.params import METHODS
    from vmj.estimation.result import Fit, Status
    from vmj.servo.controller import ServoController

#: public name -> the module that defines it
_LAZY: dict[str, str] = {
    "LocalJacobianEstimator": "vmj.estimation.estimator",
    "METHODS": "vmj.estimation.params",
    "Fit": "vmj.estimation.result",
    "Status": "vmj.estimation.result",
    "differences": "vmj.estimation.irls",
    "irls": "vmj.estimation.irls",
    "lls": "vmj.estimation.irls",
    "NORMS": "vmj.estimation.norms",
    "Norm": "vmj.estimation.norms",
    "LeastSquares": "vmj.estimation.norms",
    "L1": "vmj.estimation.norms",
    "Huber": "vmj.estimation.norms",
    "TukeyBiweight": "vmj.estimation.norms",
    "GemanMcClure": "vmj.estimation.norms",
    "Cauchy": "vmj.estimation.norms",
    "Table": "vmj.data.io",
    "read_table": "vmj.data.io",
    "write_table": "vmj.data.io",
    "VmjError": "vmj.errors",
    "ParameterError": "vmj.errors",
    "NotFittedError": "vmj.errors",
    "ServoController": "vmj.servo.controller",
}

__all__ = [
    "L1",
    "METHODS",
    "NORMS",
    "SCHEMA_VERSION",
    "Cauchy",
    "Fit",
    "GemanMcClure",
    "Huber",
    "LeastSquares",
    "LocalJacobianEstimator",
    "Norm",
    "NotFittedError",
    "ParameterError",
    "ServoController",
    "Status",
    "Table",
    "TukeyBiweight",
    "VmjError",
    "__version__",
    "differences",
    "irls",
    "lls",
    "read_table",
    "write_table",
]


def __getattr__(name: str) -> Any:
    """Import a public name's module on first access (PEP 562)."""
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'vmj' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value  # later look-ups skip this function
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
