"""The grid of a plan: its cells, each checked by the library's rules, keyed and placed.

A cell of an estimate plan is one point of the memory, queries, corruption and
estimate axes (the estimate's ``estimator`` and ``k`` run inside it, as one ``vmj
estimate`` call takes a list of each); a cell of a servo plan is one run.  Every
setting is built and checked (:mod:`vmj.study.build`) when the grid is made, so a bad
value fails before any work.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from vmj.study.build import (
    CollectSpec,
    EstimateSpec,
    ServoSpec,
    collect_spec,
    corrupt_args,
    estimate_spec,
    servo_spec,
    where,
)
from vmj.study.dataset import digest, partition_path
from vmj.study.plan import BATCHED, Plan, check_grid_size, section_grid

__all__ = ["Cell", "Recipe", "grid"]


@dataclass(frozen=True)
class Recipe:
    """A table to collect (``memory`` or ``queries``): its settings, spec and key."""

    what: str
    settings: dict[str, Any]
    spec: CollectSpec = field(repr=False)
    key: str = ""


@dataclass(frozen=True)
class Cell:
    """One cell of the grid: where its file goes and everything it computes from."""

    path: str
    parts: dict[str, Any]
    key: str
    settings: dict[str, dict[str, Any]]
    memory: Recipe | None
    queries: Recipe | None = None
    corrupt: dict[str, Any] | None = None
    estimate: EstimateSpec | None = None
    servo: ServoSpec | None = None


def _parts(plan: Plan, section: str, setting: Mapping[str, Any]) -> dict[str, Any]:
    batched = BATCHED.get(section, ())
    return {f"{section}_{k}": setting[k] for k in plan.axes(section) if k not in batched}


def _recipes(plan: Plan, what: str) -> list[Recipe]:
    out = []
    for setting in section_grid(plan, what):
        with where(plan.source, what):
            spec = collect_spec(setting)
        out.append(Recipe(what, setting, spec, digest(what, setting)))
    return out


def _cell(plan: Plan, parts: dict[str, Any], settings: dict[str, dict[str, Any]],
          **pieces: Any) -> Cell:  # fmt: skip
    return Cell(partition_path(parts), parts, digest(settings), settings, **pieces)


def _estimate_grid(plan: Plan) -> list[Cell]:
    memories, queries = _recipes(plan, "memory"), _recipes(plan, "queries")
    corrupts: list[tuple[dict[str, Any] | None, dict[str, Any]]] = [(None, {})]
    if "corrupt" in plan.sections:
        corrupts = []
        for setting in section_grid(plan, "corrupt"):
            with where(plan.source, "corrupt"):
                corrupts.append((corrupt_args(setting), setting))
    estimates = section_grid(plan, "estimate")
    cells = []
    for mem in memories:
        n_joints, n_rows = mem.spec.scene.n_joints, mem.spec.options.n
        specs = []
        for setting in estimates:
            with where(plan.source, "estimate"):
                specs.append(estimate_spec(setting, n_joints, n_rows))
        for qry in queries:
            for args, c_setting in corrupts:
                for setting, spec in zip(estimates, specs, strict=True):
                    settings = {"memory": mem.settings, "queries": qry.settings,
                                "corrupt": c_setting, "estimate": setting}  # fmt: skip
                    parts = (_parts(plan, "memory", mem.settings)
                             | _parts(plan, "queries", qry.settings)
                             | _parts(plan, "corrupt", c_setting)
                             | _parts(plan, "estimate", setting))  # fmt: skip
                    cells.append(_cell(plan, parts, settings, memory=mem, queries=qry,
                                       corrupt=args, estimate=spec))  # fmt: skip
    return cells


def _servo_grid(plan: Plan) -> list[Cell]:
    memories: list[Recipe | None] = [*_recipes(plan, "memory")] or [None]
    cells = []
    for setting in section_grid(plan, "servo"):
        with where(plan.source, "servo"):
            spec = servo_spec(setting, set(plan.sections["servo"]))
        for mem in memories:
            settings = {"memory": mem.settings if mem else {}, "servo": setting}
            parts = (_parts(plan, "memory", mem.settings) if mem else {}) | _parts(
                plan, "servo", setting
            )
            cells.append(_cell(plan, parts, settings, memory=mem, servo=spec))
    return cells


def grid(plan: Plan) -> list[Cell]:
    """Every cell of ``plan``, each setting checked (one-line errors naming the key); a
    plan of too many cells is refused before any is made (:func:`check_grid_size`)."""
    check_grid_size(plan)
    return _servo_grid(plan) if plan.kind == "servo" else _estimate_grid(plan)
