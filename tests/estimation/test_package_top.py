"""The package top: public names from ``vmj``, loaded lazily (``import vmj`` stays light)."""

from __future__ import annotations

import subprocess
import sys

import pytest

import vmj
from vmj.data import io
from vmj.errors import NotFittedError, ParameterError, VmjError
from vmj.estimation import irls, norms, params, result
from vmj.estimation.estimator import LocalJacobianEstimator
from vmj.servo.controller import ServoController

EXPECTED: dict[str, object] = {
    "LocalJacobianEstimator": LocalJacobianEstimator,
    "METHODS": params.METHODS,
    "Fit": result.Fit,
    "Status": result.Status,
    "differences": irls.differences,
    "irls": irls.irls,
    "lls": irls.lls,
    "NORMS": norms.NORMS,
    "Norm": norms.Norm,
    "LeastSquares": norms.LeastSquares,
    "L1": norms.L1,
    "Huber": norms.Huber,
    "TukeyBiweight": norms.TukeyBiweight,
    "GemanMcClure": norms.GemanMcClure,
    "Cauchy": norms.Cauchy,
    "Table": io.Table,
    "read_table": io.read_table,
    "write_table": io.write_table,
    "VmjError": VmjError,
    "ParameterError": ParameterError,
    "NotFittedError": NotFittedError,
    "ServoController": ServoController,
}


def test_every_public_name_resolves_to_its_definition() -> None:
    for name, obj in EXPECTED.items():
        assert getattr(vmj, name) is obj, name
    assert sorted(vmj.__all__) == sorted([*EXPECTED, "SCHEMA_VERSION", "__version__"])
    assert set(vmj.__all__) <= set(dir(vmj))
    from vmj import LocalJacobianEstimator as Top

    assert Top is LocalJacobianEstimator


def test_version_and_schema_are_defined_at_the_top() -> None:
    assert isinstance(vmj.__version__, str) and vmj.__version__.count(".") == 2
    assert vmj.SCHEMA_VERSION == 1


def test_an_unknown_name_is_an_attribute_error() -> None:
    with pytest.raises(AttributeError, match="no attribute 'Estimator'"):
        vmj.Estimator  # noqa: B018
    with pytest.raises(ImportError):
        exec("from vmj import Estimator", {})


def test_import_vmj_imports_no_numerical_library() -> None:
    code = (
        "import sys, vmj\n"
        "heavy = [m for m in ('numpy', 'scipy', 'pyarrow', 'numba') if m in sys.modules]\n"
        "print(','.join(heavy) or 'none')\n"
        "vmj.LocalJacobianEstimator\n"
        "print('numpy' in sys.modules, 'numba' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["none", "True", "False"]
