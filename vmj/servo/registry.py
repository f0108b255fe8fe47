"""The one registry of the loop's Jacobian sources: their names and kinds.

Every name ``vmj servo --estimator``, ``servo-stats``, scenarios and sweep plans accept
is an entry of :data:`SOURCES`, in this order: the memory estimators (one per name
of :data:`vmj.estimation.params.METHODS`), the online updates (secant and filters),
the exact J, then the installed plugins of the entry-point group
``vmj.jacobian_sources`` (:mod:`vmj.plugins`; their names are read here, the plugin is
imported when a run first uses it).  :func:`vmj.servo.sources.make_jacobian_source`
builds a source by its entry's ``kind``; the rule of the ``estimator`` option
(:class:`RegisteredSource`) reads the registry at each check.

Pure data: no I/O.
"""

from __future__ import annotations

from dataclasses import dataclass

from vmj import plugins
from vmj.estimation.params import METHODS
from vmj.params import OneOf

__all__ = [
    "FILTERS",
    "GROUP",
    "KINDS",
    "ONLINE_PARAMS",
    "SECANTS",
    "SOURCES",
    "RegisteredSource",
    "SourceEntry",
]

#: the entry-point group of Jacobian-source plugins
GROUP = "vmj.jacobian_sources"
#: the kinds of source: a memory estimator, an online update from the last motion,
#: the simulator's exact J, an installed plugin (an online source of its own)
KINDS = ("memory", "online", "exact", "plugin")
#: the memory-less updates of :mod:`vmj.servo.secant`
SECANTS: tuple[str, ...] = ("broyden", "rls")
#: the online filters of :mod:`vmj.servo.filters`
FILTERS: tuple[str, ...] = ("kf", "mckf", "rmckf", "broyden-forget", "broyden-dynamic")

#: the options of :class:`~vmj.servo.options.ServoOptions` the online updates and filters
#: read (Broyden's step, RLS's forgetting, the filters' noises, kernel and fixed point)
ONLINE_PARAMS: tuple[str, ...] = (
    "alpha",
    "rho",
    "process_noise",
    "measurement_noise",
    "kernel_bw",
    "fpi_tol",
    "fpi_max_iter",
    "forget",
)


@dataclass(frozen=True)
class SourceEntry:
    """One Jacobian source: its name (the ``--estimator`` value), kind and one line of help."""

    name: str
    kind: str
    help: str


_HELP = {
    "broyden": "Broyden's rank-one secant update",
    "rls": "recursive least squares with forgetting factor rho",
    "kf": "Kalman filter on vec(J) (Qian and Su 2002)",
    "mckf": "maximum-correntropy Kalman filter (Chen et al. 2017; Ren and Li)",
    "rmckf": "regularised maximum-correntropy Kalman filter (measurement kernels)",
    "broyden-forget": "Broyden with forgetting: exponentially weighted RLS (Hosoda and Asada)",
    "broyden-dynamic": "dynamic Broyden update for a moving target (Piepmeier)",
    "analytic": "the simulator's exact Jacobian",
}


def _build() -> dict[str, SourceEntry]:
    entries = [SourceEntry(m, "memory", "memory estimator") for m in METHODS]
    entries += [SourceEntry(n, "online", _HELP[n]) for n in (*SECANTS, *FILTERS)]
    entries.append(SourceEntry("analytic", "exact", _HELP["analytic"]))
    builtin = tuple(e.name for e in entries)
    for name in plugins.names(GROUP):
        plugins.check_name(GROUP, name, builtin)
        entries.append(SourceEntry(name, "plugin", f"plugin ({GROUP})"))
    return {e.name: e for e in entries}


#: every Jacobian source by name, in the order above
SOURCES: dict[str, SourceEntry] = _build()


class RegisteredSource(OneOf):
    """``OneOf`` the names of :data:`SOURCES`, read at each check."""

    def __init__(self) -> None:
        pass

    @property
    def values(self) -> tuple[str, ...]:
        return tuple(SOURCES)
