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


def check_frame(frame, shape: tuple[int, int], where: str = "") -> np.ndarray:
    """An observation as the protocol defines it, or a ValueError/TypeError naming the problem.

    frame: (2, rows, cols) channels ``visibility, occupancy``, bool or integer 0/1, or float in [0, 1]
    (finite); shape: (rows, cols) of the tracker's grid; where: prefix for the message (e.g. "step 7: ").
    Returns the array as given (``np.asarray``), so each tracker converts it as it needs.
    """
    f = np.asarray(frame)
    want = (2,) + tuple(shape)
    if f.shape != want:
        raise ValueError(f"{where}frame of shape {want} (channels visibility, occupancy) expected; got {f.shape}")
    if f.dtype.kind not in "biuf":
        raise TypeError(f"{where}frame must be numeric (bool, integer or float); got dtype {f.dtype}")
    if f.dtype.kind == "f":
        if not np.all(np.isfinite(f)):
            raise ValueError(f"{where}frame holds {int(np.sum(~np.isfinite(f)))} NaN or infinite values")
        if f.min(initial=0) < 0 or f.max(initial=0) > 1:
            raise ValueError(f"{where}frame values must lie in [0, 1]")
    elif f.dtype.kind != "b" and (f.max(initial=0) > 1 or f.min(initial=0) < 0):
        raise ValueError(f"{where}frame values must be 0 or 1; found {int(f.min())}..{int(f.max())}")
    return f
