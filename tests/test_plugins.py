"""Plugins: entry points of other packages add to vmj's registries.

The fast tests give :mod:`vmj.plugins` entry points of their own; the slow one builds a
plugin package in a temporary directory, installs it with pip into a temporary virtual
environment that sees this one's packages, and runs it through the command line.
"""

from __future__ import annotations

import json
import subprocess
import sys
import sysconfig
from importlib import metadata
from pathlib import Path

import numpy as np
import pytest

from vmj import plugins
from vmj.estimation.norms import NORMS, Norm
from vmj.plugins import PluginError


@pytest.fixture
def fake_group(monkeypatch: pytest.MonkeyPatch):  # type: ignore[no-untyped-def]
    """Entry points of the group ``vmj.norms`` given by the test (the caches cleared)."""
    given: list[metadata.EntryPoint] = []

    def entry_points(group: str) -> list[metadata.EntryPoint]:
        return [e for e in given if e.group == group]

    monkeypatch.setattr(metadata, "entry_points", entry_points)
    plugins._entry_points.cache_clear()
    plugins.load.cache_clear()
    yield given
    plugins._entry_points.cache_clear()
    plugins.load.cache_clear()


class Welsch(Norm):
    name = "welsch"
    label = "WELSCH"

    def weights(self, z):  # type: ignore[no-untyped-def]
        return np.exp(-((np.asarray(z, dtype=float) / 2.9846) ** 2))


def _ep(name: str, value: str) -> metadata.EntryPoint:
    return metadata.EntryPoint(name, value, "vmj.norms")


def test_a_plugin_norm_joins_the_registry(fake_group) -> None:  # type: ignore[no-untyped-def]
    fake_group.append(_ep("welsch", f"{__name__}:Welsch"))
    registry: dict[str, Norm] = dict(NORMS)
    assert plugins.names("vmj.norms") == ("welsch",)
    plugins.extend("vmj.norms", registry, Norm)
    assert isinstance(registry["welsch"], Welsch) and list(registry)[-1] == "welsch"


@pytest.mark.parametrize(
    ("name", "value", "message"),
    [
        (
            "gone",
            "no_such_module_xyz:Thing",
            r"^plugin 'gone' \(vmj.norms = 'no_such_module_xyz:Thing'\) failed to load: "
            r"ModuleNotFoundError: No module named 'no_such_module_xyz'$",
        ),
        ("bw", f"{__name__}:Welsch", r"^plugin 'bw' .*: vmj already has 'bw'$"),
        ("Bad", f"{__name__}:Welsch", r"^plugin 'Bad' .*: its name must be lower-case"),
        ("other", f"{__name__}:Welsch", r"^plugin 'other' .*: its object is named 'welsch'"),
        ("numpy", "numpy:pi", r"^plugin 'numpy' .* is 3.14159.*, not a vmj.estimation.norms.Norm$"),
    ],
)
def test_a_broken_plugin_is_one_error_naming_it(fake_group, name, value, message) -> None:  # type: ignore[no-untyped-def]
    fake_group.append(_ep(name, value))
    with pytest.raises(PluginError, match=message):
        plugins.extend("vmj.norms", dict(NORMS), Norm)


PLUGIN = {
    # a Jacobian source: one file
    "vmj_demo_source.py": """
import numpy as np

from vmj.servo.sources import OnlineSource


class DampedBroyden(OnlineSource):
    name = "damped-broyden"

    def update(self, dq, ds):
        nq = float(dq @ dq)
        if nq > 1e-18:
            self.J = self.J + 0.5 * np.outer(ds - self.J @ dq, dq) / nq
""",
    # a norm and an outlier kind: each module imports only its base class's
    "vmj_demo_norm.py": """
import numpy as np

from vmj.estimation.norms import Norm


class Welsch(Norm):
    name = "welsch"
    label = "WELSCH"

    def weights(self, z):
        return np.exp(-((np.asarray(z, dtype=float) / 2.9846) ** 2))
""",
    "vmj_demo_kind.py": """
from vmj.data.outliers import OutlierKind


class Glare(OutlierKind):
    name = "glare"
    code = 60
    label = "glare"
    help = "a marker washed out"

    def corrupt(self, rows, rng, shift_px):
        rows.uv[rows.mask] += shift_px
""",
}

PYPROJECT = """
[build-system]
requires = ["setuptools>=61"]
build-backend = "setuptools.build_meta"

[project]
name = "vmj-plugin-demo"
version = "0.1"

[project.entry-points."vmj.jacobian_sources"]
damped-broyden = "vmj_demo_source:DampedBroyden"
broken = "vmj_plugin_missing:Nothing"

[project.entry-points."vmj.norms"]
welsch = "vmj_demo_norm:Welsch"

[project.entry-points."vmj.outlier_kinds"]
glare = "vmj_demo_kind:Glare"

[tool.setuptools]
py-modules = ["vmj_demo_source", "vmj_demo_norm", "vmj_demo_kind"]
"""

# the plugin's source in a user's loop (ServoController by its name)
CONTROLLER = """
import numpy as np
from vmj import ServoController
from vmj.servo.poses import draw_start_goal
from vmj.sim.features import geometric_features
from vmj.sim.scene import default_scene

scene = default_scene()
q, q_goal = draw_start_goal(scene, np.random.default_rng(0))
def seen(q):
    s, vis = geometric_features(scene, q[None])
    return np.where(np.repeat(vis[0], 2), s[0], np.nan)
ctl = ServoController(seen(q_goal), "damped-broyden")
for _ in range(300):
    dq = ctl.step(q, seen(q))
    if ctl.status == "converged":
        break
    q = q + dq
print(ctl.status, ctl.history()["estimator"][-1])
"""


@pytest.mark.slow
def test_an_installed_plugin_runs_through_the_cli(tmp_path: Path) -> None:
    pkg = tmp_path / "plugin"
    pkg.mkdir()
    (pkg / "pyproject.toml").write_text(PYPROJECT)
    for name, text in PLUGIN.items():
        (pkg / name).write_text(text)
    env_dir = tmp_path / "venv"
    subprocess.run(
        [sys.executable, "-m", "venv", "--system-site-packages", "--without-pip", str(env_dir)],
        check=True,
    )
    python = env_dir / "bin" / "python"
    inner = subprocess.run(
        [str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        check=True, capture_output=True, text=True,
    ).stdout.strip()  # fmt: skip
    # the new environment sees this one's packages (vmj, numpy, pip, setuptools)
    outer = sysconfig.get_paths()["purelib"]
    (Path(inner) / "_outer.pth").write_text(f"import site; site.addsitedir({outer!r})\n")
    pip = [str(python), "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation"]
    subprocess.run([*pip, "--no-index", str(pkg)], check=True, capture_output=True)

    def vmj(*args: str) -> subprocess.CompletedProcess[str]:
        cmd = [str(python), "-m", "vmj", *args]
        return subprocess.run(cmd, capture_output=True, text=True, cwd=tmp_path)

    h1, h2 = vmj("servo", "--help"), vmj("corrupt", "--help")
    assert h1.returncode == h2.returncode == 0, h1.stderr + h2.stderr
    helps = " ".join((h1.stdout + h2.stdout).split()).replace("- ", "-")  # unwrapped
    for word in ("damped-broyden", "irls-welsch", "glare"):
        assert word in helps
    out = tmp_path / "run.parquet"
    run = vmj(
        "servo", "--estimator", "damped-broyden", "--seed", "3", "--json", "-q", "-o", str(out)
    )
    assert run.returncode == 0, run.stderr
    result = json.loads(run.stdout)
    assert result["estimator"] == "damped-broyden" and result["status"] == "converged"
    glare = vmj(
        "servo", "--estimator", "irls-welsch", "--k", "40", "--seed", "3",
        "--measurement-outliers", "glare:0.2@0", "--json", "-q", "-o", str(out),
    )  # fmt: skip
    assert glare.returncode == 0, glare.stderr
    stats = vmj(
        "servo-stats", "--estimator", "damped-broyden,broyden", "--trials", "2",
        "--conditions", "none", "-o", str(tmp_path / "stats.parquet"), "-q",
    )  # fmt: skip
    assert stats.returncode == 0, stats.stderr
    in_loop = subprocess.run([str(python), "-c", CONTROLLER], capture_output=True, text=True)
    assert in_loop.returncode == 0 and in_loop.stdout.split() == ["converged", "damped-broyden"]
    broken = vmj("servo", "--estimator", "broken", "-q", "-o", str(tmp_path / "b.parquet"))
    assert broken.returncode == 2
    assert broken.stderr.strip().splitlines() == [
        "vmj: error: plugin 'broken' (vmj.jacobian_sources = 'vmj_plugin_missing:Nothing' of "
        "vmj-plugin-demo) failed to load: ModuleNotFoundError: No module named "
        "'vmj_plugin_missing'"
    ]
    assert not (tmp_path / "b.parquet").exists()
