"""Where each frame's sensor pose comes from: one choice, shared by ``grids``, ``odometry`` and ``compare``.

Methods (:data:`METHODS`, or a pose file):

* ``auto`` (default) -- ``kiss-icp+odometry`` where the recording carries odometry, ``kiss-icp`` otherwise;
* ``kiss-icp`` -- scan registration alone: KISS-ICP on 3D clouds; on 2D scans the point-to-line matcher of
  :mod:`trackcmp.odometry.scan2d` (``OdometryConfig.scan_matcher`` selects KISS-ICP there instead);
* ``kiss-icp+odometry`` -- the same registration, with the wheels' increment between the two frames as its
  initial guess and as the fallback where registration is degenerate or fails (marked, never stopping);
* ``odometry`` -- the recording's own odometry (bags: nav_msgs/Odometry + TF to the scan's frame; CARMEN:
  the laser lines' odometry);
* ``recording`` -- the recording's reference poses (SLAM-corrected, ground truth);
* ``none`` -- a static sensor;
* a pose FILE -- KITTI (one pose per frame, by index) or TUM (matched to frames by timestamp, linearly
  interpolated; frames outside the file's span or inside a gap longer than ``max_gap_s`` keep the
  nearest pose and are marked; stamps that do not overlap at all are an error).

Every method yields, per frame, the sensor pose T_w_sensor (world = the first frame's sensor frame),
whether it is trusted, and why not.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..readers.base import Frame, SourceError
from .base import FrameOdometry, OdometryConfig
from .kiss import KissOdometry
from .poses import read_pose_file
from .scan2d import ScanRegistration2D

METHODS = ("auto", "kiss-icp", "kiss-icp+odometry", "odometry", "recording", "none")
#: Help text of the ``--egomotion`` option, shared by the commands.
HELP = ("auto (registration with the wheel prior where the recording has odometry, else registration alone), "
        "kiss-icp (registration: KISS-ICP on 3D clouds, the 2D point-to-line matcher on laser scans), "
        "kiss-icp+odometry, odometry (the wheels), recording (reference poses), none (static sensor), "
        "or a KITTI/TUM pose FILE (TUM: matched by timestamp)")


def check_method(method: str) -> str:
    """``method`` if it is one of :data:`METHODS` or an existing file; else a clear ValueError."""
    if method in METHODS or Path(method).is_file():
        return method
    raise ValueError(f"--egomotion must be one of {', '.join(METHODS)} or an existing pose file; got {method!r}")


def resolve(method: str, reader) -> str:
    """The concrete method for ``reader`` (``auto`` decided; availability checked, with a clear error).

    Returns one of METHODS minus ``auto``, or ``"file"``.
    """
    check_method(method)
    has_odo = bool(getattr(reader, "has_odometry", False))
    has_ref = bool(getattr(reader, "has_poses", False))
    path = getattr(reader, "path", "the recording")
    if method == "auto":
        return "kiss-icp+odometry" if has_odo else "kiss-icp"
    if method in ("odometry", "kiss-icp+odometry") and not has_odo:
        why = getattr(reader, "odometry_note", "") or "it has no odometry"
        raise ValueError(f"{path}: --egomotion {method} needs the recording's odometry, but {why}; "
                         "use --egomotion kiss-icp, recording, none or a pose file")
    if method == "recording" and not has_ref:
        extra = " (its odometry is not a reference; use --egomotion odometry for it)" if has_odo else ""
        raise ValueError(f"{path}: the recording has no reference poses{extra}; use --egomotion kiss-icp, odometry, none or a pose file")
    if method in METHODS:
        return method
    return "file"


class PoseTrack:
    """Poses at timestamps (a TUM file), looked up at any time by linear interpolation (slerp on yaw).

    max_gap_s: a frame between two stamps farther apart than this is marked (the pose is interpolated
    across the gap but not trusted).  None: 3 x the file's median stamp spacing.
    """

    def __init__(self, times_s, poses, *, max_gap_s: float | None = None, source: str = "pose file"):
        t = np.asarray(times_s, float)
        P = np.asarray(poses, float)
        if len(t) != len(P) or len(t) == 0:
            raise ValueError(f"{source}: {len(t)} timestamps for {len(P)} poses")
        order = np.argsort(t, kind="stable")
        self.times_s, self.poses = t[order], P[order]
        if np.any(np.diff(self.times_s) <= 0):
            raise ValueError(f"{source}: timestamps repeat; each pose needs its own time")
        spacing = float(np.median(np.diff(self.times_s))) if len(t) > 1 else np.inf
        self.max_gap_s = float(max_gap_s) if max_gap_s is not None else 3 * spacing
        self.source = source

    @property
    def span(self) -> tuple[float, float]:
        return float(self.times_s[0]), float(self.times_s[-1])

    def at(self, t: float) -> tuple[np.ndarray, bool, str]:
        """(4x4 pose, trusted, reason) at time ``t``."""
        from scipy.spatial.transform import Rotation, Slerp

        ts, P = self.times_s, self.poses
        lo, hi = self.span
        tol = 1e-6
        if t < lo - tol:
            return P[0].copy(), False, f"{t:.3f} s is before the pose file's first stamp ({lo:.3f} s)"
        if t > hi + tol:
            return P[-1].copy(), False, f"{t:.3f} s is after the pose file's last stamp ({hi:.3f} s)"
        j = int(np.clip(np.searchsorted(ts, t), 1, len(ts) - 1)) if len(ts) > 1 else 0
        if len(ts) == 1:
            return P[0].copy(), True, ""
        a, b = ts[j - 1], ts[j]
        u = float(np.clip((t - a) / (b - a), 0.0, 1.0))
        T = np.eye(4)
        T[:3, 3] = (1 - u) * P[j - 1, :3, 3] + u * P[j, :3, 3]
        T[:3, :3] = Slerp([0.0, 1.0], Rotation.from_matrix(P[j - 1 : j + 1, :3, :3]))([u]).as_matrix()[0]
        if b - a > self.max_gap_s and min(t - a, b - t) > tol:
            return T, False, f"{t:.3f} s falls in a {b - a:.2f} s gap of the pose file (> {self.max_gap_s:.2f} s)"
        return T, True, ""


def matcher_name(config, kind: str | None) -> str:
    """What registers the frames under the ``kiss-icp`` methods, by the frame kind: the 2D point-to-line
    matcher for laser scans (unless ``config.scan_matcher`` is ``kiss-icp``), else KISS-ICP (see
    :func:`make_registration`)."""
    config = config or OdometryConfig()
    return "2D point-to-line scan matcher" if kind == "scan" and config.scan_matcher == "point-to-line" else "KISS-ICP"


def make_registration(config, kind: str, scan_max_range_m: float | None = None):
    """The scan registration for a frame kind: KISS-ICP for clouds; for 2D scans the point-to-line
    matcher (default) or KISS-ICP (``config.scan_matcher == "kiss-icp"``).  Both have ``register(frame, prior=None)``."""
    config = config or OdometryConfig()
    if kind == "scan" and config.scan_matcher == "point-to-line":
        return ScanRegistration2D(config, scan_max_range_m)
    return KissOdometry(config, kind, scan_max_range_m)


class Egomotion:
    """Per-frame sensor poses by one method.  ``step(frame)`` -> :class:`~trackcmp.odometry.base.FrameOdometry`.

    method: one of :data:`METHODS` or a pose file; reader: the source (for ``auto`` and availability checks).
    config: the :class:`~trackcmp.odometry.base.OdometryConfig` of the registration methods.
    max_gap_s: TUM pose files: see :class:`PoseTrack`.
    """

    def __init__(self, method: str, reader=None, config=None, *, max_gap_s: float | None = None,
                 still_tolerance: tuple[float, float] | None = None):
        self.requested = method
        #: (metres, radians) of :class:`~trackcmp.odometry.still.StillCheck`: by default the static grid's
        #: (half a cell, the turn that moves its farthest cell by half a cell).
        self.still_tolerance = still_tolerance
        self._still = None
        self.method = resolve(method, reader)
        self.config = config or OdometryConfig()
        self.file = method if self.method == "file" else None
        self._reg = None
        self._origin: np.ndarray | None = None  # inverse of the first pose (recording/odometry/file)
        self._last_odo: np.ndarray | None = None
        self._last_pose = np.eye(4)
        self._last_delta = np.eye(4)
        self._index_poses = None
        self._track: PoseTrack | None = None
        self._matched = 0
        self._first_t: float | None = None
        if self.file:
            P, times = read_pose_file(self.file)
            if times is None:
                self._index_poses = P
            else:
                self._track = PoseTrack(times, P, max_gap_s=max_gap_s, source=str(self.file))

    @property
    def label(self) -> str:
        """What the poses are, for provenance and printing."""
        return f"pose file {self.file}" if self.file else self.method

    def describe(self) -> dict:
        return {"method": self.method, "requested": self.requested, "file": str(self.file) if self.file else None,
                "registration": self.config.to_dict() if self.method.startswith("kiss-icp") else None}

    def _rebased(self, T: np.ndarray) -> np.ndarray:
        if self._origin is None:
            self._origin = np.linalg.inv(T)
        return self._origin @ T

    def _hold(self, frame: Frame, reason: str):
        """No pose for this frame: constant velocity from the last one, marked."""
        pose = self._last_pose @ self._last_delta
        return FrameOdometry(frame.index, frame.time_s, pose, False, reason)

    def step(self, frame: Frame):
        m = self.method
        if self._first_t is None:
            self._first_t = frame.time_s
        if m in ("kiss-icp", "kiss-icp+odometry"):
            if self._reg is None:
                self._reg = make_registration(self.config, frame.kind, frame.max_range_m)
            prior = None
            if m == "kiss-icp+odometry" and frame.odometry is not None:
                if self._last_odo is not None:
                    prior = np.linalg.inv(self._last_odo) @ frame.odometry
                self._last_odo = frame.odometry
            r = self._reg.register(frame, prior=prior)
            if frame.kind == "scan":  # the still-sensor decision, by direct alignment against the first scan
                if self._still is None:
                    from ..geometry import GridGeometry
                    from .still import StillCheck

                    tol = self.still_tolerance or GridGeometry.static_default().still_tolerance()
                    self._still = StillCheck(*tol, self.config, scan_max_range_m=frame.max_range_m)
                self._still.add(frame)
        elif m == "none":
            r = FrameOdometry(frame.index, frame.time_s, np.eye(4), True, "")
        elif m in ("recording", "odometry"):
            T = frame.pose if m == "recording" else frame.odometry
            if T is None:
                if self._origin is None:
                    raise SourceError(f"{frame.source}: frame {frame.index} has no {'reference' if m == 'recording' else 'odometry'} pose")
                r = self._hold(frame, f"no {'reference' if m == 'recording' else 'odometry'} pose at {frame.time_s:.3f} s")
            else:
                r = FrameOdometry(frame.index, frame.time_s, self._rebased(T), True, "")
        elif self._index_poses is not None:
            if frame.index >= len(self._index_poses):
                raise SourceError(f"{self.file}: {len(self._index_poses)} poses, but the recording has more frames")
            r = FrameOdometry(frame.index, frame.time_s, self._rebased(self._index_poses[frame.index]), True, "")
        else:
            lo, hi = self._track.span
            if frame.time_s > hi + 1e-6 and self._matched == 0:
                raise SourceError(
                    f"{self.file}: its timestamps ({lo:.3f}-{hi:.3f} s) do not overlap the recording's "
                    f"(from {self._first_t:.3f} s): not the same clock, or a pose file of another run")
            T, ok, why = self._track.at(frame.time_s)
            self._matched += ok
            if ok and self._origin is None:
                self._origin = np.linalg.inv(T)
            pose = (self._origin @ T) if self._origin is not None else np.eye(4)
            r = FrameOdometry(frame.index, frame.time_s, pose, ok, why)
        self._last_delta = np.linalg.inv(self._last_pose) @ r.pose
        self._last_pose = r.pose
        return r

    def still(self):
        """:class:`~trackcmp.odometry.still.StillVerdict` of a registration on 2D scans (did the sensor stand
        still, with the evidence), or None (other methods, clouds, too few scans)."""
        return self._still.verdict() if self._still is not None else None

    def finish(self) -> None:
        """Raise if a TUM pose file never matched a frame (the stamps do not overlap)."""
        if self._track is not None and self._matched == 0 and self._first_t is not None:
            lo, hi = self._track.span
            raise SourceError(f"{self.file}: its timestamps ({lo:.3f}-{hi:.3f} s) do not overlap the recording's "
                              f"(from {self._first_t:.3f} s): not the same clock, or a pose file of another run")
