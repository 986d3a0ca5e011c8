"""CARMEN robot logs (plain, gzip or bz2): ``FLASER``/``RLASER`` and ``ROBOTLASER1`` lines.

``FLASER n r1..rn x y theta odom_x odom_y odom_theta ipc_timestamp hostname logger_timestamp``:
the scan (n beams spread over 180 degrees from -90 degrees, 1 degree apart for 180/181 beams,
0.5 degree for 360/361), the laser's pose ``x y theta`` (in the ``*-corrected`` logs the
SLAM-corrected pose, used as the reference pose) and the raw odometry pose.
``ROBOTLASER1 type start_angle fov resolution max_range accuracy remission_mode n r1..rn
m rem1..remm laser_x laser_y laser_theta robot_x robot_y robot_theta tv rv fwd side turn
ipc_timestamp hostname logger_timestamp`` carries its own angles and maximum range.

Readings at or beyond ``max_range_m`` (SICK scanners report 50, 80, 81.91 m for no return) and
zero readings are no return.
"""

from __future__ import annotations

from typing import Iterator

import numpy as np

from .base import Frame, Reader, SourceError, clean_scan, pose_matrix_se2


def open_text(path):
    """Open a text file, transparently gunzipping or bunzipping (by its magic bytes, not its name); a
    truncated or corrupt stream raises a one-line error naming the file and byte offset."""
    from .compressed import open_checked_text

    return open_checked_text(path)


def flaser_angles(n: int, fov_rad: float = np.pi) -> np.ndarray:
    """Beam angles (radians) of an n-beam FLASER scan over ``fov_rad`` centred on +x."""
    step = fov_rad / (n - 1) if n % 2 == 1 else fov_rad / n
    return -fov_rad / 2 + step * np.arange(n)


class CarmenReader(Reader):
    """Scans of one laser of a CARMEN log, with reference (``x y theta``) and odometry poses.

    laser: ``"front"`` (FLASER, ROBOTLASER1) or ``"rear"`` (RLASER).
    max_range_m: readings at or beyond this are no return (default 50 m, below the SICK's max-range codes).
    nominal_period_s: time step given to a frame whose stamp does not advance past the previous
        one's (the corrected logs are keyframes about 1 m apart, often with zero or rounded stamps).
    """

    name = "carmen"
    kind = "scan"
    has_poses = True
    has_odometry = True

    def __init__(self, path, *, laser: str = "front", max_range_m: float = 50.0, fov_rad: float = np.pi,
                 nominal_period_s: float = 1.0, max_frames: int | None = None):
        super().__init__(path, max_frames=max_frames)
        if laser not in ("front", "rear"):
            raise ValueError(f"laser must be 'front' or 'rear'; got {laser!r}")
        if not self.path.is_file():
            raise SourceError(f"{self.path}: no such CARMEN log")
        self.tags = ("FLASER", "ROBOTLASER1") if laser == "front" else ("RLASER",)
        self.laser = laser
        self.max_range_m = float(max_range_m)
        self.fov_rad = float(fov_rad)
        if not nominal_period_s > 0:
            raise ValueError(f"nominal_period_s must be positive; got {nominal_period_s}")
        self.nominal_period_s = float(nominal_period_s)
        self.frame_rate_hz = 1.0 / self.nominal_period_s
        self._count: int | None = None

    def __len__(self) -> int:
        if self._count is None:  # one cheap pass: these logs are a few MB
            with open_text(self.path) as fh:
                self._count = sum(1 for line in fh if line.split(" ", 1)[0] in self.tags)
            if self._count == 0:
                raise SourceError(f"{self.path}: no {'/'.join(self.tags)} lines: not a CARMEN log with {self.laser} laser scans")
        return self._limit(self._count)

    def parse_line(self, fields: list[str], where: str):
        """(angles, ranges, max_range, laser pose (x, y, theta), odometry pose, time) of one scan line."""
        tag = fields[0]
        v = fields[1:]
        try:
            if tag == "ROBOTLASER1":
                start, fov, res, max_range = (float(x) for x in v[1:5])
                n = int(v[7])
                ranges = np.array(v[8 : 8 + n], dtype=np.float64)
                m = int(v[8 + n])
                rest = v[9 + n + m :]
                pose = tuple(float(x) for x in rest[0:3])
                odom = tuple(float(x) for x in rest[3:6])
                t = float(rest[11])
                angles = start + res * np.arange(n)
                cap = min(max_range, self.max_range_m) if max_range > 0 else self.max_range_m
            else:
                n = int(v[0])
                ranges = np.array(v[1 : 1 + n], dtype=np.float64)
                rest = v[1 + n :]
                pose = tuple(float(x) for x in rest[0:3])
                odom = tuple(float(x) for x in rest[3:6])
                t = float(rest[6])
                angles = flaser_angles(n, self.fov_rad)
                cap = self.max_range_m
        except (ValueError, IndexError):
            raise SourceError(f"{where}: malformed {tag} line (too few fields or a non-number)") from None
        if ranges.size != n or n < 2:
            raise SourceError(f"{where}: {tag} line says {n} readings but holds {ranges.size}")
        if not (np.all(np.isfinite(pose)) and np.all(np.isfinite(odom)) and np.isfinite(t)):
            raise SourceError(f"{where}: {tag} line has a non-finite pose or timestamp")
        # A reading at the maximum is the scanner's "no return" code.
        ranges = np.where(ranges >= cap, np.inf, ranges)
        return angles, ranges, cap, pose, odom, t

    def __iter__(self) -> Iterator[Frame]:
        i = 0
        last_t = -np.inf
        with open_text(self.path) as fh:
            for lineno, line in enumerate(fh, 1):
                tag = line.split(" ", 1)[0]
                if tag not in self.tags:
                    continue
                if self.max_frames is not None and i >= self.max_frames:
                    return
                where = f"{self.path}, line {lineno}"
                angles, ranges, cap, pose, odom, t = self.parse_line(line.split(), where)
                angles, ranges, nan = clean_scan(angles, ranges, cap, where)
                if not t > last_t:
                    # Many corrected logs store rounded (1.13486e+09) or zero stamps: where the stamp
                    # does not advance, the frame is placed one nominal period after the previous one.
                    t = last_t + self.nominal_period_s if np.isfinite(last_t) else 0.0
                last_t = t
                yield Frame(index=i, time_s=t, angles_rad=angles, ranges_m=ranges, max_range_m=cap,
                            pose=pose_matrix_se2(*pose), odometry=pose_matrix_se2(*odom), dropped_points=nan, source=where)
                i += 1

    def describe(self) -> dict:
        return {**super().describe(), "laser": self.laser, "max_range_m": self.max_range_m}
