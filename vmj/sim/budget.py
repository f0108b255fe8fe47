"""What a babbled memory costs: refuse, before anything is allocated, a memory this
machine cannot hold."""

from __future__ import annotations

import contextlib

from vmj.errors import ParameterError
from vmj.sim.scene import Scene

__all__ = ["check_in_memory"]


def _available_memory() -> int | None:
    """The bytes this machine can still give (Linux ``MemAvailable``), None if unknown."""
    with contextlib.suppress(OSError, ValueError, IndexError), open("/proc/meminfo") as fh:
        for line in fh:
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    return None


def check_in_memory(n: int, scene: Scene, *, with_reference: bool = False) -> None:
    """Refuse ``n`` pairs that :func:`collect`'s arrays (``q, s, visible``, the sample
    index, ``J`` with a reference; held twice while the pieces are joined) cannot fit
    in the memory still available, before anything is allocated (a
    :class:`~vmj.errors.ParameterError` naming ``n``)."""
    N, M = scene.n_joints, scene.n_features
    row = 8 * (N + M + 1) + M // 2 + (8 * M * N if with_reference else 0)
    free = _available_memory()
    if free is not None and 2 * n * row > free:
        raise ParameterError(
            "n",
            n,
            f"at most about {free // (2 * row)} here: {n} pairs held in memory take "
            f"{2 * n * row / 1e9:.1f} GB ({2 * row} bytes a pair) and {free / 1e9:.1f} GB "
            "is available",
        )
