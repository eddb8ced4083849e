"""Array aliases used in signatures across the math core.

numpy's typing cannot express shapes, so each alias names what the array holds and
its shape in the docstring of every function that takes it. Units are SI (metres,
radians) unless a name says otherwise.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
"""Any float64 array; the using function documents shape, unit and frame."""

BoolArray = NDArray[np.bool_]
"""Boolean mask; the using function documents its shape."""

IntArray = NDArray[np.intp]
"""Index array, e.g. indices of visible points."""

Vector = FloatArray
"""(D,) point or direction, D = 2 or 3."""

Points = FloatArray
"""(N, D) points, one per row."""

Rotation = FloatArray
"""(D, D) rotation matrix taking body-frame vectors to the world frame."""
