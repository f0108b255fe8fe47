"""A cell's estimate from the neighbourhoods its (memory, queries) pair shares.

``vmj estimate`` searches the neighbours of its queries and forms the differences
``dq_k = q_c - q_k``, ``ds_k = s_c - s_k`` once for all its estimators and K.  In a
sweep more is the same from cell to cell: the corruption moves features, never joints,
so the neighbours and ``dQ`` of the clean memory are those of every cell of the pair
(:func:`neighbourhoods`, once a pair).  A cell's estimate is then
:func:`vmj.estimation.batch.run`, the one estimate pipeline, given them
(:func:`estimate_columns`): the same bytes as ``vmj corrupt`` and ``vmj estimate`` by hand.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from vmj._types import Array, BoolArray, IntArray
from vmj.data import io
from vmj.estimation.batch import Neighbourhoods, joint_differences
from vmj.study import work
from vmj.study.build import EstimateSpec

__all__ = ["Shared", "estimate_columns", "neighbourhoods"]


@dataclass(frozen=True)
class Shared:
    """A pair's neighbourhoods with their ``dQ``, and the memory's joints they are of.

    A cell whose memory's joints differ from ``q`` (not one bit may) searches its own.
    """

    neighbourhoods: Neighbourhoods
    q: Array  # (P, N)


def neighbourhoods(mem: io.Table, qry: io.Table, found: tuple[IntArray, BoolArray]) -> Shared:
    """:func:`vmj.study.work.search`'s answer with the pair's ``dQ``, formed once a pair."""
    idx, valid = found
    mem_q = np.asarray(mem.q, dtype=np.float64)
    return Shared(Neighbourhoods(idx, valid, joint_differences(mem_q, qry.q, idx, valid)), mem_q)


def estimate_columns(
    spec: EstimateSpec,
    mem: io.Table,
    qry: io.Table,
    shared: Shared,
    provenances: Sequence[Any] | None = None,
) -> tuple[list[dict[str, np.ndarray]], float, dict[str, Any]]:
    """:func:`vmj.study.work.estimate_columns` of a cell given its pair's ``shared``."""
    t0 = time.perf_counter()
    same = np.array_equal(np.asarray(mem.q, dtype=np.float64), shared.q)
    given = shared.neighbourhoods if same else None  # other joints: its own search
    cols, _, step = work.estimate_columns(spec, mem, qry, given, provenances)
    return cols, time.perf_counter() - t0, step
