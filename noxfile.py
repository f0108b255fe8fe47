"""Sessions: tests, lint, typecheck (the default); demo, bench, reproduce, beyond, reproduce_servo,
servo_stats, robots, core, your_robot, reliability.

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
MYPY = "mypy==2.5.0"
PANDAS_STUBS = "pandas-stubs==3.1.2.261202"
LINTED = ("vmj", "tests", "benchmarks", "datasets", "noxfile.py")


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
    session.install("-e", ".[sim,plot]")
    session.run("bash", "datasets/demo.sh", external=True)


@nox.session(python=PY)
def bench(session: nox.Session) -> None:
    """Benchmarks: collection, estimation (vs loop, statsmodels, plain numpy LLS), servo latency."""
    session.install("-e", ".[test]")
    quick = ["--quick"] if "quick" in session.posargs else []
    session.run("python", "benchmarks/bench_collect.py", *quick)
    session.run("python", "benchmarks/bench_estimation.py", *quick)
    session.run("python", "benchmarks/bench_core.py", *quick)
    session.run("python", "benchmarks/bench_estimate_process.py", *quick)
    session.run("python", "benchmarks/bench_image.py", *quick)
    session.run("python", "benchmarks/bench_servo.py", *quick)
    session.run("python", "benchmarks/bench_weighting.py", *quick)
    session.run("python", "benchmarks/bench_sweep.py", *quick)
    session.run("python", "benchmarks/bench_models.py")
    session.run("python", "benchmarks/bench_robots.py")
    session.run("python", "benchmarks/bench_controller.py")


@nox.session(python=PY)
def reproduce(session: nox.Session) -> None:
    """Figures 5 and 6 of the paper and the study beyond it: plans, figures, docs/reproduction.md.

    The beyond-paper study (``datasets/beyond-paper/study.sh``) writes a fragment that the
    pipeline includes in docs/reproduction.md, so it runs first.
    """
    session.install("-e", ".[all]")
    session.run("bash", "datasets/beyond-paper/study.sh", external=True)
    session.run("bash", "datasets/paper-fig5-6/pipeline.sh", external=True)


@nox.session(python=PY)
def beyond(session: nox.Session) -> None:
    """The study beyond the paper alone (weightings, ransac start, K auto; the local models):
    docs/beyond-paper.md and docs/beyond-paper-models.md."""
    session.install("-e", ".[all]")
    session.run("bash", "datasets/beyond-paper/study.sh", external=True)
    session.run("bash", "datasets/beyond-paper/models.sh", external=True)


@nox.session(python=PY)
def reproduce_servo(session: nox.Session) -> None:
    """The servo scenarios (paper-fig7, paper-fig8, ...): figures and tables of docs/servo.md."""
    session.install("-e", ".[all]")
    session.run("bash", "datasets/servo/reproduce.sh", external=True)


@nox.session(python=PY)
def core(session: nox.Session) -> None:
    """A core-only install (no extras) in a fresh virtualenv imports and estimates a CSV log."""
    session.run("bash", "datasets/your-robot/core-install-check.sh", external=True)


@nox.session(python=PY)
def your_robot(session: nox.Session) -> None:
    """docs/your-robot.md: import a logged arm (CSV, NPZ, a ROS bag), estimate, corrupt, report
    (the core and the 'ros' extra)."""
    session.install("-e", ".[ros]")
    session.run("bash", "datasets/your-robot/walkthrough.sh", external=True)


@nox.session(python=PY)
def reliability(session: nox.Session) -> None:
    """The bad-input matrix, run and counted into docs/reliability.md."""
    session.install("-e", ".[test]")
    session.run("python", "datasets/reliability/matrix_table.py", "docs/reliability.md")


@nox.session(python=PY)
def servo_stats(session: nox.Session) -> None:
    """Success rates of the servo loop over many random start/goal pairs (the real-scale
    part reads the full grid: ``FULL=1 bash datasets/robots/scale.sh`` first)."""
    session.install("-e", ".[all]")
    session.run("bash", "datasets/servo/stats.sh", external=True)


@nox.session(python=PY)
def robots(session: nox.Session) -> None:
    """docs/robots.md: every robot preset and camera, servo tables per task family (the
    real-scale part reads the full grid: ``FULL=1 bash datasets/robots/scale.sh`` first)."""
    session.install("-e", ".[all]")
    session.run("bash", "datasets/robots/robots.sh", external=True)
