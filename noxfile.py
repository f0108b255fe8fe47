"""Sessions: tests, lint, typecheck (the default), demo, bench, reproduce, servo_stats.

``nox -l`` lists them; ``nox -s NAME`` runs one.
"""

from __future__ import annotations

import nox

nox.options.default_venv_backend = "venv"
nox.options.sessions = ["tests", "lint", "typecheck"]
nox.options.reuse_existing_virtualenvs = True

PY = "3.11"

# Tool versions, pinned so that every machine lints and type-checks alike.
RUFF = "ruff==0.17.7"
MYPY = "mypy==2.4.1"
PANDAS_STUBS = "pandas-stubs==3.1.2.261202"
LINTED = ("vmj", "tests", "benchmarks", "noxfile.py")


@nox.session(python=PY)
def tests(session: nox.Session) -> None:
    """The test suite (pass extra pytest arguments after --)."""
    session.install("-e", ".[test]")
    session.run("pytest", *session.posargs)


@nox.session(python=PY)
def lint(session: nox.Session) -> None:
    """``ruff check`` (line length 100 enforced) and ``ruff format --check``."""
    session.install(RUFF)
    session.run("ruff", "check", *LINTED)
    session.run("ruff", "format", "--check", *LINTED)


@nox.session(python=PY)
def typecheck(session: nox.Session) -> None:
    """``mypy`` in strict mode over the package and the tests (see pyproject.toml)."""
    session.install("-e", ".[test]", MYPY, PANDAS_STUBS)
    session.run("mypy", *session.posargs)


@nox.session(python=PY)
def demo(session: nox.Session) -> None:
    """A small end-to-end run of the pipeline on the built-in simulation."""
    session.install("-e", ".")
    session.run("bash", "datasets/demo.sh", external=True)


@nox.session(python=PY)
def bench(session: nox.Session) -> None:
    """Benchmarks: collection, estimation (vs loop and statsmodels), servo latency."""
    session.install("-e", ".[test]")
    quick = ["--quick"] if "quick" in session.posargs else []
    session.run("python", "benchmarks/bench_collect.py", *quick)
    session.run("python", "benchmarks/bench_estimation.py", *quick)
    session.run("python", "benchmarks/bench_estimate_process.py", *quick)
    session.run("python", "benchmarks/bench_image.py", *quick)
    session.run("python", "benchmarks/bench_servo.py", *quick)


@nox.session(python=PY)
def reproduce(session: nox.Session) -> None:
    """Figures 5 and 6 of the paper: the outlier sweep, figures and docs/reproduction.md."""
    session.install("-e", ".")
    session.run("bash", "datasets/paper-fig5-6/pipeline.sh", external=True)


@nox.session(python=PY)
def servo_stats(session: nox.Session) -> None:
    """Success rates of the servo loop over many random start/goal pairs."""
    session.install("-e", ".")
    session.run("bash", "datasets/servo/stats.sh", external=True)
