"""Packaging: the metadata in pyproject.toml, and a core install without the optional extras.

The light-install checks run vmj in a subprocess whose imports of the optional modules
(pybullet, OpenCV, matplotlib, numba, dask) fail, as they do where the extras are not
installed: the data and estimation layers and the CLI must import, import a log,
corrupt and estimate; a command that needs an extra says which one, in one line.
"""

from __future__ import annotations

import importlib
import os
import pkgutil
import subprocess
import sys
import textwrap
import tomllib
from pathlib import Path
from typing import Any

import pytest

import vmj
from vmj._extras import EXTRAS, missing_extra

ROOT = Path(__file__).resolve().parents[1]
OPTIONAL = sorted(EXTRAS)

#: modules that import an optional module at their top, by design (imported only when used)
NEEDS_EXTRA = {
    "vmj.estimation._kernel",
    "vmj.estimation._kernel_solve",
    "vmj.estimation._kernel_block",
    "vmj.estimation._kernel_search",
    "vmj.estimation._kernel_one",
}


@pytest.fixture(scope="module")
def pyproject() -> dict[str, Any]:
    with open(ROOT / "pyproject.toml", "rb") as f:
        return tomllib.load(f)


def requirement_names(reqs: list[str]) -> set[str]:
    names = set()
    for req in reqs:
        name = req.split(";")[0]
        for stop in "<>=!~[ ":
            name = name.split(stop)[0]
        names.add(name.strip().lower())
    return names


def test_licence_is_spdx_mit_with_its_file(pyproject: dict[str, Any]) -> None:
    project = pyproject["project"]
    assert project["license"] == "MIT"
    assert project["license-files"] == ["LICENSE"]
    text = (ROOT / "LICENSE").read_text()
    assert text.startswith("MIT License\n\nCopyright (c) 2026 the vmj developers\n")
    assert not any(c.startswith("License ::") for c in project["classifiers"])  # PEP 639
    build = pyproject["build-system"]["requires"]
    assert build == ["setuptools>=77"]  # the first with SPDX expressions and license-files


def test_version_lives_in_one_place(pyproject: dict[str, Any]) -> None:
    assert "version" not in pyproject["project"]
    assert pyproject["project"]["dynamic"] == ["version"]
    assert pyproject["tool"]["setuptools"]["dynamic"]["version"] == {"attr": "vmj.__version__"}
    citation = (ROOT / "CITATION.cff").read_text().splitlines()
    assert not [line for line in citation if line.startswith("version:")]


def test_extras_split_the_optional_packages(pyproject: dict[str, Any]) -> None:
    core = requirement_names(pyproject["project"]["dependencies"])
    assert core == {"numpy", "scipy", "pyarrow", "typer", "rich"}
    extras = pyproject["project"]["optional-dependencies"]
    assert set(extras) == {"sim", "plot", "fast", "distributed", "ros", "all", "test", "dev"}
    assert requirement_names(extras["sim"]) == {"pybullet", "opencv-python-headless"}
    assert requirement_names(extras["plot"]) == {"matplotlib"}
    assert requirement_names(extras["fast"]) == {"numba"}
    assert requirement_names(extras["distributed"]) == {"dask"}
    assert extras["distributed"][0].startswith("dask[distributed]")
    assert requirement_names(extras["ros"]) == {"rosbags"}
    assert extras["all"] == ["vmj[sim,plot,fast,distributed,ros]"]
    # CI installs '.[test]' only: it must bring every extra and the test tools
    assert extras["test"][0] == "vmj[all]"
    assert {"pytest", "statsmodels", "scikit-learn", "hypothesis"} <= requirement_names(
        extras["test"]
    )
    assert set(EXTRAS.values()) <= set(extras)


def test_typed_package_data(pyproject: dict[str, Any]) -> None:
    assert pyproject["tool"]["setuptools"]["package-data"] == {"vmj": ["py.typed"]}
    assert (ROOT / "vmj" / "py.typed").is_file()
    assert "Typing :: Typed" in pyproject["project"]["classifiers"]


def test_citation_prefers_the_paper() -> None:
    text = (ROOT / "CITATION.cff").read_text()
    assert text.startswith("cff-version: 1.2.0\n")
    head, _, paper = text.partition("preferred-citation:\n")
    assert "type: software" in head and "license: MIT" in head
    assert 'title: "Robust Jacobian Estimation for Uncalibrated Visual Servoing"' in paper
    for name in ("Shademan", "Farahmand", "Jägersand"):
        assert f"family-names: {name}" in paper
    assert "year: 2010" in paper


def test_missing_extra_names_the_extra() -> None:
    exc = ModuleNotFoundError("No module named 'pybullet'", name="pybullet")
    assert missing_extra(exc) == (
        "pybullet is not installed: this needs the 'sim' extra, pip install 'vmj[sim]'"
    )
    sub = ModuleNotFoundError("No module named 'matplotlib.pyplot'", name="matplotlib.pyplot")
    assert missing_extra(sub) == (
        "matplotlib is not installed: this needs the 'plot' extra, pip install 'vmj[plot]'"
    )
    cv2 = missing_extra(ModuleNotFoundError(name="cv2"))
    assert cv2 is not None and cv2.startswith("OpenCV (opencv-python-headless) is not installed")
    assert missing_extra(ModuleNotFoundError(name="yaml")) is None
    assert missing_extra(ModuleNotFoundError()) is None


# ---------------------------------------------------------------- without the extras

BLOCKER = textwrap.dedent(
    """
    import sys
    BLOCKED = set(sys.argv[1].split(","))

    class Blocker:
        def find_spec(self, name, path=None, target=None):
            if name.partition(".")[0] in BLOCKED:
                raise ModuleNotFoundError(f"No module named {name!r}", name=name)
            return None

    sys.meta_path.insert(0, Blocker())
    del sys.argv[1]
    """
)


def run_blocked(code: str, *args: str, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    """Run ``code`` in a fresh interpreter where the optional modules cannot be imported."""
    script = BLOCKER + textwrap.dedent(code)
    env = {k: v for k, v in os.environ.items() if not k.startswith("NUMBA")}
    return subprocess.run(
        [sys.executable, "-c", script, ",".join(OPTIONAL), *args],
        capture_output=True,
        text=True,
        cwd=cwd or ROOT,
        env=env,
        timeout=300,
        check=False,
    )


def core_modules() -> list[str]:
    """Every module of the layers a core install serves: foundation, data, estimation."""
    names = ["vmj", "vmj.errors", "vmj.params", "vmj._types", "vmj._extras"]
    for package in ("vmj.data", "vmj.estimation"):
        path = importlib.import_module(package).__path__
        names += [f"{package}.{m.name}" for m in pkgutil.iter_modules(path)]
    return sorted(set(names) - NEEDS_EXTRA)


def test_the_blocker_blocks() -> None:
    r = run_blocked("import numba\n")
    assert r.returncode == 1 and "No module named 'numba'" in r.stderr


def test_data_and_estimation_import_without_the_extras() -> None:
    modules = core_modules()
    assert "vmj.data.importer" in modules and "vmj.estimation.estimator" in modules
    r = run_blocked(
        """
        import importlib, sys
        for name in sys.argv[1:]:
            importlib.import_module(name)
        leaked = sorted(m for m in sys.modules if m.partition(".")[0] in BLOCKED)
        assert not leaked, leaked
        print("ok", len(sys.argv) - 1)
        """,
        *modules,
    )
    assert r.returncode == 0, r.stderr
    assert r.stdout == f"ok {len(modules)}\n"


@pytest.mark.slow
def test_the_cli_imports_estimates_and_names_the_missing_extra(tmp_path: Path) -> None:
    """A log imported, corrupted and estimated on numpy; image collection refused in one line.

    The geometric source of ``vmj collect`` is numpy only; rendering needs the sim extra.
    """
    rng_rows = "\n".join(
        f"{i / 10:.1f},{(i * 7) % 11 / 10:.1f},{i * 3.0 + (i * 7) % 11 * 2.0:.1f},"
        f"{i * -1.0 + (i * 7) % 11 * 5.0:.1f},{i % 3 != 0:d},30,20,-10,50"
        for i in range(40)
    )
    (tmp_path / "log.csv").write_text("a,b,u,v,seen,J00,J01,J10,J11\n" + rng_rows + "\n")
    r = run_blocked(
        """
        import sys
        from vmj.cli import main
        calls = [
            ["import", "log.csv", "-o", "m.parquet", "--joints", "a,b", "--features", "u,v",
             "--visible", "seen", "-q"],
            ["import", "log.csv", "-o", "q.parquet", "--joints", "a,b", "--features", "u,v",
             "--reference", "J*", "-q"],
            ["corrupt", "m.parquet", "--type", "mistracking", "--fraction", "0.1", "-o",
             "c.parquet", "-q"],
            ["estimate", "c.parquet", "--queries", "q.parquet", "--estimator", "lls,irls-gm",
             "--k", "10", "-o", "r.parquet", "-q"],
        ]
        for argv in calls:
            assert main(argv) == 0, argv
        leaked = sorted(m for m in sys.modules if m.partition(".")[0] in BLOCKED)
        assert not leaked, leaked
        assert main(["collect", "--n", "10", "-o", "g.parquet", "-q"]) == 0  # geometric: core
        assert main(["report", "r.parquet", "--figure", "f.png", "-q"]) == 2
        sys.exit(main(["collect", "--n", "10", "--source", "image", "-o", "x.parquet"]))
        """,
        cwd=tmp_path,
    )
    assert r.returncode == 2, r.stderr
    plot, image = r.stderr.splitlines(keepends=True)
    assert plot == (
        "vmj: error: matplotlib is not installed: this needs the 'plot' extra, "
        "pip install 'vmj[plot]'\n"
    )
    first, _, rest = image.partition(" is not installed: ")
    assert first in ("vmj: error: pybullet", "vmj: error: OpenCV (opencv-python-headless)")
    assert rest == "this needs the 'sim' extra, pip install 'vmj[sim]'\n", r.stderr
    assert (tmp_path / "r.parquet").is_file() and (tmp_path / "g.parquet").is_file()
    assert not (tmp_path / "x.parquet").exists() and not (tmp_path / "f.png").exists()


def test_the_installed_version_is_the_package_version() -> None:
    from importlib.metadata import version

    assert version("vmj") == vmj.__version__


def _prune(dirs: list[str]) -> list[str]:
    """``os.walk``'s folders of the project itself: hidden, generated and cache folders
    are not walked into."""
    dirs[:] = [d for d in dirs if not d.startswith((".", "out", "__")) and "egg-info" not in d]
    return dirs


def test_the_readme_links_every_document_and_the_docs_stay_inside() -> None:
    import re

    root = Path(__file__).resolve().parents[1]
    readme = (root / "README.md").read_text()
    linked = set(re.findall(r"\]\((docs/[^)#]+\.md)\)", readme))
    assert linked == {p.relative_to(root).as_posix() for p in (root / "docs").glob("*.md")}
    inside = {d for _, dirs, _ in os.walk(root) for d in _prune(dirs)}
    outside = {p.name for p in root.parent.iterdir() if p.is_dir() and p != root} - inside
    for page in [root / "README.md", *(root / "docs").glob("*.md")]:
        text = page.read_text()
        for target in re.findall(r"\]\(([^)#\s]+)", text):
            if "://" not in target:  # a file of the repository, where it says
                assert (page.parent / target).resolve().is_relative_to(root), (page, target)
                assert (page.parent / target).exists(), (page.name, target)
        # no absolute path of this machine, no folder beside the repository (by its name,
        # unless the repository has a folder of that name too)
        assert str(root.parent) not in text, page.name
        for other in outside:
            assert not re.search(rf"(?<![\w.-]){re.escape(other)}/", text), (page.name, other)
