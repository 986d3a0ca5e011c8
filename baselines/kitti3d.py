"""3D box tracking of external detections, AB3DMOT-style (Weng et al., IROS 2020), in the lidar frame.

Each track is a ``filterpy`` Kalman filter on ``[x, y, z, yaw, l, w, h, vx, vy, vz]`` (box centre
and size in metres, yaw radians, velocity m/s) with a constant-velocity model for the centre and
constant yaw and size; the measurement is the detected box ``[x, y, z, yaw, l, w, h]``.  Per frame:
predict all tracks, associate detections by the Mahalanobis distance of the box centre (innovation
covariance of the filter, chi-square gate with 3 degrees of freedom; Hungarian or greedy), update
(a detected heading more than 90 degrees from the track's is flipped by 180 degrees first, since a
box's front and back look alike), start a track per unmatched detection, drop tracks unseen for
more than ``max_age`` frames.  Tracks with ``min_hits`` detections that were updated this frame are
reported, as in AB3DMOT.

Detections of each object type are tracked separately.  The KITTI files hold no ego poses, so
tracking is in the (moving) lidar frame, as AB3DMOT does in the camera frame; the process noise
absorbs the ego-motion.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from filterpy.kalman import KalmanFilter
from pydantic import BaseModel, ConfigDict, Field

from trackcmp.atomic import write_text
from trackcmp.readers.kitti_tracking import BOX_DTYPE, KittiCalib, boxes_to_lidar, lidar_to_camera, observation_angle

from .association import associate, gate_threshold, mahalanobis_sq


class Box3DConfig(BaseModel):
    """Parameters of :class:`Box3DTracker` (SI units)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    frame_period_s: float = Field(0.1, gt=0, description="seconds between frames (KITTI: 10 Hz)")
    min_score: float | None = Field(None, description="detections scoring below this are dropped (None keeps all)")
    gate_probability: float = Field(0.999, gt=0, lt=1)
    association: str = Field("hungarian", pattern="^(hungarian|greedy)$")
    min_hits: int = Field(3, ge=1)
    max_age: int = Field(2, ge=0)
    accel_std: float = Field(8.0, gt=0, description="white-noise acceleration of the relative motion, m/s^2")
    yaw_rate_std: float = Field(0.5, gt=0, description="random-walk yaw rate, rad/s")
    position_std: float = Field(0.3, gt=0, description="detected centre std, metres")
    yaw_std: float = Field(0.3, gt=0, description="detected heading std, radians")
    size_std: float = Field(0.15, gt=0, description="detected l/w/h std, metres")
    initial_speed_std: float = Field(10.0, gt=0, description="std of a new track's unknown velocity, m/s")


def _wrap(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


class Box3DTracker:
    """AB3DMOT-style tracker of lidar-frame boxes (N, 7) ``x y z l w h yaw``."""

    def __init__(self, config: Box3DConfig | None = None):
        self.config = config or Box3DConfig()
        c = self.config
        dt = c.frame_period_s
        F = np.eye(10)
        F[0, 7] = F[1, 8] = F[2, 9] = dt
        Q = np.zeros((10, 10))
        q = c.accel_std**2
        for p, v in ((0, 7), (1, 8), (2, 9)):
            Q[p, p], Q[p, v], Q[v, p], Q[v, v] = q * dt**4 / 4, q * dt**3 / 2, q * dt**3 / 2, q * dt**2
        Q[3, 3] = (c.yaw_rate_std * dt) ** 2
        Q[4:7, 4:7] = np.eye(3) * (0.01 * dt) ** 2  # sizes are constant; a trace of noise keeps P well-posed
        H = np.zeros((7, 10))
        H[np.arange(7), np.arange(7)] = 1
        R = np.diag([c.position_std**2] * 3 + [c.yaw_std**2] + [c.size_std**2] * 3)
        self.F, self.Q, self.H, self.R = F, Q, H, R
        self.gate = gate_threshold(c.gate_probability, 3)
        self.filters: list[KalmanFilter] = []
        self.ids: list[int] = []
        self.hits: list[int] = []
        self.since_update: list[int] = []
        self._next_id = 1

    @staticmethod
    def _measurement(box: np.ndarray) -> np.ndarray:
        """(7,) x y z l w h yaw -> measurement order x y z yaw l w h."""
        return np.array([box[0], box[1], box[2], box[6], box[3], box[4], box[5]])

    def _new_track(self, box: np.ndarray) -> None:
        c = self.config
        kf = KalmanFilter(dim_x=10, dim_z=7)
        kf.F, kf.Q, kf.H, kf.R = self.F, self.Q, self.H, self.R
        kf.x = np.zeros((10, 1))
        kf.x[:7, 0] = self._measurement(box)
        kf.P = np.diag(list(np.diag(self.R)) + [c.initial_speed_std**2] * 3)
        self.filters.append(kf)
        self.ids.append(self._next_id)
        self._next_id += 1
        self.hits.append(1)
        self.since_update.append(0)

    def step(self, boxes: np.ndarray) -> list[tuple[int, np.ndarray, int]]:
        """One frame of lidar boxes (M, 7); returns reported tracks as (track id, box (7,), detection index)."""
        boxes = np.asarray(boxes, float).reshape(-1, 7)
        for kf in self.filters:
            kf.predict()
            kf.x[3, 0] = _wrap(kf.x[3, 0])
        n = len(self.filters)
        if n and len(boxes):
            pred = np.array([kf.x[:3, 0] for kf in self.filters])
            S = np.array([kf.P[:3, :3] + self.R[:3, :3] for kf in self.filters])
            a = associate(mahalanobis_sq(pred, S, boxes[:, :3]), self.gate, self.config.association)
            matches, unmatched = a.matches, a.unmatched_detections
        else:
            matches, unmatched = np.zeros((0, 2), np.int64), np.arange(len(boxes))
        matched_det = {}
        for i, j in matches:
            kf = self.filters[i]
            z = self._measurement(boxes[j])
            # Front and back of a box look alike: take the heading nearest the track's.
            d = _wrap(z[3] - kf.x[3, 0])
            if abs(d) > np.pi / 2:
                d = _wrap(d + np.pi)
            z[3] = kf.x[3, 0] + d
            kf.update(z.reshape(7, 1))
            kf.x[3, 0] = _wrap(kf.x[3, 0])
            self.hits[i] += 1
            self.since_update[i] = 0
            matched_det[int(i)] = int(j)
        for i in range(n):
            if i not in matched_det:
                self.since_update[i] += 1
        first_new = len(self.filters)
        for j in unmatched:
            self._new_track(boxes[j])
        out = []
        for i, kf in enumerate(self.filters):
            det = matched_det.get(i, int(unmatched[i - first_new]) if i >= first_new else -1)
            if self.since_update[i] == 0 and self.hits[i] >= self.config.min_hits:
                x = kf.x[:, 0]
                out.append((self.ids[i], np.array([x[0], x[1], x[2], x[4], x[5], x[6], x[3]]), det))
        keep = [s <= self.config.max_age for s in self.since_update]
        self.filters = [f for f, k in zip(self.filters, keep) if k]
        self.ids = [v for v, k in zip(self.ids, keep) if k]
        self.hits = [v for v, k in zip(self.hits, keep) if k]
        self.since_update = [v for v, k in zip(self.since_update, keep) if k]
        return out


def track_detections(detections: np.ndarray, calib: KittiCalib, config: Box3DConfig | None = None, types=None) -> np.ndarray:
    """Track KITTI detections (BOX_DTYPE) of every type (or ``types``); results as BOX_DTYPE rows.

    Result rows carry the track id, the filtered box (back in rectified camera coordinates), the
    detection's 2D box and score; ids are unique across types.
    """
    config = config or Box3DConfig()
    dets = detections
    if config.min_score is not None:
        dets = dets[dets["score"] >= config.min_score]
    if types is not None:
        dets = dets[np.isin(dets["type"], list(types))]
    rows = []
    next_id = 1
    last = int(dets["frame"].max(initial=-1))
    for obj_type in sorted(set(dets["type"].tolist())):
        d = dets[dets["type"] == obj_type]
        boxes = boxes_to_lidar(d, calib)
        tracker = Box3DTracker(config)
        tracker._next_id = next_id
        for f in range(last + 1):
            sel = np.flatnonzero(d["frame"] == f)
            for track_id, box, j in tracker.step(boxes[sel]):
                cam = lidar_to_camera(box[None], calib)[0]
                src = d[sel[j]]
                r = np.zeros((), BOX_DTYPE)
                r["frame"], r["track_id"], r["type"] = f, track_id, obj_type
                r["truncated"], r["occluded"] = -1, -1
                r["alpha"] = observation_angle(cam[0], cam[2], cam[3])
                r["bbox"] = src["bbox"]
                r["h"], r["w"], r["l"] = box[5], box[4], box[3]
                r["x"], r["y"], r["z"], r["ry"] = cam
                r["score"] = src["score"]
                rows.append(r)
        next_id = tracker._next_id
    out = np.array(rows, BOX_DTYPE) if rows else np.zeros(0, BOX_DTYPE)
    return out[np.lexsort((out["track_id"], out["frame"]))] if len(out) else out


def format_result_line(r) -> str:
    """One KITTI tracking result line: frame id type truncated occluded alpha bbox(4) h w l x y z ry score."""
    b = r["bbox"]
    return (
        f"{int(r['frame'])} {int(r['track_id'])} {r['type']} {int(r['truncated'])} {int(r['occluded'])} {float(r['alpha']):.6f} "
        f"{b[0]:.4f} {b[1]:.4f} {b[2]:.4f} {b[3]:.4f} {float(r['h']):.6f} {float(r['w']):.6f} {float(r['l']):.6f} "
        f"{float(r['x']):.6f} {float(r['y']):.6f} {float(r['z']):.6f} {float(r['ry']):.6f} {float(r['score']):.6f}"
    )


def write_results(path, results: np.ndarray) -> Path:
    """Write results in the KITTI tracking format, atomically (temp file, then rename)."""
    return write_text(path, "".join(format_result_line(r) + "\n" for r in results))
