"""Which cells count when a prediction is scored, and which object each cell belongs to.

Three kinds of mask, all boolean (rows, cols) arrays in the sensor frame of the scored frame:

* **visible**: ``x_{t+h}``'s visibility channel, the cells whose occupancy the sensor observed in
  the frame being predicted; the paper's self-supervised F1 is computed on these only.
* **predictable** (moving sensor): cells of the future frame ``t+h`` that were visible in the last
  shown frame ``t``, found by carrying each future cell centre back into frame ``t`` with the
  egomotion and looking up the cell it lands in.  A tracker cannot be asked to predict space it has
  never seen, such as a street that only comes into view as the vehicle drives on.
* **occluded**: cells *not* visible in the observation of that frame (behind an occluder, beyond
  the range, or outside the field of view).  Against the simulator's unoccluded truth these are the
  cells where only tracking through occlusion can be right.

Object footprints are rasterised into the sensor frame to attribute truth cells to object classes.
"""

from __future__ import annotations

import numpy as np

from .. import se2
from ..geometry import GridGeometry


def chain_egomotion(egomotion: np.ndarray) -> np.ndarray:
    """Cumulative transforms ``T_{t+j, t}`` for j = 1..J from per-frame ``T_{t+j, t+j-1}``.

    egomotion: (J, 3) rows ``T_{t+1,t}, T_{t+2,t+1}, ...`` (dx m, dy m, dyaw rad).
    Returns (J, 3): row j-1 carries points of frame t into frame t+j.
    """
    e = np.asarray(egomotion, dtype=np.float64).reshape(-1, 3)
    out = np.empty_like(e)
    acc = se2.IDENTITY.copy()
    for j in range(len(e)):
        acc = se2.compose(e[j], acc)
        out[j] = acc
    return out


def predictable_masks(last_visible: np.ndarray, egomotion: np.ndarray, geometry: GridGeometry) -> np.ndarray:
    """Predictable-space masks of the frames after the last shown one.

    last_visible: (rows, cols) visibility of the last shown frame t.
    egomotion: (J, 3) per-frame egomotion ``T_{t+1,t} .. T_{t+J,t+J-1}``.
    Returns (J, rows, cols) bool: cell of frame t+j whose centre lies, in frame t, in a visible cell.
    """
    vis = np.asarray(last_visible) > 0
    T = chain_egomotion(egomotion)  # frame t -> frame t+j
    back = se2.inverse(T)  # frame t+j -> frame t
    xs, ys = geometry.cell_centres()
    pts = np.stack([xs.ravel(), ys.ravel()], axis=-1)
    out = np.zeros((len(T),) + geometry.shape, dtype=bool)
    for j in range(len(T)):
        if not np.any(T[j]):  # identity: the mask is the visibility itself
            out[j] = vis
            continue
        p = se2.apply(back[j], pts)
        r, c, inside = geometry.cell_of(p[:, 0], p[:, 1])
        m = np.zeros(pts.shape[0], dtype=bool)
        m[inside] = vis[r[inside], c[inside]]
        out[j] = m.reshape(geometry.shape)
    return out


def footprint_raster(objects: np.ndarray, pose: np.ndarray, geometry: GridGeometry) -> tuple[np.ndarray, np.ndarray]:
    """Rasterise object footprints into one frame: class index and object index per cell.

    objects: OBJECT_DTYPE array (world frame: centre x, y metres, yaw radians, length, width metres).
    pose: the sensor's world pose ``T_w_t`` of that frame.
    Returns two (rows, cols) int16 arrays, -1 where no object: the class index (into the
    sequence's object classes) and the object's position in ``objects``.  A cell belongs to an
    object when its centre lies inside the object's rectangle; where footprints overlap the later
    object wins (overlap is rare and only affects per-class counts).
    """
    labels = np.full(geometry.shape, -1, dtype=np.int16)
    index = np.full(geometry.shape, -1, dtype=np.int16)
    if objects is None or len(objects) == 0:
        return labels, index
    centres = np.stack([objects["x"], objects["y"], objects["yaw"]], axis=-1)
    local = se2.compose(se2.inverse(np.asarray(pose, dtype=np.float64)), centres)  # objects in sensor frame
    res = geometry.resolution_m
    for k in range(len(objects)):
        cx, cy, yaw = local[k]
        half_l, half_w = 0.5 * float(objects["length"][k]), 0.5 * float(objects["width"][k])
        reach = np.hypot(half_l, half_w)
        r0, c0, _ = geometry.cell_of(cx - reach, cy - reach)
        r1, c1, _ = geometry.cell_of(cx + reach, cy + reach)
        r0, c0 = max(int(r0), 0), max(int(c0), 0)
        r1, c1 = min(int(r1), geometry.rows - 1), min(int(c1), geometry.cols - 1)
        if r0 > r1 or c0 > c1:
            continue  # wholly off the grid
        rows = np.arange(r0, r1 + 1)
        cols = np.arange(c0, c1 + 1)
        x = (cols[None, :] - geometry.sensor_col) * res - cx
        y = (rows[:, None] - geometry.sensor_row) * res - cy
        c, s = np.cos(yaw), np.sin(yaw)
        along = c * x + s * y
        across = -s * x + c * y
        inside = (np.abs(along) <= half_l) & (np.abs(across) <= half_w)
        labels[r0 : r1 + 1, c0 : c1 + 1][inside] = int(objects["cls"][k])
        index[r0 : r1 + 1, c0 : c1 + 1][inside] = k
    return labels, index


def footprint_cells(objects: np.ndarray, poses: np.ndarray, geometry: GridGeometry):
    """Every grid cell whose centre lies inside an object's footprint, for many objects at once.

    objects: (K,) OBJECT_DTYPE (world frame); poses: (K, 3) the sensor's world pose of the frame each
    object is seen in (one pose for all is broadcast).  Returns three (N,) int64 arrays: the object's
    position in ``objects``, and the row and column of the cell.  The same rule as :func:`footprint_raster`, vectorised: each
    object's bounding box of cells is enumerated and tested against its rectangle.
    """
    k = len(objects)
    empty = np.zeros(0, np.int64)
    if k == 0:
        return empty, empty, empty
    centres = np.stack([objects["x"], objects["y"], objects["yaw"]], axis=-1)
    local = se2.compose(se2.inverse(np.broadcast_to(np.asarray(poses, np.float64), (k, 3))), centres)
    res = geometry.resolution_m
    half_l, half_w = 0.5 * objects["length"].astype(np.float64), 0.5 * objects["width"].astype(np.float64)
    reach = np.hypot(half_l, half_w)
    # bounding box in cells (cell_of's rule: row from y, column from x), clipped to the grid
    c0 = np.maximum(np.floor((local[:, 0] - reach) / res + geometry.sensor_col + 0.5), 0).astype(np.int64)
    c1 = np.minimum(np.floor((local[:, 0] + reach) / res + geometry.sensor_col + 0.5), geometry.cols - 1).astype(np.int64)
    r0 = np.maximum(np.floor((local[:, 1] - reach) / res + geometry.sensor_row + 0.5), 0).astype(np.int64)
    r1 = np.minimum(np.floor((local[:, 1] + reach) / res + geometry.sensor_row + 0.5), geometry.rows - 1).astype(np.int64)
    h, w = np.maximum(r1 - r0 + 1, 0), np.maximum(c1 - c0 + 1, 0)
    area = h * w
    obj = np.repeat(np.arange(k), area)
    j = np.arange(obj.size) - np.repeat(np.cumsum(area) - area, area)
    rows = r0[obj] + j // np.maximum(w[obj], 1)
    cols = c0[obj] + j % np.maximum(w[obj], 1)
    x = (cols - geometry.sensor_col) * res - local[obj, 0]
    y = (rows - geometry.sensor_row) * res - local[obj, 1]
    c, s = np.cos(local[obj, 2]), np.sin(local[obj, 2])
    inside = (np.abs(c * x + s * y) <= half_l[obj]) & (np.abs(-s * x + c * y) <= half_w[obj])
    return obj[inside], rows[inside], cols[inside]


def footprint_labels(objects: np.ndarray, pose: np.ndarray, geometry: GridGeometry) -> np.ndarray:
    """Class index of the object footprint covering each cell of one frame, -1 where none."""
    return footprint_raster(objects, pose, geometry)[0]


def hidden_object_mask(index: np.ndarray, visible: np.ndarray) -> np.ndarray:
    """Cells of objects that are *entirely* unseen in a frame: none of their footprint cells is visible.

    index: (rows, cols) object index per cell (-1 none), from :func:`footprint_raster`;
    visible: (rows, cols) visibility of that frame's observation.
    Such objects can only be predicted by a tracker that carried them through the occlusion; the
    unseen interiors of objects the sensor does see (a laser sees only their near surface) are
    left out.
    """
    on = index >= 0
    if not on.any():
        return np.zeros(index.shape, bool)
    n = int(index.max()) + 1
    seen = np.bincount(index[on & (visible > 0)], minlength=n)
    present = np.bincount(index[on], minlength=n)
    hidden = (seen == 0) & (present > 0)
    return on & hidden[np.where(on, index, 0)]
