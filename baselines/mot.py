"""Object-level tracking metrics (MOTA, MOTP, IDF1) with py-motmetrics.

Ground truth and hypotheses are matched per frame by the Euclidean distance of their centres in the
ground plane (metres); pairs further apart than ``max_distance_m`` cannot match.  MOTP here is the
mean centre distance (metres) of the matched pairs (lower is better), as motmetrics reports it for
the distances it is given.

Two sources of ground truth:

* the simulator's objects (:data:`trackcmp.sequence.OBJECT_DTYPE`, world frame) --
  :func:`observed_objects` keeps the objects a tracker could know of in a frame: centre on the
  grid and at least one occupied visible cell inside the footprint (classes in ``skip`` dropped;
  by default none: the simulator's ``static`` objects are parked cars and poles, which KITTI-style
  MOT counts as objects too);
* KITTI tracking labels (:mod:`trackcmp.readers.kitti_tracking`) -- :func:`kitti_mot` scores KITTI
  tracking results of one class against ``label_02`` in the lidar bird's-eye view; hypotheses on
  boxes of the class's "similar" type (Van for Car, Person_sitting for Pedestrian) are ignored, as
  the KITTI benchmark does.
"""

from __future__ import annotations

import warnings
from typing import Iterable

import numpy as np

from trackcmp import se2
from trackcmp.geometry import GridGeometry

METRICS = (
    "mota",
    "motp",
    "idf1",
    "num_switches",
    "num_false_positives",
    "num_misses",
    "num_objects",
    "num_unique_objects",
    "mostly_tracked",
    "precision",
    "recall",
    "num_frames",
)


def mot_summary(frames: Iterable[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]], max_distance_m: float = 1.0) -> dict:
    """Metrics over frames of ``(gt_ids, gt_xy (G, 2), hyp_ids, hyp_xy (H, 2))`` (metres).

    Returns a dict of :data:`METRICS` (floats; counts as ints).  With no ground truth at all MOTA
    and recall are NaN.
    """
    import motmetrics as mm

    if not (max_distance_m > 0):
        raise ValueError(f"max_distance_m must be positive; got {max_distance_m}")
    acc = mm.MOTAccumulator(auto_id=True)
    n = 0
    for gt_ids, gt_xy, hyp_ids, hyp_xy in frames:
        gt_xy = np.asarray(gt_xy, float).reshape(-1, 2)
        hyp_xy = np.asarray(hyp_xy, float).reshape(-1, 2)
        d = np.sqrt(((gt_xy[:, None, :] - hyp_xy[None, :, :]) ** 2).sum(-1)) if len(gt_xy) and len(hyp_xy) else np.zeros((len(gt_xy), len(hyp_xy)))
        d[d > max_distance_m] = np.nan
        acc.update(list(map(int, gt_ids)), list(map(int, hyp_ids)), d)
        n += 1
    if n == 0:
        raise ValueError("no frames to score")
    mh = mm.metrics.create()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        s = mh.compute(acc, metrics=list(METRICS), name="all")
    out = {}
    for k in METRICS:
        v = s[k].iloc[0]
        out[k] = int(v) if k.startswith("num_") or k == "mostly_tracked" else float(v)
    return out


# ---------------------------------------------------------------------------------------------
def observed_objects(objects: np.ndarray, pose, geometry: GridGeometry, frame: np.ndarray | None, classes: tuple[str, ...], skip=()) -> np.ndarray:
    """Boolean mask of the objects (OBJECT_DTYPE, world frame) a tracker could know of at this frame.

    pose: the sensor's world pose (x, y, yaw).  frame: the (2, rows, cols) observation, or None to
    keep every on-grid object.  classes: the sequence's object class names (``cls`` indexes them).
    """
    if len(objects) == 0:
        return np.zeros(0, bool)
    names = np.array(classes, dtype=object)[objects["cls"]]
    keep = ~np.isin(names, list(skip))
    p = se2.apply(se2.inverse(np.asarray(pose, float)), np.stack([objects["x"], objects["y"]], axis=-1))
    g = geometry
    keep &= (p[:, 0] >= g.x_min_m) & (p[:, 0] <= g.x_max_m) & (p[:, 1] >= g.y_min_m) & (p[:, 1] <= g.y_max_m)
    if frame is None or not keep.any():
        return keep
    occ = np.argwhere(frame[1] > 0)
    if len(occ) == 0:
        return np.zeros(len(objects), bool)
    cells = np.stack([(occ[:, 1] - g.sensor_col) * g.resolution_m, (occ[:, 0] - g.sensor_row) * g.resolution_m], axis=-1)
    world = se2.apply(np.asarray(pose, float), cells)
    half_cell = 0.5 * g.resolution_m
    seen = np.zeros(len(objects), bool)
    for k in np.flatnonzero(keep):
        o = objects[k]
        c, s = np.cos(o["yaw"]), np.sin(o["yaw"])
        dx, dy = world[:, 0] - o["x"], world[:, 1] - o["y"]
        u, v = c * dx + s * dy, -s * dx + c * dy  # in the object's frame
        seen[k] = np.any((np.abs(u) <= o["length"] / 2 + half_cell) & (np.abs(v) <= o["width"] / 2 + half_cell))
    return keep & seen


# ---------------------------------------------------------------------------------------------
_SIMILAR = {"Car": ("Van",), "Pedestrian": ("Person_sitting",), "Cyclist": ()}


def kitti_mot(results: np.ndarray, labels: np.ndarray, calib, object_type: str = "Car", max_distance_m: float = 2.0) -> dict:
    """MOTA / MOTP / IDF1 of KITTI tracking results (BOX_DTYPE) against labels for one object type.

    Distances are between box centres in the lidar ground plane (metres).  Unmatched hypotheses
    that lie within ``max_distance_m`` of a box of the similar type (Van for Car) are dropped.
    """
    from trackcmp.readers.kitti_tracking import boxes_to_lidar

    gt = labels[labels["type"] == object_type]
    similar = labels[np.isin(labels["type"], list(_SIMILAR.get(object_type, ())))]
    hyp = results[results["type"] == object_type]
    gt_xy, sim_xy, hyp_xy = (boxes_to_lidar(b, calib)[:, :2] for b in (gt, similar, hyp))
    last = int(max(labels["frame"].max(initial=-1), results["frame"].max(initial=-1)))
    if last < 0:
        raise ValueError("no frames in the labels or the results")

    def frames():
        for f in range(last + 1):
            gi, hi, si = gt["frame"] == f, hyp["frame"] == f, similar["frame"] == f
            hx = hyp_xy[hi]
            hid = hyp["track_id"][hi]
            if si.any() and len(hx):
                d_sim = np.sqrt(((hx[:, None] - sim_xy[si][None]) ** 2).sum(-1)).min(axis=1)
                d_gt = np.sqrt(((hx[:, None] - gt_xy[gi][None]) ** 2).sum(-1)).min(axis=1) if gi.any() else np.full(len(hx), np.inf)
                drop = (d_sim <= max_distance_m) & (d_sim < d_gt)
                hx, hid = hx[~drop], hid[~drop]
            yield gt["track_id"][gi], gt_xy[gi], hid, hx

    return mot_summary(frames(), max_distance_m)
