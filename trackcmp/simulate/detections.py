"""KITTI-format 3D detections from a simulated drive: ground truth, noisy detector boxes, calibration, poses.

:func:`export_detections` reads a ``driving`` sequence made with raw clouds (``trackcmp simulate
driving --raw``: a moving, turning ego vehicle) and writes, in the KITTI tracking layout::

    OUT/calib/0000.txt        an ideal KITTI rig (below)
    OUT/label_02/0000.txt     ground truth: every Car / Pedestrian / Cyclist (a bus is a Truck) whose
                              centre projects into the image and that at least ``min_points`` lidar
                              points hit; the simulator's object id is the track id
    OUT/detections/0000.txt   the simulated detector's boxes, 18-field KITTI lines with a score
    OUT/poses/0000.txt        the true lidar poses T_world_lidar (KITTI format: 3x4 per line)

The sequence itself is the recording for KISS-ICP (``trackcmp track --odometry SEQ``): detection
frame k is cloud k.

Boxes are in the *levelled* lidar frame of each frame (the sequence's planar pose, z up, the
sensor ``sensor_height_m`` above the ground); the true poses are that frame's pose.  The clouds are
taken in the lidar's slightly rolled and pitched frame (the car body moves), as KISS-ICP sees them.

The detector (documented noise, all seeded):

* an object with at least ``min_points`` lidar points inside its box is detected with probability
  ``detect_probability`` (so an occluded object is missed, and a few visible ones too);
* centre noise: Gaussian, ``position_std_m`` along each ground axis (plus ``range_std_fraction``
  times the range), ``height_std_m`` vertically; heading ``yaw_std_rad``; each size multiplied by
  ``1 + N(0, size_std_fraction)``; half the boxes of a symmetric object (a car) have their heading
  flipped by pi (front and back look alike);
* false positives: ``false_positives_per_frame`` on average (Poisson), car boxes anywhere in the
  camera's view 4-14 m away (the simulator reports objects up to about 14 m from the ego);
* ``view="camera"`` keeps what the camera sees, as KITTI labels do; ``view="all"`` keeps the whole
  round (objects behind the camera get a placeholder 100 x 100 px image box and truncation 0), for
  longer tracks and more objects per frame;
* scores: true detections ``N(0.8, 0.1)``, false ones ``N(0.4, 0.15)``, clipped to [0, 1].

Calibration: the ideal KITTI rig -- camera x = -lidar y, camera y = -lidar z, camera z = lidar x,
the camera 0.27 m ahead of and 0.08 m below the lidar, no rectification, and KITTI's P2
(fx = fy = 721.5 px, principal point (609.6, 172.9), image 1242 x 375).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

IMAGE_SIZE = (1242, 375)  # width, height, pixels
P2 = np.array([[721.5377, 0.0, 609.5593, 44.85728], [0.0, 721.5377, 172.854, 0.2163791], [0.0, 0.0, 1.0, 0.002745884]])
TR_VELO_TO_CAM = np.array([[0.0, -1.0, 0.0, 0.0], [0.0, 0.0, -1.0, -0.08], [1.0, 0.0, 0.0, -0.27]])

# KITTI type and box height (metres) of each simulator class ("static" objects are parked cars).
KITTI_TYPE = {"car": "Car", "bus": "Truck", "cyclist": "Cyclist", "pedestrian": "Pedestrian", "static": "Car"}
HEIGHT_M = {"car": 1.5, "bus": 3.0, "cyclist": 1.7, "pedestrian": 1.75, "static": 1.5}
DETECTED_TYPES = ("Car", "Pedestrian", "Cyclist")
_PLACEHOLDER_BOX = (0.0, 0.0, 100.0, 100.0)  # image box of a box behind the camera (view="all"): 100 px, never in DontCare


@dataclass(frozen=True)
class DetectorNoise:
    """The simulated detector (see the module docstring); metres, radians."""

    detect_probability: float = 0.9
    min_points: int = 5
    position_std_m: float = 0.25
    range_std_fraction: float = 0.005
    height_std_m: float = 0.1
    yaw_std_rad: float = 0.08
    size_std_fraction: float = 0.05
    flip_probability: float = 0.1
    false_positives_per_frame: float = 0.3
    max_range_m: float = 40.0
    view: str = "camera"
    seed: int = 0

    def __post_init__(self):
        from ..errors import BadField

        if self.view not in ("camera", "all"):
            raise BadField("view", f"must be 'camera' or 'all'; got {self.view!r}")
        for name in ("detect_probability", "flip_probability"):
            if not 0 <= getattr(self, name) <= 1:
                raise BadField(name, f"must lie in [0, 1]; got {getattr(self, name)}")
        for name in ("position_std_m", "range_std_fraction", "height_std_m", "yaw_std_rad", "size_std_fraction", "false_positives_per_frame"):
            if not getattr(self, name) >= 0:
                raise BadField(name, f"must be >= 0; got {getattr(self, name)}")


def calib_text() -> str:
    """The ideal KITTI rig as a KITTI tracking calibration file."""
    row = lambda M: " ".join(f"{v:.12e}" for v in np.asarray(M).reshape(-1))  # noqa: E731
    return (
        f"P0: {row(P2)}\nP1: {row(P2)}\nP2: {row(P2)}\nP3: {row(P2)}\nR_rect {row(np.eye(3))}\n"
        f"Tr_velo_cam {row(TR_VELO_TO_CAM)}\nTr_imu_velo {row(np.hstack([np.eye(3), np.zeros((3, 1))]))}\n"
    )


def _image_boxes(boxes7: np.ndarray, calib) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(bbox (N, 4) clipped to the image, truncation level (N,) 0/1/2, centre in view (N,) bool)."""
    from baselines.boxes import bev_corners

    n = len(boxes7)
    if n == 0:
        return np.zeros((0, 4)), np.zeros(0), np.zeros(0, bool)
    c2 = bev_corners(boxes7)  # (N, 4, 2)
    z0 = boxes7[:, 2] - boxes7[:, 5] / 2
    z1 = boxes7[:, 2] + boxes7[:, 5] / 2
    corners = np.concatenate([np.dstack([c2, np.repeat(z0[:, None], 4, 1)]), np.dstack([c2, np.repeat(z1[:, None], 4, 1)])], axis=1)
    rect = calib.velo_points_to_rect(corners.reshape(-1, 3)).reshape(n, 8, 3)
    depth = np.maximum(rect[..., 2], 0.1)
    uv = np.einsum("ij,nkj->nki", P2, np.concatenate([rect, np.ones((n, 8, 1))], axis=-1))
    u, v = uv[..., 0] / depth, uv[..., 1] / depth
    full = np.stack([u.min(1), v.min(1), u.max(1), v.max(1)], axis=-1)
    W, H = IMAGE_SIZE
    clipped = np.stack([np.clip(full[:, 0], 0, W - 1), np.clip(full[:, 1], 0, H - 1), np.clip(full[:, 2], 0, W - 1), np.clip(full[:, 3], 0, H - 1)], -1)
    area = lambda b: np.clip(b[:, 2] - b[:, 0], 0, None) * np.clip(b[:, 3] - b[:, 1], 0, None)  # noqa: E731
    inside = area(clipped) / np.maximum(area(full), 1e-9)
    truncation = np.where(inside > 0.999, 0, np.where(inside > 0.5, 1, 2)).astype(float)
    centre = calib.velo_points_to_rect(boxes7[:, :3])
    cu = (P2[0, 0] * centre[:, 0] + P2[0, 2] * centre[:, 2] + P2[0, 3]) / np.maximum(centre[:, 2], 1e-6)
    in_view = (centre[:, 2] > 1.0) & (cu >= 0) & (cu < W) & np.all(rect[..., 2] > 0.1, axis=1)
    return clipped, truncation, in_view


def _points_in_boxes(cloud: np.ndarray, boxes7: np.ndarray, ground_z: float) -> np.ndarray:
    """Number of cloud points (levelled lidar frame) inside each box, ground returns left out."""
    if len(boxes7) == 0 or len(cloud) == 0:
        return np.zeros(len(boxes7), np.int64)
    pts = cloud[cloud[:, 2] > ground_z + 0.15, :3]
    out = np.zeros(len(boxes7), np.int64)
    for k, b in enumerate(boxes7):
        d = pts[:, :2] - b[:2]
        near = np.einsum("ij,ij->i", d, d) <= 0.25 * (b[3] ** 2 + b[4] ** 2) + 0.1
        if not near.any():
            continue
        c, s = np.cos(b[6]), np.sin(b[6])
        dx, dy = d[near, 0], d[near, 1]
        u, v = c * dx + s * dy, -s * dx + c * dy
        z = pts[near, 2]
        out[k] = int(np.sum((np.abs(u) <= b[3] / 2 + 0.1) & (np.abs(v) <= b[4] / 2 + 0.1) & (np.abs(z - b[2]) <= b[5] / 2 + 0.1)))
    return out


def _rows(frame, track_ids, types, boxes7, calib, bbox, truncated, occluded, scores):
    from trackcmp.readers.kitti_tracking import BOX_DTYPE, lidar_to_camera, observation_angle

    r = np.zeros(len(boxes7), BOX_DTYPE)
    if len(boxes7) == 0:
        return r
    cam = lidar_to_camera(boxes7, calib)
    r["frame"], r["track_id"], r["type"] = frame, track_ids, types
    r["truncated"], r["occluded"] = truncated, occluded
    r["alpha"] = observation_angle(cam[:, 0], cam[:, 2], cam[:, 3])
    r["bbox"] = bbox
    r["l"], r["w"], r["h"] = boxes7[:, 3], boxes7[:, 4], boxes7[:, 5]
    r["x"], r["y"], r["z"], r["ry"] = cam.T
    r["score"] = scores
    return r


def _label_line(r) -> str:
    b = r["bbox"]
    return (
        f"{int(r['frame'])} {int(r['track_id'])} {r['type']} {int(r['truncated'])} {int(r['occluded'])} {float(r['alpha']):.6f} "
        f"{b[0]:.2f} {b[1]:.2f} {b[2]:.2f} {b[3]:.2f} {float(r['h']):.4f} {float(r['w']):.4f} {float(r['l']):.4f} "
        f"{float(r['x']):.4f} {float(r['y']):.4f} {float(r['z']):.4f} {float(r['ry']):.6f}"
    )


def export_detections(sequence, out_dir, noise: DetectorNoise | None = None, *, overwrite: bool = False) -> dict:
    """Write the KITTI-format files of a simulated drive (see the module docstring); returns a summary dict.

    The output policy (:data:`trackcmp.outputs.DETECTIONS_EXPORT`): ``out_dir`` is never the sequence
    or inside it; its files are replaced only with ``overwrite`` and only in an earlier export's
    folder (its ``0000_export.json``); other files in ``calib/``, ``label_02/``... are left alone.
    All files are built aside and moved in only when complete."""
    from ..outputs import DETECTIONS_EXPORT, check_files_output, staged_files
    from ..sequence import Sequence

    noise = noise or DetectorNoise()
    seq = sequence if isinstance(sequence, Sequence) else Sequence(sequence)
    check_files_output(out_dir, DETECTIONS_EXPORT, inputs=[seq.path], overwrite=overwrite)
    if not seq.has_objects:
        raise ValueError(f"{seq.path} has no ground-truth objects: make it with `trackcmp simulate driving --raw`")
    if not hasattr(seq, "cloud_offsets"):
        raise ValueError(f"{seq.path} has no clouds: make it with `trackcmp simulate driving --raw`")
    with staged_files(out_dir, into_dirs=True, last="0000_export.json") as stage:
        return _export_into(stage, seq, noise, "0000")


def _export_into(out: Path, seq, noise: DetectorNoise, name: str) -> dict:
    from baselines.kitti3d import format_result_line
    from trackcmp.readers.kitti_tracking import read_calib

    from ..atomic import write_text
    from ..odometry import write_kitti

    calib_path = write_text(out / "calib" / f"{name}.txt", calib_text())
    calib = read_calib(calib_path)
    height = float(seq.meta.get("sensor", {}).get("sensor_height_m", 1.73))
    rng = np.random.default_rng(noise.seed)
    classes = np.array(seq.object_classes, dtype=object)
    labels, dets = [], []
    poses = np.zeros((seq.frames, 4, 4))
    n_true = n_fp = n_missed = 0
    for f in range(seq.frames):
        px, py, yaw = np.asarray(seq.poses[f], float)
        T = np.eye(4)
        T[:2, :2] = [[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]]
        T[:3, 3] = px, py, height
        poses[f] = T
        objs = seq.objects(f)
        names = classes[objs["cls"]] if len(objs) else np.zeros(0, object)
        h = np.array([HEIGHT_M[c] for c in names])
        dx, dy = objs["x"] - px, objs["y"] - py
        c, s = np.cos(yaw), np.sin(yaw)
        boxes = np.column_stack([c * dx + s * dy, -s * dx + c * dy, h / 2 - height, objs["length"], objs["width"], h, objs["yaw"] - yaw]) if len(objs) else np.zeros((0, 7))
        boxes[:, 6] = (boxes[:, 6] + np.pi) % (2 * np.pi) - np.pi
        rng_m = np.hypot(boxes[:, 0], boxes[:, 1])
        bbox, trunc, in_view = _image_boxes(boxes, calib)
        points = _points_in_boxes(np.asarray(seq.cloud(f)), boxes, -height)
        if noise.view == "all":
            # All round: boxes outside the camera's view get a placeholder image box, untruncated.
            bbox[~in_view] = _PLACEHOLDER_BOX
            trunc[~in_view] = 0
            in_view[:] = True
        seen = in_view & (points >= noise.min_points) & (rng_m <= noise.max_range_m)
        types = np.array([KITTI_TYPE[c] for c in names], dtype=object)
        occluded = np.where(points >= 30, 0, np.where(points >= 10, 1, 2))
        g = np.flatnonzero(seen)
        labels.append(_rows(f, objs["id"][g], types[g], boxes[g], calib, bbox[g], trunc[g], occluded[g], np.nan))
        # The detector.
        det = g[np.isin(types[g], DETECTED_TYPES) & (rng.random(len(g)) < noise.detect_probability)]
        n_missed += int(np.isin(types[g], DETECTED_TYPES).sum()) - len(det)
        b = boxes[det].copy()
        k = len(b)
        sigma = noise.position_std_m + noise.range_std_fraction * rng_m[det]
        b[:, 0] += rng.normal(0, 1, k) * sigma
        b[:, 1] += rng.normal(0, 1, k) * sigma
        b[:, 2] += rng.normal(0, noise.height_std_m, k)
        b[:, 3:6] *= 1 + rng.normal(0, noise.size_std_fraction, (k, 3))
        b[:, 6] += rng.normal(0, noise.yaw_std_rad, k) + np.pi * (rng.random(k) < noise.flip_probability) * (types[det] == "Car")
        b[:, 6] = (b[:, 6] + np.pi) % (2 * np.pi) - np.pi
        scores = np.clip(rng.normal(0.8, 0.1, k), 0, 1)
        n_true += k
        # False positives: car boxes in the camera's view.
        m = int(rng.poisson(noise.false_positives_per_frame))
        if m:
            r_fp = rng.uniform(4.0, min(noise.max_range_m, 14.0), m)
            a_fp = rng.uniform(-0.6, 0.6, m) if noise.view == "camera" else rng.uniform(-np.pi, np.pi, m)
            fp = np.column_stack([r_fp * np.cos(a_fp), r_fp * np.sin(a_fp), 0.75 - height + np.zeros(m), rng.uniform(3.8, 4.8, m),
                                  rng.uniform(1.6, 1.9, m), np.full(m, 1.5), rng.uniform(-np.pi, np.pi, m)])
            b = np.concatenate([b, fp])
            scores = np.concatenate([scores, np.clip(rng.normal(0.4, 0.15, m), 0, 1)])
            n_fp += m
        dbox, _, d_in_view = _image_boxes(b, calib)
        dbox[~d_in_view] = _PLACEHOLDER_BOX
        dtypes = np.concatenate([types[det], np.full(m, "Car", object)])
        dets.append(_rows(f, -1, dtypes, b, calib, dbox, -1, -1, scores))
    labels_all, dets_all = np.concatenate(labels), np.concatenate(dets)
    write_text(out / "label_02" / f"{name}.txt", "".join(_label_line(r) + "\n" for r in labels_all))
    write_text(out / "detections" / f"{name}.txt", "".join(format_result_line(r) + "\n" for r in dets_all))
    write_kitti(out / "poses" / f"{name}.txt", poses)
    summary = {
        "sequence": str(seq.path), "frames": seq.frames, "labels": len(labels_all),
        "labelled_objects": len(set(labels_all["track_id"].tolist())), "true_detections": n_true,
        "false_positives": n_fp, "missed": n_missed, "noise": asdict(noise),
    }
    import json

    write_text(out / f"{name}_export.json", json.dumps(summary, indent=1))
    return summary
