"""KITTI tracking labels attached to a lidar sequence: objects, visible-surface truth, DontCare.

``trackcmp grids KITTI_SOURCE --labels LABEL_FILE --calib CALIB_FILE`` grids the recording as usual
and then rewrites the sequence with, for every frame,

* **objects** (OBJECT_DTYPE): each labelled 3D box brought into the lidar frame with the calibration
  (:func:`trackcmp.readers.kitti_tracking.boxes_to_lidar`), then into the world with the frame's
  pose: track id, class (KITTI's types, lower case: :data:`KITTI_CLASSES`), footprint
  (length x width), heading and a velocity from the same track's neighbouring frames;
* **visible-surface truth** (``surface``): each box footprint ray-traced *alone* from the sensor with
  a 360-degree planar scan of :data:`SURFACE_BEAMS` beams (its near sides, as for the simulator), so
  that the object, occlusion and hidden-object episode scores run on real lidar;
* **ignore**: the cells of KITTI's ``DontCare`` regions, left out of every score.  A DontCare row is an
  image rectangle (no 3D box) at an unknown depth, so its region on the grid is its viewing frustum
  within the obstacle band the grid is cut from: a cell is ignored when a point of its centre
  column at one of :data:`DONTCARE_BAND_SAMPLES` heights evenly spread over the band (the
  sequence's ``band_m`` above a ground ``sensor_height_m`` below the lidar; defaults 0.6-1.5 m and
  1.73 m) projects into the rectangle, in front of the camera.

KITTI labels only cover the front camera's field of view: objects elsewhere on the grid are not
labelled, so the object scores are about labelled objects only (the dynamic and visible scores use
the observations and are unaffected).

Checks, each a one-line error: a label file that names frames the recording does not have
(frame count), a calibration whose Velodyne-to-camera rotation is not a rotation or does not point
the lidar's x axis along the camera's viewing direction, and labels that do not land on what the
lidar saw (fewer than :data:`MIN_BOXES_ON_RETURNS` of the boxes within 20 m hold an occupied cell).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from . import se2
from .geometry import GridGeometry
from .readers.kitti_tracking import KittiCalib, boxes_to_lidar, read_calib, read_labels
from .sequence import OBJECT_DTYPE, Sequence, SequenceWriter

KITTI_CLASSES = ("car", "van", "truck", "pedestrian", "person_sitting", "cyclist", "tram", "misc")
SURFACE_BEAMS = 2048
DONTCARE_BAND_SAMPLES = 4
DEFAULT_BAND_M = (0.6, 1.5)
DEFAULT_SENSOR_HEIGHT_M = 1.73
#: Share of labelled boxes within 20 m that must hold an occupied observed cell (grown by 0.4 m).
MIN_BOXES_ON_RETURNS = 0.3


class LabelFitError(ValueError):
    """A label or calibration file that does not fit the recording."""


def check_calibration(calib: KittiCalib, where: str) -> None:
    """The Velodyne-to-camera part must be a rotation taking the lidar's forward x to the camera's z."""
    R = calib.velo_to_rect[:3, :3]
    if np.abs(R.T @ R - np.eye(3)).max() > 1e-3 or np.linalg.det(R) < 0:
        raise LabelFitError(f"{where}: R0_rect x Tr_velo_to_cam is not a rotation; this is not a KITTI Velodyne calibration")
    forward = R @ np.array([1.0, 0.0, 0.0])  # lidar x in rectified camera coordinates
    if forward[2] < 0.9:
        raise LabelFitError(f"{where}: the calibration does not point the lidar's forward axis along the camera's "
                            f"(lidar x -> camera {np.round(forward, 2).tolist()}); wrong calibration file?")


def objects_per_frame(labels: np.ndarray, calib: KittiCalib, poses: np.ndarray, frame_rate_hz: float) -> list[np.ndarray]:
    """OBJECT_DTYPE objects (world frame) of every frame from KITTI labels (DontCare rows left out)."""
    n = len(poses)
    boxes = labels[labels["type"] != "DontCare"]
    out = [np.zeros(0, OBJECT_DTYPE) for _ in range(n)]
    if len(boxes) == 0:
        return out
    b7 = boxes_to_lidar(boxes, calib)
    cls = np.array([KITTI_CLASSES.index(t.lower()) if t.lower() in KITTI_CLASSES else KITTI_CLASSES.index("misc")
                    for t in boxes["type"]], np.uint8)
    frames = boxes["frame"].astype(np.int64)
    world = se2.compose(np.asarray(poses, np.float64)[frames], np.column_stack([b7[:, 0], b7[:, 1], b7[:, 6]]))
    # Velocity: the track's displacement to its next labelled frame (or from its previous one).
    vel = np.zeros((len(boxes), 2))
    order = np.lexsort((frames, boxes["track_id"]))
    same = (boxes["track_id"][order][1:] == boxes["track_id"][order][:-1])
    df = (frames[order][1:] - frames[order][:-1]).astype(np.float64)
    ok = same & (df > 0)
    dv = (world[order][1:, :2] - world[order][:-1, :2]) / np.where(ok, df, 1.0)[:, None] * frame_rate_hz
    vel[order[:-1][ok]] = dv[ok]
    last = np.ones(len(order), bool)
    last[:-1] = ~ok
    first = np.ones(len(order), bool)
    first[1:] = ~ok
    tail = last & ~first  # a track's last frame: its previous velocity
    idx = np.flatnonzero(tail)
    vel[order[idx]] = vel[order[idx - 1]]
    rec = np.zeros(len(boxes), OBJECT_DTYPE)
    rec["id"], rec["cls"] = boxes["track_id"], cls
    rec["x"], rec["y"], rec["yaw"] = world[:, 0], world[:, 1], se2.wrap_angle(world[:, 2])
    rec["vx"], rec["vy"] = vel[:, 0], vel[:, 1]
    rec["length"], rec["width"] = b7[:, 3], b7[:, 4]
    split = np.argsort(frames, kind="stable")
    starts = np.searchsorted(frames[split], np.arange(n + 1))
    for f in range(n):
        out[f] = rec[split[starts[f] : starts[f + 1]]]
    return out


def _local_shapes(objects: np.ndarray, pose: np.ndarray):
    from .simulate.world import Shapes

    local = se2.compose(se2.inverse(np.asarray(pose, np.float64)), np.column_stack([objects["x"], objects["y"], objects["yaw"]]))
    k = len(objects)
    return Shapes.boxes(local[:, 0], local[:, 1], local[:, 2], objects["length"].astype(float),
                        objects["width"].astype(float), np.full(k, 2.0))


def surface_scanner(geometry: GridGeometry):
    """The 360-degree planar scanner used to ray-trace label boxes (reach: the grid's diagonal)."""
    from .simulate.sensor import BeamCircle, PlanarScanner

    reach = float(np.hypot(geometry.x_max_m - geometry.x_min_m, geometry.y_max_m - geometry.y_min_m))
    n = SURFACE_BEAMS
    return PlanarScanner(BeamCircle(-np.pi + np.pi / n, 2 * np.pi / n, n), reach)


def surface_labels(objects: np.ndarray, pose: np.ndarray, geometry: GridGeometry, scanner=None) -> np.ndarray:
    """Visible-surface labels (rows, cols) uint16 of one frame's boxes, each ray-traced alone."""
    from .simulate.surface import visible_surface

    scanner = scanner or surface_scanner(geometry)
    if len(objects) == 0:
        return np.zeros(geometry.shape, np.uint16)
    return visible_surface(geometry, scanner, _local_shapes(objects, pose), np.ones(len(objects), bool))


def band_heights(sensor_height_m: float = DEFAULT_SENSOR_HEIGHT_M, band_m=DEFAULT_BAND_M) -> np.ndarray:
    """Heights in the lidar frame (z up, metres) at which DontCare frusta are sampled: the obstacle band."""
    return -float(sensor_height_m) + np.linspace(float(band_m[0]), float(band_m[1]), DONTCARE_BAND_SAMPLES)


def dontcare_projection(calib: KittiCalib, geometry: GridGeometry, heights_m=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Image coordinates (u, v) of every cell centre column at ``heights_m`` (lidar frame; default
    :func:`band_heights`), and whether in front of the camera: three (heights, rows * cols) arrays."""
    heights_m = band_heights() if heights_m is None else np.asarray(heights_m, float)
    xs, ys = geometry.cell_centres()
    pts = []
    for z in heights_m:
        pts.append(np.stack([xs.ravel(), ys.ravel(), np.full(xs.size, z)], axis=-1))
    rect = calib.velo_points_to_rect(np.concatenate(pts))
    homo = np.column_stack([rect, np.ones(len(rect))]) @ calib.P2.T
    front = homo[:, 2] > 0.1
    with np.errstate(divide="ignore", invalid="ignore"):
        u = homo[:, 0] / homo[:, 2]
        v = homo[:, 1] / homo[:, 2]
    shape = (len(heights_m), xs.size)
    return u.reshape(shape), v.reshape(shape), front.reshape(shape)


def dontcare_mask(rects: np.ndarray, projection, geometry: GridGeometry) -> np.ndarray:
    """(rows, cols) bool cells whose centre column projects into any DontCare rectangle (D, 4) left top right bottom."""
    if len(rects) == 0:
        return np.zeros(geometry.shape, bool)
    u, v, front = projection
    r = np.asarray(rects, np.float64)
    inside = ((u[..., None] >= r[:, 0]) & (u[..., None] <= r[:, 2]) & (v[..., None] >= r[:, 1]) & (v[..., None] <= r[:, 3])
              & front[..., None])
    return inside.any(axis=(0, 2)).reshape(geometry.shape)


def _check_fit(seq: Sequence, objects: list[np.ndarray], where: str) -> dict:
    """Share of labelled boxes within 20 m of the sensor whose footprint (grown by 0.4 m) holds an occupied cell."""
    from .evaluation.masks import footprint_raster

    g = seq.geometry
    step = max(1, seq.frames // 60)
    checked = hit = 0
    for f in range(0, seq.frames, step):
        o = objects[f]
        if len(o) == 0:
            continue
        local = se2.compose(se2.inverse(np.asarray(seq.poses[f])), np.column_stack([o["x"], o["y"], o["yaw"]]))
        near = np.hypot(local[:, 0], local[:, 1]) < 20.0
        if not near.any():
            continue
        grown = o[near].copy()
        grown["length"] += 0.8
        grown["width"] += 0.8
        _, index = footprint_raster(grown, seq.poses[f], g)
        occ = np.asarray(seq.grids[f, 1]) > 0
        on = index >= 0
        seen = np.bincount(index[on & occ], minlength=len(grown))
        present = np.bincount(index[on], minlength=len(grown))
        checked += int((present > 0).sum())
        hit += int(((seen > 0) & (present > 0)).sum())
    share = hit / checked if checked else None
    if checked >= 20 and share < MIN_BOXES_ON_RETURNS:
        raise LabelFitError(f"{where}: only {share:.0%} of {checked} labelled boxes within 20 m land on cells the lidar saw "
                            f"occupied (at least {MIN_BOXES_ON_RETURNS:.0%} expected): the labels or the calibration do not "
                            "belong to this recording")
    return {"boxes_checked": checked, "boxes_on_returns": hit}


def attach_kitti_labels(sequence_path, label_file, calib_file, *, check_fit: bool = True) -> dict:
    """Rewrite the sequence at ``sequence_path`` (atomically, in place) with the KITTI labels attached.

    Returns a summary (frames, objects, DontCare regions, fit check).  Raises LabelFitError (or
    KittiFormatError for malformed files) before anything is written.
    """
    path = Path(sequence_path)
    seq = Sequence(path)
    labels = read_labels(label_file)
    calib = read_calib(calib_file)
    check_calibration(calib, str(calib_file))
    if len(labels) and int(labels["frame"].max()) >= seq.frames:
        raise LabelFitError(f"{label_file}: labels run to frame {int(labels['frame'].max())} but {path} has {seq.frames} "
                            "frames (0-based): the label file does not belong to this recording, or --max-frames cut it short")
    g = seq.geometry
    poses = np.asarray(seq.poses, np.float64)
    objects = objects_per_frame(labels, calib, poses, seq.frame_rate_hz)
    fit = _check_fit(seq, objects, f"{label_file} with {calib_file}") if check_fit else {}
    sensor = seq.sensor if isinstance(seq.sensor, dict) else {}
    options = (seq.provenance.get("options") or {}) if isinstance(seq.provenance, dict) else {}
    heights = band_heights(sensor.get("sensor_height_m") or DEFAULT_SENSOR_HEIGHT_M, options.get("band_m") or DEFAULT_BAND_M)
    proj = dontcare_projection(calib, g, heights)
    dc = labels[labels["type"] == "DontCare"]
    dc_frames = dc["frame"].astype(np.int64)
    labels_info = {"label_file": str(label_file), "calib_file": str(calib_file), "classes": list(KITTI_CLASSES), **fit}
    rewrite_with_objects(seq, objects, KITTI_CLASSES, labels_info,
                         ignore=lambda f: dontcare_mask(dc["bbox"][dc_frames == f], proj, g).astype(np.uint8))
    return {"frames": seq.frames, "objects": int(sum(len(o) for o in objects)), "dontcare": int(len(dc)), **fit}


def rewrite_with_objects(seq: Sequence, objects: list[np.ndarray], classes, labels_info: dict, ignore=None) -> None:
    """Rewrite ``seq`` in place (atomically) with per-frame ``objects`` (OBJECT_DTYPE, world frame) and their
    visible-surface truth (each footprint ray-traced alone), the provenance's ``labels`` set to ``labels_info``.

    ignore: ``ignore(frame) -> (rows, cols) uint8`` cells left out of every score, or None for none.
    """
    g = seq.geometry
    scanner = surface_scanner(g)
    has_clouds = "clouds" in seq.meta["arrays"]
    provenance = dict(seq.provenance, labels=labels_info)
    with SequenceWriter(seq.path, g, frame_rate_hz=seq.frame_rate_hz, has_truth=False, has_objects=True, has_surface=True,
                        has_ignore=ignore is not None, scan_angles=seq.scan_angles, store_clouds=has_clouds, sensor=seq.sensor,
                        provenance=provenance, object_classes=tuple(classes), overwrite=True) as w:
        for a in range(0, seq.frames, 256):
            win = seq.window(a, min(256, seq.frames - a))
            for j in range(len(win)):
                f = a + j
                extra = {} if ignore is None else {"ignore": ignore(f)}
                w.append(win.grids[j], float(win.times[j]), pose=win.poses[j], egomotion=win.egomotion[j],
                         objects=objects[f], surface=surface_labels(objects[f], win.poses[j], g, scanner),
                         scan=None if win.scans is None else win.scans[j], cloud=seq.cloud(f) if has_clouds else None, **extra)
