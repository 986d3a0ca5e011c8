"""KITTI Velodyne scans: a folder of ``*.bin`` files (float32 x y z reflectance, 16 bytes a point).

Layouts accepted: ``DIR/*.bin`` or ``DIR/velodyne/*.bin`` (odometry ``sequences/NN`` and raw
``velodyne_points/data``).  Optional, looked for in DIR and its parent:

* ``poses.txt`` or ``../poses/NN.txt`` -- KITTI 3x4 rows (12 numbers a line), one per scan.  KITTI's
  odometry poses are those of the left camera; with a calibration holding ``Tr`` (odometry
  ``calib.txt``) or ``R``/``T`` (raw ``calib_velo_to_cam.txt``) they are carried into the Velodyne
  frame, ``T_velo = inv(Tr) @ T_cam @ Tr``, as kiss-icp does.  Without a calibration they are taken
  as Velodyne poses.
* ``times.txt`` -- one timestamp a line, seconds (raw ``timestamps.txt`` with dates is read too).
"""

from __future__ import annotations

import datetime as _dt
from pathlib import Path
from typing import Iterator

import numpy as np

from .base import Frame, Reader, SourceError, finite_cloud

POINT_BYTES = 16


def read_bin(path) -> np.ndarray:
    """One KITTI ``.bin`` scan as (P, 4) float32 (may hold NaN); a size not a multiple of 16 bytes is an error."""
    path = Path(path)
    size = path.stat().st_size
    if size % POINT_BYTES:
        raise SourceError(
            f"{path}: truncated KITTI scan: {size} bytes is not a whole number of 16-byte points "
            f"(x y z reflectance float32); {size % POINT_BYTES} stray bytes at the end"
        )
    return np.fromfile(path, dtype="<f4").reshape(-1, 4)


def read_times(path, n: int | None = None) -> np.ndarray:
    """Timestamps, seconds: one number per line, or KITTI raw ``YYYY-MM-DD HH:MM:SS.fffffffff`` lines."""
    path = Path(path)
    lines = [ln.strip() for ln in path.read_text().splitlines() if ln.strip()]
    try:
        times = np.array([float(ln) for ln in lines])
    except ValueError:
        try:
            times = np.array([_parse_datetime(ln) for ln in lines])
        except ValueError as e:
            raise SourceError(f"{path}: timestamps must be seconds or 'YYYY-MM-DD HH:MM:SS.f' lines ({e})") from None
    if n is not None and len(times) < n:
        raise SourceError(f"{path}: {len(times)} timestamps for {n} frames")
    if len(times) > 1 and np.any(np.diff(times) <= 0):
        i = int(np.flatnonzero(np.diff(times) <= 0)[0])
        raise SourceError(f"{path}: timestamps must increase; line {i + 2} ({times[i + 1]}) is not after line {i + 1} ({times[i]})")
    return times


def _parse_datetime(s: str) -> float:
    day, clock = s.split()
    hms, _, frac = clock.partition(".")
    base = _dt.datetime.strptime(f"{day} {hms}", "%Y-%m-%d %H:%M:%S").replace(tzinfo=_dt.timezone.utc)
    return base.timestamp() + (float("0." + frac) if frac else 0.0)


def read_kitti_poses(path) -> np.ndarray:
    """KITTI pose file: N lines of 12 numbers (row-major 3x4 [R | t]) -> (N, 4, 4)."""
    path = Path(path)
    rows = []
    for k, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip():
            continue
        try:
            vals = [float(v) for v in line.split()]
        except ValueError:
            raise SourceError(f"{path}, line {k}: a KITTI pose line must hold 12 numbers") from None
        if len(vals) != 12:
            raise SourceError(f"{path}, line {k}: a KITTI pose line holds 12 numbers (3x4 matrix); got {len(vals)}")
        rows.append(vals)
    if not rows:
        raise SourceError(f"{path}: no poses")
    poses = np.tile(np.eye(4), (len(rows), 1, 1))
    poses[:, :3, :4] = np.asarray(rows).reshape(-1, 3, 4)
    if not np.all(np.isfinite(poses)):
        raise SourceError(f"{path}: poses hold NaN or infinite values")
    return poses


def read_calibration(path) -> dict[str, np.ndarray]:
    """``key: v1 v2 ...`` lines (KITTI calib files) -> {key: array}; non-numeric lines are skipped."""
    out = {}
    for line in Path(path).read_text().splitlines():
        key, sep, rest = line.partition(":")
        if not sep:
            key, _, rest = line.partition(" ")
        try:
            out[key.strip()] = np.array([float(v) for v in rest.split()])
        except ValueError:
            continue
    return out


def velo_to_cam(calib: dict[str, np.ndarray]) -> np.ndarray | None:
    """4x4 Velodyne -> camera transform from a calibration dict (``Tr``/``Tr_velo_to_cam`` or ``R`` + ``T``)."""
    T = np.eye(4)
    for key in ("Tr", "Tr_velo_to_cam", "Tr_velo_cam"):
        if key in calib and calib[key].size == 12:
            T[:3, :4] = calib[key].reshape(3, 4)
            return T
    if "R" in calib and "T" in calib and calib["R"].size == 9 and calib["T"].size == 3:
        T[:3, :3] = calib["R"].reshape(3, 3)
        T[:3, 3] = calib["T"]
        return T
    return None


class KittiBinReader(Reader):
    """KITTI Velodyne ``.bin`` folder, with optional poses, times and calibration (see the module doc).

    frame_rate_hz: used for timestamps when there is no times file (KITTI records at 10 Hz).
    poses_path, times_path, calib_path: override the files found automatically.
    """

    name = "kitti-bin"
    kind = "cloud"

    def __init__(self, path, *, frame_rate_hz: float = 10.0, poses_path=None, times_path=None, calib_path=None,
                 max_frames: int | None = None):
        super().__init__(path, max_frames=max_frames)
        root = self.path
        if not root.is_dir():
            raise SourceError(f"{root}: not a folder of KITTI .bin scans")
        scan_dir = root
        if not any(root.glob("*.bin")):
            for sub in ("velodyne", "velodyne_points/data", "data"):
                if any((root / sub).glob("*.bin")):
                    scan_dir = root / sub
                    break
        self.files = sorted(scan_dir.glob("*.bin"))
        if not self.files:
            raise SourceError(f"{root}: no *.bin scans here or in velodyne/")
        if not frame_rate_hz > 0:
            raise ValueError(f"frame_rate_hz must be positive; got {frame_rate_hz}")
        self.frame_rate_hz = float(frame_rate_hz)
        here = [root, scan_dir.parent, root.parent]

        def find(*names):
            for d in here:
                for n in names:
                    if (d / n).is_file():
                        return d / n
            return None

        self.times_path = Path(times_path) if times_path else find("times.txt", "timestamps.txt")
        self.calib_path = Path(calib_path) if calib_path else find("calib.txt", "calib_velo_to_cam.txt")
        self.poses_path = Path(poses_path) if poses_path else (find("poses.txt") or (root.parent.parent / "poses" / f"{root.name}.txt"))
        if self.poses_path is not None and not self.poses_path.is_file():
            if poses_path:
                raise SourceError(f"{self.poses_path}: no such pose file")
            self.poses_path = None
        self.times = read_times(self.times_path, len(self.files)) if self.times_path else None
        self.Tr = velo_to_cam(read_calibration(self.calib_path)) if self.calib_path else None
        self.poses = None
        if self.poses_path is not None:
            poses = read_kitti_poses(self.poses_path)
            if len(poses) < len(self.files):
                raise SourceError(f"{self.poses_path}: {len(poses)} poses for {len(self.files)} scans")
            if self.Tr is not None:
                poses = np.linalg.inv(self.Tr) @ poses @ self.Tr
            # Relative to the first scan, so the world frame is the first sensor frame as elsewhere.
            self.poses = np.linalg.inv(poses[0]) @ poses
        self.has_poses = self.poses is not None

    def __len__(self) -> int:
        return self._limit(len(self.files))

    def __getitem__(self, i: int) -> Frame:
        i = self._frame_index(i)
        f = self.files[i]
        cloud, dropped, _ = finite_cloud(read_bin(f), str(f))
        t = float(self.times[i]) if self.times is not None else i / self.frame_rate_hz
        return Frame(index=i, time_s=t, points=cloud, pose=None if self.poses is None else self.poses[i].copy(),
                     dropped_points=dropped, source=str(f))

    def __iter__(self) -> Iterator[Frame]:
        for i in range(len(self)):
            yield self[i]

    def describe(self) -> dict:
        return {
            **super().describe(),
            "files": len(self.files),
            "poses": str(self.poses_path) if self.poses_path else None,
            "times": str(self.times_path) if self.times_path else None,
            "calibration": str(self.calib_path) if self.calib_path else None,
        }
