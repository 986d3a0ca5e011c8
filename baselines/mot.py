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
  tracking results of one class against ``label_02`` by ground-plane centre distance or 3D IoU,
  with the KITTI devkit's rules (:class:`KittiRules`): neighbour classes (Van for Car,
  Person_sitting for Pedestrian) and truncated / occluded boxes ignored, unmatched hypotheses in
  DontCare regions or below 25 px ignored.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Iterable

import numpy as np

from trackcmp import se2
from trackcmp.errors import BadField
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
        raise BadField("max_distance_m", f"must be positive; got {max_distance_m}")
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
    return _summarise(acc)


def _summarise(acc) -> dict:
    import motmetrics as mm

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
# The classes the KITTI devkit neither counts nor penalises beside each class (a Van matched by a Car track).
NEIGHBOUR_CLASSES = {"Car": ("Van",), "Pedestrian": ("Person_sitting",), "Cyclist": ()}


@dataclass(frozen=True)
class KittiRules:
    """How :func:`kitti_mot` scores, following the KITTI tracking devkit (``evaluate_tracking.py``).

    match: ``dist`` (ground-plane centre distance <= ``max_distance_m``) or ``iou`` (3D IoU >= ``min_iou``),
        in place of the devkit's 2D image-box overlap; the same rules apply to both.
    neighbours: a ground-truth box of the neighbour class (Van for Car, Person_sitting for Pedestrian) is
        ignored: a hypothesis matched to it is neither a true nor a false positive, and missing it is no miss.
    max_truncation, max_occlusion: ground truth more truncated / occluded than this is ignored the same way
        (devkit: 0 and 2).
    dontcare: an unmatched hypothesis whose image box lies more than ``dontcare_overlap`` inside a DontCare
        region (intersection over the hypothesis's box area) is ignored, not a false positive.
    min_height_px: an unmatched hypothesis whose image box is at most this tall (pixels) is ignored (devkit: 25).
    """

    match: str = "dist"
    max_distance_m: float = 2.0
    min_iou: float = 0.25
    neighbours: bool = True
    max_truncation: float = 0.0
    max_occlusion: int = 2
    dontcare: bool = True
    dontcare_overlap: float = 0.5
    min_height_px: float = 25.0

    def __post_init__(self):
        if self.match not in ("dist", "iou"):
            raise BadField("match", f"must be 'dist' or 'iou'; got {self.match!r}")
        if not self.max_distance_m > 0:
            raise BadField("max_distance_m", f"must be positive; got {self.max_distance_m}")
        if not 0 < self.min_iou <= 1:
            raise BadField("min_iou", f"must lie in (0, 1]; got {self.min_iou}")

    @classmethod
    def none(cls, match: str = "dist", **kw) -> "KittiRules":
        """Plain matching: no neighbour, truncation, occlusion, DontCare or height rules."""
        return cls(match=match, neighbours=False, max_truncation=np.inf, max_occlusion=10**9, dontcare=False, min_height_px=-np.inf, **kw)

    def describe(self) -> str:
        m = f"BEV centre distance <= {self.max_distance_m:g} m" if self.match == "dist" else f"3D IoU >= {self.min_iou:g}"
        parts = [m]
        if self.neighbours:
            parts.append("neighbour classes ignored (Van for Car, Person_sitting for Pedestrian)")
        if np.isfinite(self.max_truncation) or self.max_occlusion < 10**9:
            parts.append(f"ground truth truncated > {self.max_truncation:g} or occluded > {self.max_occlusion} ignored")
        if self.dontcare:
            parts.append(f"unmatched hypotheses > {self.dontcare_overlap:g} inside DontCare ignored")
        if np.isfinite(self.min_height_px):
            parts.append(f"unmatched hypotheses <= {self.min_height_px:g} px tall ignored")
        return "; ".join(parts)


def kitti_mot(results: np.ndarray, labels: np.ndarray, calib, object_type: str = "Car", rules: KittiRules | None = None) -> dict:
    """MOTA / MOTP / IDF1 of KITTI tracking results (BOX_DTYPE) against labels for one object type.

    Per frame, as the KITTI devkit: hypotheses of the type are matched one to one (Hungarian, minimum
    cost) to the labelled boxes of the type and of its neighbour type; hypotheses matched to ignored
    ground truth (see :class:`KittiRules`) and unmatched ones in DontCare regions or too small are
    dropped, ignored ground truth is dropped, and motmetrics scores what is left (its matching keeps
    last frame's pairs where they still qualify, as CLEAR MOT does).  ``motp`` is the mean match cost
    (metres for ``dist``, 1 - IoU for ``iou``); ``motp_m`` the mean centre distance of the matched
    pairs in metres under either matching.
    """
    import motmetrics as mm
    from scipy.optimize import linear_sum_assignment

    from trackcmp.readers.kitti_tracking import boxes_to_lidar

    from .boxes import bev_distance, image_box_overlap, iou_3d

    rules = rules or KittiRules()
    neighbours = list(NEIGHBOUR_CLASSES.get(object_type, ())) if rules.neighbours else []
    gt = labels[np.isin(labels["type"], [object_type] + neighbours)]
    dontcare = labels[labels["type"] == "DontCare"]
    hyp = results[results["type"] == object_type]
    gt_box, hyp_box = boxes_to_lidar(gt, calib), boxes_to_lidar(hyp, calib)
    gt_ignored = (gt["type"] != object_type) | (gt["truncated"] > rules.max_truncation) | (gt["occluded"] > rules.max_occlusion)
    hyp_height = hyp["bbox"][:, 3] - hyp["bbox"][:, 1] if len(hyp) else np.zeros(0)
    last = int(max(labels["frame"].max(initial=-1), results["frame"].max(initial=-1)))
    if last < 0:
        raise ValueError("no frames in the labels or the results")
    acc = mm.MOTAccumulator(auto_id=True)
    centre_d: list[dict] = []
    for f in range(last + 1):
        gi, hi = np.flatnonzero(gt["frame"] == f), np.flatnonzero(hyp["frame"] == f)
        dist = bev_distance(gt_box[gi], hyp_box[hi])
        if rules.match == "dist":
            cost, ok = dist, dist <= rules.max_distance_m
        else:
            iou = iou_3d(gt_box[gi], hyp_box[hi])
            cost, ok = 1.0 - iou, iou >= rules.min_iou
        matched_gt = np.full(len(hi), -1)
        if ok.any():
            r, c = linear_sum_assignment(np.where(ok, cost, 1e6))
            good = ok[r, c]
            matched_gt[c[good]] = r[good]
        drop = np.zeros(len(hi), bool)
        m = matched_gt >= 0
        drop[m] = gt_ignored[gi][matched_gt[m]]
        free = ~m
        if free.any():
            drop[free] |= hyp_height[hi][free] <= rules.min_height_px
            dc = dontcare[dontcare["frame"] == f]
            if rules.dontcare and len(dc):
                drop[free] |= image_box_overlap(hyp["bbox"][hi][free], dc["bbox"]).max(axis=1) > rules.dontcare_overlap
        keep_g = ~gt_ignored[gi]
        keep_h = ~drop
        d = np.where(ok, cost, np.nan)[np.ix_(keep_g, keep_h)]
        g_ids, h_ids = gt["track_id"][gi][keep_g], hyp["track_id"][hi][keep_h]
        acc.update(list(map(int, g_ids)), list(map(int, h_ids)), d)
        dd, okk = dist[np.ix_(keep_g, keep_h)], ok[np.ix_(keep_g, keep_h)]
        centre_d.append({(int(g_ids[i]), int(h_ids[j])): float(dd[i, j]) for i, j in zip(*np.nonzero(okk))})
    out = _summarise(acc)
    ev = acc.mot_events
    pairs = ev[ev["Type"].isin(["MATCH", "SWITCH"])]
    ds = [centre_d[int(fid)][(int(o), int(h))] for (fid, _), o, h in zip(pairs.index, pairs["OId"], pairs["HId"])]
    out["motp_m"] = float(np.mean(ds)) if ds else float("nan")
    out["rules"] = rules.describe()
    return out
