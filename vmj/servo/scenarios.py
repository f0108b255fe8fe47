"""Named servo scenarios: data files (TOML) giving a run's region, memory recipe and options.

A scenario file ``NAME.toml`` has up to four tables, every key optional::

    description = "one line shown by --list-scenarios"
    task = "reach-far"  # a family of vmj.servo.tasks (servo-stats; default: "default")

    [servo]            # ServoOptions fields by their library names
    estimator = "irls-gm"
    gain = 0.05
    outliers = "occlusion:0.3@60"          # the KIND:F@T grammar (or a list of them)

    [scene]            # the arm and the camera (default: wam4, hand)
    robot = "panda"    # a preset's name (vmj.sim.robots) or the path of a .urdf file
    camera = "world"

    [region]           # where start and goal are drawn (the scene's babbling box)
    nominal = [0.0, 0.6, 0.0, 1.3]
    half_width = [0.06, 0.045, 0.06, 0.045]

    [memory]           # the starting memory, babbled when no memory file is given
    n = 300            # pairs (0: an empty memory, the loop probes)
    seed = 1
    mode = "uniform"
    half_width = [0.12, 0.09, 0.12, 0.09]  # its babbling box (default: the region's)
    scale = 20         # or: the region's half-widths times this (a task of any arm)
    task_draws = 100   # or: along 100 trials of the scenario's task (drawn from the
                       # memory's seed), each pose moved within the babbling box

    [poses]            # a fixed start and goal (default: drawn from the seed)
    start = [...]
    goal = [...]

Options given on the command line override the file.  Scenarios are found by name
in :func:`scenario_dirs`: ``datasets/servo/scenarios/`` of the source tree the package
runs from, then ``<prefix>/share/vmj/scenarios/`` of an installed package; a path to
a ``.toml`` file is read as it is.
"""

from __future__ import annotations

import sys
import tomllib
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from vmj._types import Array
from vmj.errors import ParameterError, VmjError
from vmj.servo.options import ServoOptions, parse_outliers
from vmj.servo.tasks import TASKS, poses_along
from vmj.sim.babble import CollectOptions, check_in_memory, collect
from vmj.sim.robots import DEFAULT_ROBOT, resolve_robot
from vmj.sim.scene import Scene, build_scene

__all__ = [
    "MEMORY_TASK_STREAM",
    "SCENARIO_SUFFIX",
    "Scenario",
    "compose_scenario",
    "find_scenario",
    "list_scenarios",
    "load_scenario",
    "scenario_dirs",
]

SCENARIO_SUFFIX = ".toml"
_TABLES = {"description", "task", "scene", "servo", "region", "memory", "poses"}
_SCENE_KEYS = {"robot", "camera"}
_SERVO_FIELDS = {f.name for f in fields(ServoOptions)}
_REGION_KEYS = {"nominal", "half_width"}
_MEMORY_KEYS = {"n", "seed", "mode", "nominal", "half_width", "scale", "task_draws"}
#: the entropy word of the trials a memory is babbled along (``[memory] task_draws``)
MEMORY_TASK_STREAM = 19
_POSE_KEYS = {"start", "goal"}


def scenario_dirs() -> list[Path]:
    """Where named scenarios are looked up, in order (existing directories only)."""
    here = Path(__file__).resolve()
    candidates = [
        here.parents[2] / "datasets" / "servo" / "scenarios",
        Path(sys.prefix) / "share" / "vmj" / "scenarios",
    ]
    return [d for d in candidates if d.is_dir()]


@dataclass(frozen=True)
class Scenario:
    """One scenario file, its values checked for shape (their rules apply when used)."""

    name: str
    path: Path
    description: str = ""
    servo: dict[str, Any] = field(default_factory=dict)
    region: dict[str, Array] = field(default_factory=dict)
    memory: dict[str, Any] = field(default_factory=dict)
    poses: dict[str, Array] = field(default_factory=dict)
    arm: dict[str, Any] = field(default_factory=dict)
    task: str = "default"

    def with_scene(self, **arm: Any) -> Scenario:
        """The scenario with its ``[scene]`` values (``robot``, ``camera``) overridden."""
        return replace(self, arm={**self.arm, **arm})

    def _build(self, nominal: Any, half_width: Any) -> Scene:
        robot = self.arm.get("robot", DEFAULT_ROBOT)
        if isinstance(robot, str):
            robot = resolve_robot(robot)
        lens = {k: self.arm[k] for k in ("k1", "k2") if k in self.arm}  # --distortion
        return build_scene(
            nominal, half_width, robot=robot, camera=self.arm.get("camera", "hand"), **lens
        )

    def servo_options(self, overrides: dict[str, Any] | None = None) -> ServoOptions:
        """The run's options: the defaults, then the file, then ``overrides``."""
        values = {**self.servo, **(overrides or {})}
        return replace(ServoOptions(), **values)

    def scene(self, nominal: Array | None = None, half_width: Array | None = None) -> Scene:
        """The scene whose babbling box start and goal are drawn from (given ones win)."""
        return self._build(
            self.region.get("nominal") if nominal is None else nominal,
            self.region.get("half_width") if half_width is None else half_width,
        )

    def memory_pairs(self) -> tuple[tuple[Array, Array] | None, dict[str, Any]]:
        """The babbled starting memory ``(Q, S)`` (None when ``n`` is 0 or absent) and
        what the provenance records of it."""
        n = int(self.memory.get("n", 0))
        if n == 0:
            return None, {}
        box = self._build(
            self.memory.get("nominal", self.region.get("nominal")),
            self.memory.get("half_width", self.region.get("half_width")),
        )
        if "scale" in self.memory:  # the babbling box widened (clipped to the limits)
            lo, hi = box.region
            box = self._build(box.nominal, (hi - lo) / 2 * float(self.memory["scale"]))
        opts = CollectOptions(
            n=n, seed=int(self.memory.get("seed", 0)), mode=str(self.memory.get("mode", "uniform"))
        )
        try:
            opts.validate()
            check_in_memory(n, box)
        except ParameterError as exc:
            raise VmjError(
                f"scenario {self.path}: {exc.message_for(f'memory.{exc.param}')}"
            ) from None
        record = {
            "babbled": n,
            "seed": opts.seed,
            "mode": opts.mode,
            "region": box.to_dict()["region"],
            "scenario": self.name,
        }
        draws = int(self.memory.get("task_draws", 0))
        at = None
        if draws:  # along trials of the task, each pose moved within the box
            lo, hi = box.region
            rng = np.random.default_rng([opts.seed, MEMORY_TASK_STREAM])
            at = poses_along(self.scene(), self.task, rng, n, draws, (hi - lo) / 2)
            record["task_draws"] = draws
        data = collect(box, opts, at=at)
        return (data["q"], data["s"]), record


def _keys(where: str, table: Any, allowed: set[str], path: Path) -> dict[str, Any]:
    if not isinstance(table, dict):
        raise VmjError(f"scenario {path}: [{where}] must be a table")
    unknown = sorted(set(table) - allowed)
    if unknown:
        raise VmjError(
            f"scenario {path}: unknown key {unknown[0]!r} in [{where}]; "
            f"known: {', '.join(sorted(allowed))}"
        )
    return dict(table)


def _vector(path: Path, where: str, key: str, value: Any) -> Array:
    if not isinstance(value, list) or not all(
        isinstance(x, int | float) and not isinstance(x, bool) for x in value
    ):
        raise VmjError(f"scenario {path}: {where}.{key} must be a list of numbers")
    return np.asarray(value, dtype=np.float64)


def _servo_values(path: Path, table: dict[str, Any]) -> dict[str, Any]:
    values = _keys("servo", table, _SERVO_FIELDS, path)
    for key in ("outliers", "measurement_outliers"):
        if key in values:
            raw = values[key]
            text = ",".join(raw) if isinstance(raw, list) else raw
            if not isinstance(text, str):
                raise VmjError(
                    f"scenario {path}: servo.{key} must be a string like 'occlusion:0.3@60'"
                )
            values[key] = parse_outliers(text, key)
    return values


def load_scenario(path: str | Path, name: str | None = None) -> Scenario:
    """Read and check the shape of one scenario file (a one-line :class:`VmjError`)."""
    path = Path(path)
    try:
        with path.open("rb") as fh:
            data = tomllib.load(fh)
    except OSError as exc:
        raise VmjError(f"cannot read scenario {path}: {exc.strerror or exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise VmjError(f"scenario {path} is not valid TOML: {exc}") from None
    _keys("top level", data, _TABLES, path)
    description = data.get("description", "")
    if not isinstance(description, str):
        raise VmjError(f"scenario {path}: description must be a string")
    task = data.get("task", "default")
    if task not in TASKS:
        raise VmjError(f"scenario {path}: task must be one of {', '.join(TASKS)}, got {task!r}")
    arm = _keys("scene", data.get("scene", {}), _SCENE_KEYS, path)
    for key, value in arm.items():
        if not isinstance(value, str):
            raise VmjError(f"scenario {path}: scene.{key} must be a string")
    region = _keys("region", data.get("region", {}), _REGION_KEYS, path)
    memory = _keys("memory", data.get("memory", {}), _MEMORY_KEYS, path)
    poses = _keys("poses", data.get("poses", {}), _POSE_KEYS, path)
    for key in ("nominal", "half_width"):
        if key in memory:
            memory[key] = _vector(path, "memory", key, memory[key])
    for key in ("n", "seed", "task_draws"):
        if key in memory and (not isinstance(memory[key], int) or isinstance(memory[key], bool)):
            raise VmjError(f"scenario {path}: memory.{key} must be an integer")
    if memory.get("task_draws", 0) < 0:
        raise VmjError(f"scenario {path}: memory.task_draws must be >= 0")
    if memory.get("task_draws", 0) and memory.get("mode", "uniform") != "uniform":
        raise VmjError(f"scenario {path}: memory.task_draws babbles given poses: mode 'uniform'")
    scale = memory.get("scale", 1.0)
    if isinstance(scale, bool) or not isinstance(scale, int | float) or not scale > 0:
        raise VmjError(f"scenario {path}: memory.scale must be a number > 0")
    return Scenario(
        name=name or path.stem,
        path=path,
        description=description,
        servo=_servo_values(path, data.get("servo", {})),
        region={k: _vector(path, "region", k, v) for k, v in region.items()},
        memory=memory,
        poses={k: _vector(path, "poses", k, v) for k, v in poses.items()},
        arm=arm,
        task=task,
    )


def list_scenarios() -> list[Scenario]:
    """Every named scenario (the first file of each name in :func:`scenario_dirs`)."""
    found: dict[str, Path] = {}
    for d in scenario_dirs():
        for p in sorted(d.glob("*" + SCENARIO_SUFFIX)):
            found.setdefault(p.stem, p)
    return [load_scenario(p, name) for name, p in sorted(found.items())]


def _is_path(name_or_path: str) -> bool:
    return name_or_path.endswith(SCENARIO_SUFFIX) or "/" in name_or_path


def _named_file(name: str) -> Path | None:
    """The first file of scenario ``name`` in :func:`scenario_dirs` (None: no such name)."""
    for d in scenario_dirs():
        p = d / (name + SCENARIO_SUFFIX)
        if p.is_file():
            return p
    return None


def compose_scenario(name_or_path: str, **arm: Any) -> Scenario:
    """``--scenario`` under the ``[scene]`` values given beside it (``robot``, ``camera``,
    the lens ``k1``, ``k2``).

    A named scenario given with a preset's name ``robot=R`` is the arm's own scenario
    ``NAME-R`` when one is found for the camera asked (its ``[scene] camera``, default
    ``hand``): ``large-motion`` with ``wam4`` is ``large-motion-wam4``, whose memory is
    babbled along the family's eye-in-hand trials.  A family composed with an arm and its
    alias are then one task, and the run records the name of the file it read.  Otherwise
    the scenario ``NAME`` with ``arm`` over its ``[scene]``.
    """
    robot = arm.get("robot")
    if isinstance(robot, str) and not _is_path(name_or_path):
        own = f"{name_or_path}-{robot}"
        path = _named_file(own)
        if path is not None:
            sc = load_scenario(path, own)
            camera = sc.arm.get("camera", "hand")
            if arm.get("camera", camera) == camera:
                return sc.with_scene(**arm)
    return find_scenario(name_or_path).with_scene(**arm)


def find_scenario(name_or_path: str) -> Scenario:
    """A scenario by name, or the file at a path (anything ending in ``.toml``)."""
    if _is_path(name_or_path):
        return load_scenario(name_or_path)
    path = _named_file(name_or_path)
    if path is not None:
        return load_scenario(path, name_or_path)
    names = [s.name for s in list_scenarios()]
    raise VmjError(
        f"unknown scenario {name_or_path!r}; choose {', '.join(names) or '(none found)'}, "
        "or give the path of a .toml file"
    )
