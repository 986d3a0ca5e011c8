"""Odometry over a whole recording: :func:`run_odometry` steps one egomotion method
(:class:`~trackcmp.odometry.egomotion.Egomotion`) through a stream of frames and gathers the poses,
which frames are trusted and how fast it went (:class:`OdometryResult`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable, Iterable

import numpy as np

from .. import se2
from ..readers.base import Frame, SourceError
from .base import FrameOdometry, OdometryConfig, OdometryFailure
from .egomotion import Egomotion, matcher_name


@dataclass
class OdometryResult:
    """Poses of a run (world = first sensor frame), which frames are trusted, and how fast it went.

    times_s (N,), poses (N, 4, 4) estimated T_w_sensor, valid (N,) bool, reference (N, 4, 4) the
    recording's reference poses (NaN where a frame has none) or None, odometry (N, 4, 4) the recording's
    own odometry poses of the sensor (wheels; NaN where none) or None, method: the egomotion method
    that made ``poses`` (:mod:`trackcmp.odometry.egomotion`), failures [(index, reason)],
    error: why the run stopped early (None if it read the whole source), register_s: seconds spent
    in registration, wall_s: seconds for the whole loop (reading included).
    """

    times_s: np.ndarray
    poses: np.ndarray
    valid: np.ndarray
    reference: np.ndarray | None = None
    odometry: np.ndarray | None = None
    method: str = "kiss-icp"
    failures: list = field(default_factory=list)
    error: str | None = None
    register_s: float = 0.0
    wall_s: float = 0.0
    frame_stats: list = field(default_factory=list)
    source_damaged: bool = False  # the run stopped on a truncated or corrupt source (not an odometry failure)
    still: object = None  # StillVerdict of a registration on 2D scans (trackcmp.odometry.still), or None

    def __len__(self) -> int:
        return len(self.times_s)

    @property
    def rate_hz(self) -> float:
        """Frames per second of the whole loop (read + register)."""
        return len(self) / self.wall_s if self.wall_s > 0 else float("nan")

    @property
    def register_rate_hz(self) -> float:
        return len(self) / self.register_s if self.register_s > 0 else float("nan")

    def poses_se2(self) -> np.ndarray:
        """(N, 3) planar poses (x m, y m, yaw rad)."""
        return se2.from_matrix(self.poses)

    def egomotion(self) -> np.ndarray:
        """(N, 3) egomotion T_{t,t-1} for the trackers (identity for frame 0)."""
        return se2.egomotion_from_poses(self.poses_se2())


def run_odometry(
    frames: Iterable[Frame],
    config: OdometryConfig | None = None,
    *,
    kind: str | None = None,
    progress: bool = False,
    total: int | None = None,
    on_frame: Callable[[Frame, FrameOdometry], None] | None = None,
    egomotion: str = "kiss-icp",
) -> OdometryResult:
    """Run scan registration (or any egomotion method) over a stream of frames (a reader).  Never raises
    for bad frames: a source error or an odometry failure (with on_failure="stop") ends the run and is
    reported in ``result.error``, with every frame before it kept.

    on_frame: called with each frame and its odometry (e.g. to grid it in the same pass).
    egomotion: one of :data:`trackcmp.odometry.egomotion.METHODS` or a pose file (default KISS-ICP alone;
        raises ValueError up front where the recording lacks what the method needs).
    """
    config = config or OdometryConfig()
    ego = Egomotion(egomotion, frames, config)
    kind = kind or getattr(frames, "kind", None)
    if total is None:
        try:
            total = len(frames)  # type: ignore[arg-type]
        except (TypeError, SourceError):  # unknown, or a damaged source: its frames before the damage still count
            total = None
    times, poses, valid, refs, odos, failures, stats = [], [], [], [], [], [], []
    error, damaged = None, False
    reg_s = 0.0
    bar = None
    if progress:
        from tqdm import tqdm

        what = f"{ego.method} ({matcher_name(config, kind)})" if ego.method.startswith("kiss-icp") else ego.method
        bar = tqdm(total=total, unit="frame", desc=what, dynamic_ncols=True)
    t_start = time.perf_counter()
    it = iter(frames)
    while True:
        try:
            frame = next(it)
        except StopIteration:
            break
        except (SourceError, OSError, EOFError) as e:
            error, damaged = str(e), True
            break
        try:
            r = ego.step(frame)
        except (OdometryFailure, SourceError) as e:
            error = str(e)
            break
        reg_s += r.seconds
        times.append(frame.time_s)
        poses.append(r.pose)
        valid.append(r.valid)
        refs.append(frame.pose if frame.pose is not None else np.full((4, 4), np.nan))
        odos.append(frame.odometry if frame.odometry is not None else np.full((4, 4), np.nan))
        stats.append({"index": r.index, "source_points": r.source_points, "inlier_fraction": r.inlier_fraction,
                      "dropped_points": frame.dropped_points})
        if not r.valid:
            failures.append((r.index, r.reason))
        if on_frame is not None:
            on_frame(frame, r)
        if bar is not None:
            bar.update(1)
            bar.set_postfix(hz=f"{len(times) / (time.perf_counter() - t_start):.1f}")
    if bar is not None:
        bar.close()
    if error is None:
        try:
            ego.finish()
        except SourceError as e:
            error = str(e)
    wall = time.perf_counter() - t_start
    ref = np.asarray(refs) if refs and not np.all(np.isnan(np.asarray(refs))) else None
    wheels = np.asarray(odos) if odos and not np.all(np.isnan(np.asarray(odos))) else None
    return OdometryResult(
        times_s=np.asarray(times, dtype=np.float64),
        poses=np.asarray(poses, dtype=np.float64).reshape(-1, 4, 4),
        valid=np.asarray(valid, dtype=bool),
        reference=ref,
        odometry=wheels,
        method=ego.method,
        failures=failures,
        error=error,
        register_s=reg_s,
        wall_s=wall,
        frame_stats=stats,
        source_damaged=damaged,
        still=ego.still(),
    )
