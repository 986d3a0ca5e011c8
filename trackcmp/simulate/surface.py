"""Visible-surface truth: the cells a sensor would observe on each object if nothing else hid it.

The full-footprint truth (``rasterise``) holds building interiors, car interiors and the far sides of
objects, which no sensor sees from where it stands, so scores against it are capped well below 1
even for a perfect tracker.  The visible-surface truth keeps, for each object, only the cells where
the scanner's beams would *enter* it were it alone in the scene: its near surface as seen from the
sensor, with its own far side hidden (self-occlusion), but not hidden by any other object.  A
tracker that carries an object through an occlusion by another one can reach 1 against it.

Static structure (walls, poles, parked cars) is traced as a whole, without any object: the walls the
sensor would see in an empty scene.

Labels (uint16, see :mod:`trackcmp.sequence`): ``SURFACE_NONE`` 0, ``SURFACE_STATIC`` 1,
``SURFACE_OBJECT + k`` for the k-th object of the frame's object list, ``SURFACE_OTHER`` for an
object seen on the grid that is not in the list.  Where two labels meet in one cell the object wins
over static structure (and the later object over an earlier one).
"""

from __future__ import annotations

import numpy as np

from ..geometry import GridGeometry
from ..sequence import SURFACE_OBJECT, SURFACE_OTHER, SURFACE_STATIC
from .sensor import PlanarScanner
from .world import Shapes


def _mark(out: np.ndarray, geometry: GridGeometry, angles: np.ndarray, ranges: np.ndarray, labels) -> None:
    """Write ``labels`` into the cells where beams at ``angles`` end after ``ranges`` metres."""
    if ranges.size == 0:
        return
    x, y = ranges * np.cos(angles), ranges * np.sin(angles)
    r, c, inside = geometry.cell_of(x, y)
    lab = np.broadcast_to(np.asarray(labels, dtype=np.uint16), ranges.shape)
    out[r[inside], c[inside]] = lab[inside]


def object_slots(listed: np.ndarray) -> np.ndarray:
    """Surface label of each shape: ``SURFACE_OBJECT + k`` for the k-th listed one, else ``SURFACE_OTHER``.

    listed: (shapes,) bool, which shapes appear (in this order) in the frame's object list.
    """
    listed = np.asarray(listed, dtype=bool)
    slots = np.full(listed.size, SURFACE_OTHER, np.int64)
    slots[listed] = SURFACE_OBJECT + np.arange(int(listed.sum()))
    return slots.astype(np.uint16)


def surface_from_hits(geometry: GridGeometry, scanner: PlanarScanner, hits: tuple[np.ndarray, np.ndarray, np.ndarray],
                      slots: np.ndarray, static_ranges: np.ndarray | None = None) -> np.ndarray:
    """Labels (rows, cols) uint16 from per-shape hits (:meth:`PlanarScanner.cast_each`) and the static ranges.

    hits: (owner, beam, range m) of every beam that would return from shape ``owner`` alone;
    slots: (shapes,) label of each shape (:func:`object_slots`);
    static_ranges: (beams,) ranges of the static structure alone (``inf`` = none), or None.
    """
    out = np.zeros(geometry.shape, np.uint16)
    angles = scanner.angles
    if static_ranges is not None:
        b = np.flatnonzero(np.isfinite(static_ranges))
        _mark(out, geometry, angles[b], static_ranges[b], SURFACE_STATIC)
    owner, beam, t = hits
    if owner.size:
        _mark(out, geometry, angles[beam], t, np.asarray(slots)[owner])
    return out


def visible_surface(geometry: GridGeometry, scanner: PlanarScanner, objects: Shapes, listed: np.ndarray,
                    static: Shapes | None = None) -> np.ndarray:
    """Visible-surface labels (rows, cols) uint16 of ``objects`` (each cast alone) and ``static`` (as a whole).

    All shapes are in the sensor frame; listed: which of ``objects`` form the frame's object list.
    """
    static_ranges = scanner.cast(static) if static is not None and len(static) else None
    return surface_from_hits(geometry, scanner, scanner.cast_each(objects), object_slots(listed), static_ranges)
