"""A trackcmp sequence (``NAME.tcseq``) that stores its raw data, read back as a recording.

This is how the simulator's output goes through the same path as real data: the stored 3D clouds
(``Sequence.cloud(f)``, e.g. from ``trackcmp simulate driving --raw``) or 2D scans are the frames,
and the sequence's poses (the simulator's true poses) are the reference poses.
"""

from __future__ import annotations

from pathlib import Path
from typing import Iterator

import numpy as np

from .base import Frame, Reader, SourceError, clean_scan, finite_cloud, pose_matrix_se2


def is_sequence(path: Path) -> bool:
    return Path(path).is_dir() and (Path(path) / "meta.json").is_file()


class SequenceReader(Reader):
    """Frames of a stored sequence: its clouds if it has them, else its scans.

    max_range_m: cap for scans (default the sensor's ``max_range_m`` in the sequence's metadata, else 50 m).
    """

    name = "sequence"
    has_poses = True

    def __init__(self, path, *, max_range_m: float | None = None, max_frames: int | None = None):
        super().__init__(path, max_frames=max_frames)
        from ..sequence import Sequence

        self.seq = Sequence(self.path)
        if "clouds" in self.seq._arrays:
            self.kind = "cloud"
        elif self.seq.scans is not None:
            self.kind = "scan"
        else:
            raise SourceError(f"{self.path}: this sequence stores no raw clouds or scans (write it with --raw)")
        self.max_range_m = float(max_range_m or self.seq.sensor.get("max_range_m", 50.0))
        self.frame_rate_hz = self.seq.frame_rate_hz
        # The simulator's lidar rolls and pitches with the car body and its clouds are in that tilted
        # frame; it stores the (roll, pitch) per frame so the reference is the lidar's true 6-DoF pose.
        self.tilt = None
        tilt_file = self.path / "lidar_tilt.npy"
        if self.kind == "cloud" and tilt_file.is_file():
            tilt = np.load(tilt_file)
            if tilt.shape != (len(self.seq), 2) or not np.all(np.isfinite(tilt)):
                raise SourceError(f"{tilt_file}: expected ({len(self.seq)}, 2) finite roll, pitch; got {tilt.shape}")
            self.tilt = tilt
            from ..simulate.sensor import tilt_rotation

            self._tilt_rotation = tilt_rotation

    @property
    def sensor_height_m(self) -> float | None:
        h = self.seq.sensor.get("sensor_height_m", self.seq.sensor.get("height_m"))
        return None if h is None else float(h)

    def __len__(self) -> int:
        return self._limit(len(self.seq))

    def __getitem__(self, i: int) -> Frame:
        i = self._frame_index(i)
        where = f"{self.path} frame {i}"
        pose = pose_matrix_se2(*self.seq.poses[i])
        if self.tilt is not None:
            pose[:3, :3] = pose[:3, :3] @ self._tilt_rotation(*self.tilt[i])
        t = float(self.seq.times[i])
        if self.kind == "cloud":
            cloud, dropped, _ = finite_cloud(self.seq.cloud(i), where)
            return Frame(index=i, time_s=t, points=cloud, pose=pose, dropped_points=dropped, source=where)
        angles, ranges, nan = clean_scan(self.seq.scan_angles, np.asarray(self.seq.scans[i]), self.max_range_m, where)
        return Frame(index=i, time_s=t, angles_rad=angles, ranges_m=ranges, max_range_m=self.max_range_m,
                     pose=pose, dropped_points=nan, source=where)

    def __iter__(self) -> Iterator[Frame]:
        for i in range(len(self)):
            yield self[i]

    def describe(self) -> dict:
        return {**super().describe(), "frames": len(self.seq), "sequence_provenance": self.seq.provenance}
