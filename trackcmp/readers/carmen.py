"""CARMEN robot logs (plain, gzip or bz2): ``FLASER``/``RLASER`` and ``ROBOTLASER1`` lines.

``FLASER n r1..rn x y theta odom_x odom_y odom_theta ipc_timestamp hostname logger_timestamp``:
the scan (n beams spread over 180 degrees from -90 degrees, 1 degree apart for 180/181 beams,
0.5 degree for 360/361), the laser's pose ``x y theta`` (in the ``*-corrected`` logs the
SLAM-corrected pose, used as the reference pose) and the raw odometry pose.
``ROBOTLASER1 type start_angle fov resolution max_range accuracy remission_mode n r1..rn
m rem1..remm laser_x laser_y laser_theta robot_x robot_y robot_theta tv rv fwd side turn
ipc_timestamp hostname logger_timestamp`` carries its own angles and maximum range.

``ODOM x y theta tv rv accel ipc_timestamp hostname logger_timestamp``: the robot's wheel odometry.

Which pose stream is which (``poses``; ``--carmen-log raw|corrected`` tells it): a log is *corrected*
when its name says ``corrected``; else *raw* when it has ``ODOM`` lines (the wheels come from them
whenever there are any); else (no ``ODOM`` lines) corrected when its first 50 laser lines' pose and
odometry fields agree, raw when they do not.  (That the fields agree is no sign of a corrected log
where there are ODOM lines: the raw ``intel.clf`` writes its odometry into both.)  In a corrected log
the laser pose is the SLAM-corrected reference, and there is no wheel odometry (the odometry fields
repeat the corrected pose; the ODOM lines of these logs are not trusted either).  In a *raw* log the laser pose is the odometry pose of the laser (the robot's
odometry composed with the laser mount): it is the odometry stream, there is no reference; where the
log has ODOM lines, the odometry at each scan is interpolated from them at the scan's stamp and
composed with ``robot_frontlaser_offset`` (metres forward); outside their span (or without them) the
laser line's pose is used.

Readings at or beyond ``max_range_m`` (SICK scanners report 50, 80, 81.91 m for no return) and
zero readings are no return.
"""

from __future__ import annotations

from typing import Iterator

import numpy as np

from .base import Frame, Reader, SourceError, clean_scan, pose_matrix_se2
from .compressed import DamagedSource


#: A scan whose stamp does not advance, in a log with a running clock, is placed this long after the previous one (s).
CLOCK_TIE_S = 0.001


def open_text(path):
    """Open a text file, transparently gunzipping or bunzipping (by its magic bytes, not its name); a
    truncated or corrupt stream raises a one-line error naming the file and byte offset."""
    from .compressed import open_checked_text

    return open_checked_text(path)


def read_odom_lines(path) -> tuple[np.ndarray, np.ndarray]:
    """A CARMEN log's ``ODOM`` lines: (times (N,) s, poses (N, 3) x m, y m, theta rad), in file order.

    In a truncated or corrupt log, the lines before the damage (reading its scans reports the damage).
    """
    times, poses = [], []
    try:
        with open_text(path) as fh:
            for lineno, line in enumerate(fh, 1):
                if not line.startswith("ODOM "):
                    continue
                v = line.split()
                try:
                    x, y, th = float(v[1]), float(v[2]), float(v[3])
                    t = float(v[7])
                except (ValueError, IndexError):
                    raise SourceError(f"{path}, line {lineno}: malformed ODOM line (ODOM x y theta tv rv accel timestamp host logger_timestamp)") from None
                if not np.all(np.isfinite([x, y, th, t])):
                    raise SourceError(f"{path}, line {lineno}: ODOM line has a non-finite value")
                times.append(t)
                poses.append((x, y, th))
    except DamagedSource:
        pass
    return np.asarray(times, float), np.asarray(poses, float).reshape(-1, 3)


def interpolate_se2(times, poses, t: float) -> np.ndarray | None:
    """Pose (x, y, theta) at ``t`` interpolated between stamped (N, 3) poses (theta on the circle); None outside."""
    if len(times) == 0 or t < times[0] or t > times[-1]:
        return None
    j = int(np.searchsorted(times, t))
    if j == 0 or times[j] == t:
        return poses[j].copy()
    a, b = times[j - 1], times[j]
    u = (t - a) / (b - a) if b > a else 0.0
    p, q = poses[j - 1], poses[j]
    dth = np.angle(np.exp(1j * (q[2] - p[2])))
    return np.array([p[0] + u * (q[0] - p[0]), p[1] + u * (q[1] - p[1]), np.angle(np.exp(1j * (p[2] + u * dth)))])


def flaser_angles(n: int, fov_rad: float = np.pi) -> np.ndarray:
    """Beam angles (radians) of an n-beam FLASER scan over ``fov_rad`` centred on +x (a scan of one
    beam looks straight ahead; one of none, a scanner that returned nothing, has no angles)."""
    if n < 2:
        return np.zeros(max(n, 0))
    step = fov_rad / (n - 1) if n % 2 == 1 else fov_rad / n
    return -fov_rad / 2 + step * np.arange(n)


class CarmenReader(Reader):
    """Scans of one laser of a CARMEN log, with reference (``x y theta``) and odometry poses.

    laser: ``"front"`` (FLASER, ROBOTLASER1) or ``"rear"`` (RLASER).
    max_range_m: readings at or beyond this are no return (default 50 m, below the SICK's max-range codes).
    nominal_period_s: time step given to a frame whose stamp does not advance past the previous
        one's (the corrected logs are keyframes about 1 m apart, often with zero or rounded stamps).
    poses: what the laser lines' pose is: "reference" (a corrected log), "odometry" (a raw log) or
        "auto" (decided as the module docstring says).
    """

    name = "carmen"
    kind = "scan"
    has_poses = True
    has_odometry = False

    def __init__(self, path, *, laser: str = "front", max_range_m: float = 50.0, fov_rad: float = np.pi,
                 nominal_period_s: float = 1.0, max_frames: int | None = None, poses: str = "auto"):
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
        if poses not in ("auto", "reference", "odometry"):
            raise ValueError(f"poses must be auto, reference or odometry; got {poses!r}")
        self.laser_offset_m = 0.0
        self._fields_agree = None
        self._has_odom_lines = False
        try:
            self._probe_header(laser)
        except DamagedSource:
            pass  # damage beyond the probed lines: reading the frames stops there, as for any damaged log
        if poses == "auto":
            if "corrected" in self.path.name.lower():
                poses, self.poses_rule = "reference", "its name says corrected"
            elif self._has_odom_lines:
                poses, self.poses_rule = "odometry", "it has ODOM lines (raw wheel odometry)"
            elif self._fields_agree:
                poses, self.poses_rule = "reference", "no ODOM lines, and its laser lines' pose and odometry fields agree"
            else:
                poses, self.poses_rule = "odometry", "no ODOM lines, and its laser lines' pose and odometry fields differ"
        else:
            self.poses_rule = f"told: {'corrected' if poses == 'reference' else 'raw'}"
        self.poses = poses
        self.has_poses = poses == "reference"
        self.has_odometry = poses == "odometry"
        self.odometry_note = (f"it is read as a corrected log ({self.poses_rule}), whose odometry fields repeat the corrected "
                              "poses: no wheel odometry (--carmen-log raw reads it as a raw log)" if poses == "reference" else "")
        self._odom_track = read_odom_lines(self.path) if self.has_odometry else (np.zeros(0), np.zeros((0, 3)))
        if len(self._odom_track[0]) and np.any(np.diff(self._odom_track[0]) < 0):
            order = np.argsort(self._odom_track[0], kind="stable")
            self._odom_track = (self._odom_track[0][order], self._odom_track[1][order])

    def _probe_header(self, laser: str) -> None:
        """The laser offset (PARAM lines) and whether the first 50 scans' pose and odometry fields agree."""
        agree, checked = None, 0
        with open_text(self.path) as fh:
            for lineno, line in enumerate(fh, 1):
                tag = line.split(" ", 1)[0]
                if tag == "ODOM":
                    self._has_odom_lines = True
                if tag == "PARAM" and line.split()[1:2] == [f"robot_{'front' if laser == 'front' else 'rear'}laser_offset"]:
                    try:
                        self.laser_offset_m = float(line.split()[2])
                    except (ValueError, IndexError):
                        pass
                elif tag in self.tags and checked < 50:
                    # The first 50 scans decide whether the pose and odometry fields repeat each other.
                    checked += 1
                    try:
                        _, _, _, pose, odom, _ = self.parse_line(line.split(), f"{self.path}, line {lineno}")
                        same = bool(np.allclose(pose, odom, atol=1e-6))
                    except SourceError:
                        same = False
                    agree = same if agree is None else (agree and same)
                    self._fields_agree = agree  # kept as it goes: damage further on ends the probe, not the reader
                if checked >= 50 and lineno > 2000:
                    break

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
        if n < 0 or ranges.size != n:
            raise SourceError(f"{where}: {tag} line says {n} readings but holds {ranges.size}")
        if not (np.all(np.isfinite(pose)) and np.all(np.isfinite(odom)) and np.isfinite(t)):
            raise SourceError(f"{where}: {tag} line has a non-finite pose or timestamp")
        # A reading at the maximum is the scanner's "no return" code.
        ranges = np.where(ranges >= cap, np.inf, ranges)
        return angles, ranges, cap, pose, odom, t

    def _scans(self):
        """(where, angles, ranges, max range, laser pose, odometry pose, stamp, NaN readings) of each scan line."""
        with open_text(self.path) as fh:
            for lineno, line in enumerate(fh, 1):
                if line.split(" ", 1)[0] not in self.tags:
                    continue
                where = f"{self.path}, line {lineno}"
                angles, ranges, cap, pose, odom, t = self.parse_line(line.split(), where)
                angles, ranges, nan = clean_scan(angles, ranges, cap, where)
                yield where, angles, ranges, cap, pose, odom, t, nan

    def __iter__(self) -> Iterator[Frame]:
        from collections import deque

        i = 0
        last_t = -np.inf
        steps: deque = deque(maxlen=25)  # the last advancing steps between stamps
        scans = self._scans()

        def advance():  # the next scan, read ahead; an error in it is raised after the scans before it
            try:
                return next(scans, None), None
            except Exception as e:  # noqa: BLE001 -- re-raised below, in order
                return None, e

        nxt, err = advance()
        while nxt is not None:
            if self.max_frames is not None and i >= self.max_frames:
                return
            cur = nxt
            nxt, err = advance()
            where, angles, ranges, cap, pose, odom, t, nan = cur
            stamp = t
            if np.isfinite(last_t) and t > last_t and nxt is not None and last_t < nxt[6] < t:
                # A scan stamped late (its stamp beyond the next one's, the previous and next in order): a raw
                # log's clock does that now and then (intel.clf: 631 of 13,631 scans).  Its stamp is wrong,
                # so it is placed half-way between its neighbours, and its wheels looked up there.
                t = stamp = 0.5 * (last_t + nxt[6])
            elif not t > last_t:
                # Many corrected logs store rounded (1.13486e+09) or zero stamps: where the stamp does not
                # advance, the frame is placed one nominal period after the previous one.  Where the log has
                # a running clock (advancing steps shorter than that period), a millisecond after it: a
                # whole period each would push the time base of the rest of the log away from its stamps.
                clock = bool(steps) and float(np.median(steps)) < self.nominal_period_s
                t = last_t + (CLOCK_TIE_S if clock else self.nominal_period_s) if np.isfinite(last_t) else 0.0
            elif np.isfinite(last_t):
                steps.append(t - last_t)
            last_t = t
            ref = odometry = None
            if self.has_poses:
                ref = pose_matrix_se2(*pose)
            else:
                # The laser's odometry pose: from the ODOM lines at the scan's own stamp where there are
                # some (robot pose composed with the laser mount), else the laser line's pose.
                o = interpolate_se2(*self._odom_track, stamp)
                if o is not None:
                    odometry = pose_matrix_se2(*o) @ pose_matrix_se2(self.laser_offset_m, 0.0, 0.0)
                else:  # outside the ODOM lines' span (or none): the laser line's own odometry pose
                    odometry = pose_matrix_se2(*pose)
            yield Frame(index=i, time_s=t, angles_rad=angles, ranges_m=ranges, max_range_m=cap,
                        pose=ref, odometry=odometry, dropped_points=nan, source=where)
            i += 1
        if err is not None:
            raise err

    def describe(self) -> dict:
        return {**super().describe(), "laser": self.laser, "max_range_m": self.max_range_m,
                "log": {"kind": "corrected" if self.has_poses else "raw", "why": self.poses_rule},
                "reference_poses": "laser line pose (SLAM-corrected)" if self.has_poses else None,
                "odometry": ({"kind": "odometry", "from": "ODOM lines" if len(self._odom_track[0]) else "laser line pose",
                              "laser_offset_m": self.laser_offset_m} if self.has_odometry else {"kind": None, "why_none": self.odometry_note})}
