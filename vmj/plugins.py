"""Plugins: extensions other packages install, found through entry points.

A package adds to vmj's registries by declaring entry points (``importlib.metadata``)
in one of the groups of :data:`GROUPS`; its ``pyproject.toml`` needs one line per
extension, e.g.::

    [project.entry-points."vmj.jacobian_sources"]
    my-filter = "my_package.module:MyFilter"

The names are read once (:func:`names`, without importing the plugin).  A Jacobian
source is imported when a run first uses it (:func:`load`); a norm, a model or an
outlier kind is imported while its registry's module is (:func:`extend`: the names
derived from the registry, such as the methods ``irls-<norm>``, include it), so its
module imports only the module of its base class (``vmj.estimation.norms``,
``vmj.estimation.models``, ``vmj.data.outliers``), nothing that imports the registry's
users.  A plugin that fails to import, or whose name is one of vmj's, is one
:class:`~vmj.errors.VmjError` naming it.

Foundation: imports nothing of vmj but :mod:`vmj.errors`.
"""

from __future__ import annotations

import functools
import re
from collections.abc import Callable, MutableMapping
from importlib import metadata
from typing import Any

from vmj.errors import VmjError

__all__ = ["GROUPS", "PluginError", "check_name", "extend", "load", "names"]

#: the entry-point groups vmj reads, and what each adds
GROUPS: dict[str, str] = {
    "vmj.jacobian_sources": "a Jacobian source of the servo (a vmj.servo.sources.OnlineSource)",
    "vmj.norms": "an M-estimator (a vmj.estimation.norms.Norm)",
    "vmj.models": "a local model (a vmj.estimation.models.Model)",
    "vmj.outlier_kinds": "an outlier kind (a vmj.data.outliers.OutlierKind subclass)",
}

_NAME = re.compile(r"[a-z][a-z0-9_-]*")


class PluginError(VmjError):
    """A plugin that cannot be used: its entry point names it."""


@functools.cache
def _entry_points(group: str) -> tuple[metadata.EntryPoint, ...]:
    if group not in GROUPS:
        raise VmjError(f"unknown plugin group {group!r}; choose {', '.join(GROUPS)}")
    seen: dict[str, metadata.EntryPoint] = {}
    for ep in metadata.entry_points(group=group):
        seen.setdefault(ep.name, ep)  # a distribution found twice on the path: its first
    return tuple(sorted(seen.values(), key=lambda ep: ep.name))


def names(group: str) -> tuple[str, ...]:
    """The names the installed plugins declare in ``group``, sorted (nothing imported)."""
    return tuple(ep.name for ep in _entry_points(group))


def _describe(ep: metadata.EntryPoint) -> str:
    dist = getattr(ep, "dist", None)
    where = f" of {dist.name}" if dist is not None else ""
    return f"plugin {ep.name!r} ({ep.group} = {ep.value!r}{where})"


def check_name(group: str, name: str, taken: tuple[str, ...]) -> None:
    """A plugin's name must be a lower-case word and not one vmj has already."""
    ep = next(e for e in _entry_points(group) if e.name == name)
    if not _NAME.fullmatch(name):
        raise PluginError(f"{_describe(ep)}: its name must be lower-case [a-z0-9_-]")
    if name in taken:
        raise PluginError(f"{_describe(ep)}: vmj already has {name!r}")


@functools.cache
def load(group: str, name: str) -> Any:
    """The object plugin ``name`` of ``group`` points to, imported once."""
    found = [e for e in _entry_points(group) if e.name == name]
    if not found:
        raise PluginError(f"no plugin {name!r} in {group}")
    ep = found[0]
    try:
        return ep.load()
    except Exception as e:  # any failure of foreign code is the plugin's, said in one line
        first = str(e).splitlines()[0] if str(e) else ""
        raise PluginError(f"{_describe(ep)} failed to load: {type(e).__name__}: {first}") from None


def _add(
    group: str,
    name: str,
    registry: MutableMapping[str, Any],
    kind: type,
    add: Callable[[Any], object] | None,
) -> None:
    check_name(group, name, tuple(registry))
    obj = load(group, name)
    ep = next(e for e in _entry_points(group) if e.name == name)
    try:
        item = obj() if isinstance(obj, type) and issubclass(obj, kind) else obj
    except Exception as e:
        raise PluginError(f"{_describe(ep)}: {type(obj).__name__}() failed: {e}") from None
    if not isinstance(item, kind):
        raise PluginError(f"{_describe(ep)} is {obj!r}, not a {kind.__module__}.{kind.__name__}")
    if getattr(item, "name", None) != name:
        raise PluginError(
            f"{_describe(ep)}: its object is named {getattr(item, 'name', None)!r}; "
            f"set name = {name!r}"
        )
    if add is None:
        registry[name] = item
    else:
        add(item)


def extend(
    group: str,
    registry: MutableMapping[str, Any],
    kind: type,
    add: Callable[[Any], object] | None = None,
) -> None:
    """Add every plugin of ``group`` to ``registry``: each points to an instance of
    ``kind`` or to a subclass (instantiated with no arguments) whose ``name`` is the
    plugin's; ``add`` (given the instance) registers it instead of ``registry[name] =``.

    """
    for ep in _entry_points(group):
        _add(group, ep.name, registry, kind, add)
