"""Type aliases shared by every layer (defined here once)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

__all__ = ["Array", "BoolArray", "FeatureMap", "FeatureSource", "IntArray"]

#: float64 arrays: joints (rad), features (px), Jacobians (px/rad)
Array = NDArray[np.float64]
BoolArray = NDArray[np.bool_]
IntArray = NDArray[np.int64]

#: joint rows ``(P, N)`` -> features ``(P, M)`` and marker visibility ``(P, L)``:
#: what a feature source (geometric or rendered and tracked) gives for some poses
FeatureSource = Callable[[Array], tuple[Array, BoolArray]]
#: joint rows ``(P, N)`` -> features ``(P, M)`` only (finite differences of a map)
FeatureMap = Callable[[Array], Array]
