"""What every reader yields: one :class:`Frame` at a time, behind the :class:`Reader` interface.

A frame is either a 3D point cloud or a 2D laser scan, in the sensor frame (x forward, y left,
z up), with its timestamp and, where the recording has them, a reference pose and an odometry pose.
Readers stream: a long recording is never loaded whole, and a bad frame raises
:class:`SourceError` *when it is reached*, so everything yielded before it stays usable.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import numpy as np

from ..errors import UserError


class SourceError(UserError):
    """A recording (or one of its frames) that cannot be read: truncated, malformed, empty, ..."""


@dataclass
class Frame:
    """One sensor reading.

    index: position in the recording (0-based, counting every frame the reader yielded).
    time_s: timestamp, seconds (the recording's clock; only differences matter).
    points: (P, 4) float32 x y z intensity, metres, sensor frame, all finite -- a 3D cloud; or None.
    point_times_s: (P,) float64 per-point capture times, seconds (any origin; used to deskew), or None.
    angles_rad, ranges_m, max_range_m: a 2D scan, one angle (radians, CCW from +x) and range (metres)
        per beam; ``inf`` = no return.  None for clouds.
    pose: (4, 4) reference pose T_w_sensor from the recording (e.g. ground truth, SLAM-corrected), or None.
    odometry: (4, 4) the recording's own odometry pose of the sensor (e.g. wheel odometry), or None.
    dropped_points: non-finite points (NaN) removed from this frame's cloud or scan.
    source: the file or message this frame came from (for error messages).
    """

    index: int
    time_s: float
    points: np.ndarray | None = None
    point_times_s: np.ndarray | None = None
    angles_rad: np.ndarray | None = None
    ranges_m: np.ndarray | None = None
    max_range_m: float | None = None
    pose: np.ndarray | None = None
    odometry: np.ndarray | None = None
    dropped_points: int = 0
    source: str = ""

    @property
    def kind(self) -> str:
        """``"cloud"`` or ``"scan"``."""
        return "cloud" if self.points is not None else "scan"

    def returns(self) -> np.ndarray:
        """The frame's returns as an (N, 3) float64 cloud, metres: a scan becomes a planar cloud (z = 0)."""
        if self.points is not None:
            return self.points[:, :3].astype(np.float64)
        hit = np.isfinite(self.ranges_m) & (self.ranges_m <= self.max_range_m) & (self.ranges_m > 0)
        r, a = self.ranges_m[hit].astype(np.float64), self.angles_rad[hit].astype(np.float64)
        return np.stack([r * np.cos(a), r * np.sin(a), np.zeros_like(r)], axis=1)


def finite_cloud(points: np.ndarray, where: str) -> tuple[np.ndarray, int, np.ndarray]:
    """Drop points with a NaN/inf coordinate; raise when none is left.

    Returns (cloud (P, 4) float32, number dropped, mask of kept points).
    """
    pts = np.asarray(points)
    if pts.ndim != 2 or pts.shape[1] < 3:
        raise SourceError(f"{where}: points must have shape (P, 3) or (P, 4); got {pts.shape}")
    if pts.shape[0] == 0:
        raise SourceError(f"{where}: the point cloud is empty (no points)")
    keep = np.all(np.isfinite(pts[:, :3]), axis=1)
    dropped = int(pts.shape[0] - keep.sum())
    if dropped == pts.shape[0]:
        raise SourceError(f"{where}: all {dropped} points are NaN or infinite; nothing to use")
    out = np.zeros((int(keep.sum()), 4), np.float32)
    out[:, : min(4, pts.shape[1])] = pts[keep, :4]
    if pts.shape[1] >= 4:
        out[:, 3] = np.nan_to_num(out[:, 3], nan=0.0, posinf=0.0, neginf=0.0)
    return out, dropped, keep


def clean_scan(angles, ranges, max_range_m: float, where: str, *, min_range_m: float = 0.0):
    """Normalise a 2D scan: NaN, zero, negative, below-minimum and beyond-maximum ranges become ``inf``
    (no return).  Raise when no beam has a return.

    Returns (angles float64, ranges float64, number of NaN ranges).
    """
    angles = np.asarray(angles, dtype=np.float64)
    ranges = np.asarray(ranges, dtype=np.float64).copy()
    if angles.shape != ranges.shape or angles.ndim != 1:
        raise SourceError(f"{where}: {angles.size} beam angles but {ranges.size} ranges")
    if angles.size == 0:
        raise SourceError(f"{where}: the scan has no beams")
    if not (np.isfinite(max_range_m) and max_range_m > 0):
        raise SourceError(f"{where}: max_range must be a positive number of metres; got {max_range_m}")
    nan = int(np.isnan(ranges).sum())
    bad = ~np.isfinite(ranges) | (ranges <= max(min_range_m, 0.0)) | (ranges > max_range_m)
    ranges[bad] = np.inf
    if not np.isfinite(ranges).any():
        raise SourceError(f"{where}: the scan has no returns (all {ranges.size} beams empty, NaN or beyond {max_range_m:g} m)")
    return angles, ranges, nan


def pose_matrix_se2(x: float, y: float, yaw: float) -> np.ndarray:
    """4x4 SE(3) matrix of a planar pose (metres, radians)."""
    T = np.eye(4)
    c, s = np.cos(yaw), np.sin(yaw)
    T[:2, :2] = [[c, -s], [s, c]]
    T[0, 3], T[1, 3] = x, y
    return T


class Reader:
    """Base of all readers: iterate to stream frames; ``len()`` where the count is known up front.

    Subclasses set ``name`` (what the provenance records), ``kind`` ("cloud" or "scan"),
    ``has_poses`` (frames carry a reference pose) and ``has_odometry``, and implement
    :meth:`__iter__`.  Folder readers also support ``reader[i]``.
    max_frames: stop after this many frames (None = all).
    """

    name = "reader"
    kind = "cloud"
    has_poses = False
    has_odometry = False
    has_point_times = False

    def __init__(self, path, *, max_frames: int | None = None):
        self.path = Path(path)
        if max_frames is not None and max_frames < 1:
            raise ValueError(f"max_frames must be at least 1; got {max_frames}")
        self.max_frames = max_frames

    def __iter__(self) -> Iterator[Frame]:  # pragma: no cover - abstract
        raise NotImplementedError

    def __len__(self) -> int:  # pragma: no cover - abstract
        raise TypeError(f"{type(self).__name__} does not know its length before reading")

    def _limit(self, n: int) -> int:
        return n if self.max_frames is None else min(n, self.max_frames)

    def _frame_index(self, i: int) -> int:
        """``i`` as a frame index in 0..len-1 (negative counts from the end, as for a list); IndexError outside."""
        n = len(self)
        if not -n <= i < n:
            raise IndexError(f"frame {i} outside 0..{n - 1}")
        return i % n

    def describe(self) -> dict:
        """What the provenance records about this source."""
        return {"path": str(self.path), "reader": self.name, "kind": self.kind}
