"""The one interface every tracker meets, learned or classical.

A tracker is fed a sequence frame by frame.  At every step it receives the current observation
(a (2, rows, cols) uint8 grid, channels ``visibility, occupancy``) or ``None`` when the input is
blanked (the frames whose future it must predict), together with the egomotion ``T_{t,t-1}``
(dx m, dy m, dyaw rad; see :mod:`trackcmp.se2`) from the previous sensor frame into the current
one (``None`` or the identity for a static sensor).  It returns its belief of the *unoccluded*
occupancy of the current sensor frame: (rows, cols) float32 probabilities in [0, 1].

The evaluator treats every tracker alike through this protocol.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from .geometry import GridGeometry


@runtime_checkable
class Tracker(Protocol):
    name: str

    def reset(self, geometry: GridGeometry) -> None:
        """Forget everything; the next step is the first of a new window on this grid."""

    def step(self, frame: np.ndarray | None, egomotion: np.ndarray | None = None) -> np.ndarray:
        """Advance one frame; return (rows, cols) float32 occupancy probabilities in this sensor frame."""
