"""Lidar/laser odometry with KISS-ICP, with its failures detected rather than turned into wild poses.

3D clouds are registered as they come (optionally deskewed with per-point times); 2D scans become
planar clouds (z = 0), which KISS-ICP's point-to-point ICP registers like any other cloud (the
out-of-plane degrees of freedom stay pinned at zero because every point, source and map, lies in
z = 0).  Each frame's registration is checked before it is accepted into the map:

1. enough points survive voxelisation (``min_source_points``);
2. the motion since the previous frame is physically plausible: translation below
   ``max_speed_mps * dt`` and rotation below ``max_yaw_rate_rad_s * dt``;
3. the registered frame actually lies on the previous one: at least ``min_inlier_fraction`` of its
   points have a neighbour in the previous frame within ``inlier_radius_m`` (a registration that
   did not converge onto the map, or found no correspondences and returned its initial guess in
   empty space, fails this).

A failed registration is never fed to the map.  With ``on_failure="stop"`` the run stops there (the
frames before it are kept); with ``"mark"`` the frame gets the constant-velocity prediction, is marked
invalid, the map restarts from it, and the run goes on (the motion between later frames is valid
again; the world poses after a failure carry the failed frame's unknown error).
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field
from typing import Callable, Iterable

import numpy as np

from ..readers.base import Frame, SourceError


class OdometryFailure(RuntimeError):
    """KISS-ICP could not register a frame (too sparse, implausible jump, no overlap)."""

    def __init__(self, index: int, reason: str):
        super().__init__(f"frame {index}: odometry failed: {reason}")
        self.index, self.reason = index, reason


@dataclass
class OdometryConfig:
    """KISS-ICP settings and failure checks.

    max_range_m: points farther than this are ignored (None: 100 m for clouds, the scan's max range for scans).
    min_range_m: points nearer than this are ignored (the vehicle itself), metres.
    voxel_size_m: KISS-ICP map voxel (None: max_range / 100 for clouds as KISS-ICP does; ``scan_voxel_size_m`` for scans).
    scan_voxel_size_m: voxel for 2D scans: a planar scan has ~100x fewer points than a lidar sweep and
        indoor geometry is fine, so a much smaller voxel than max_range / 100 is needed (tuned on the CARMEN logs).
    deskew: motion-compensate clouds with per-point times (or, for spinning lidars without them, times from azimuth).
    min_z_m: drop cloud points below this height in the sensor frame, metres (e.g. -1.5 for a lidar 1.73 m
        up removes the ground).  A flat ground's ring traces are the same in every sweep whatever the
        motion, so point-to-point ICP matches each ring to its previous copy and reads "no motion";
        wherever little else constrains the motion along the road (a straight street between plain
        facades) that wins: with the up rings cut but the ground kept, 45 frames of a simulated drive
        at 11 m/s were read as standing still.  With both cuts the simulator's drives stay under 1 %
        drift (benchmarks/RESULTS.md, simulator odometry).
    max_elevation_deg: drop cloud points seen above this elevation in the sensor frame, degrees (None: keep
        all).  The few up-looking rings of a sparse lidar (an HDL-32E has 8 of 32 at +0.67..+10.67 deg) see
        mostly facades, whose ring traces creep down a wall as the car approaches it; point-to-point ICP
        matches each trace to its own earlier, higher copy in the map and reads that as a nose-up pitch,
        which integrates into height drift (benchmarks/RESULTS.md, simulator odometry).
    max_speed_mps, max_yaw_rate_rad_s: motion above these between two frames is a failure.
    min_source_points: fewest points after voxelisation to register (None: 100 for clouds, 20 for scans).
    min_inlier_fraction, inlier_radius_m: overlap check with the previous frame (radius None: 2 voxels).
    retry_below_fraction: when the registered frame overlaps the previous one less than this, ICP is
        retried from the zero-motion guess and (scans) from ``scan_yaw_search_deg`` yaw offsets and
        ``scan_forward_search_m`` offsets along the sensor's x axis, keeping the best.
    fixed_threshold_m: KISS-ICP's correspondence scale sigma, metres (None: adaptive, as KISS-ICP does).
    scan_fixed_threshold_m: sigma for 2D scans: the adaptive estimate balloons after the large jumps of
        keyframe logs (tens of metres), so scans use a fixed one unless ``fixed_threshold_m`` is set.
    on_failure: "stop" (keep what was done, report) or "mark" (flag the frame invalid, predict its pose, go on).
    max_threads: KISS-ICP threads (0 = all cores).
    scan_matcher: 2D scans: "point-to-line" (:mod:`trackcmp.odometry.scan2d`, the default: fit for tens of
        returns) or "kiss-icp" (KISS-ICP's point-to-point on the planar cloud, as before).
    scan_map_scans, scan_min_points, scan_degeneracy_ratio: the point-to-line matcher's local map (at least
        the last ``scan_map_scans`` scans), fewest returns it registers, and the eigenvalue ratio below which
        a direction of the fit is unobserved (kept at the prior); see :mod:`trackcmp.odometry.scan2d`.
    scan_map_seconds, scan_map_max_scans: the local map also keeps every scan of the last
        ``scan_map_seconds``, up to ``scan_map_max_scans`` (a 10 Hz laser with a narrow view sees too little
        structure in 5 scans; 1.5 s / 15 chosen on the person-following bag).
    scan_motion_sigma: without wheels, the constant-velocity prediction is fused in the fit as a prior
        with this sigma (xy m, xy m per second of the step, yaw rad, yaw rad per second), for steps up to
        0.5 s (None: a guess only, as before); the velocity is an exponential average of the trusted
        increments with weight ``scan_velocity_alpha`` on the newest (both chosen on the person-following bag).
    scan_retries: without wheels, a poor fit (overlap below ``retry_below_fraction``) is refitted from this
        many of the best-overlapping other guesses (no motion, ``scan_yaw_search_deg``, ``scan_forward_search_m``).
    scan_max_points: the matcher registers at most this many returns of a scan (an even subset; the map keeps all).
    scan_point_sigma_m: the matcher's per-return residual sigma, metres (weighs the scan against a wheel prior;
        0.2 chosen on the aces and csail corrected logs, from 0.05, 0.1, 0.2).
    wheel_sigma: the wheel prior's sigma per increment: (xy m, xy per metre travelled, yaw rad, yaw per
        radian turned); the point-to-line matcher fuses the wheels' increment with this uncertainty.
    """

    max_range_m: float | None = None
    min_range_m: float = 0.0
    voxel_size_m: float | None = None
    scan_voxel_size_m: float = 0.1
    deskew: bool = False
    min_z_m: float | None = None
    max_elevation_deg: float | None = None
    max_speed_mps: float = 40.0
    max_yaw_rate_rad_s: float = 3.0
    min_source_points: int | None = None
    min_inlier_fraction: float = 0.3
    inlier_radius_m: float | None = None
    retry_below_fraction: float = 0.7
    scan_yaw_search_deg: tuple = tuple(float(d) for d in range(-45, 46, 5) if d != 0)
    scan_forward_search_m: tuple = (0.5, 1.0, 1.5, -0.5, -1.0)
    fixed_threshold_m: float | None = None
    scan_fixed_threshold_m: float | None = 0.5
    on_failure: str = "stop"
    max_threads: int = 0
    scan_matcher: str = "point-to-line"
    scan_map_scans: int = 5
    scan_min_points: int = 8
    scan_degeneracy_ratio: float = 0.02
    scan_point_sigma_m: float = 0.2
    scan_max_points: int = 200
    scan_retries: int = 5
    scan_map_seconds: float = 1.5
    scan_map_max_scans: int = 15
    scan_motion_sigma: tuple | None = (0.01, 1.0, 0.01, 1.0)
    scan_velocity_alpha: float = 0.5
    wheel_sigma: tuple = (0.02, 0.05, float(np.radians(1.0)), 0.05)

    def __post_init__(self):
        if self.on_failure not in ("stop", "mark"):
            raise ValueError(f"on_failure must be 'stop' or 'mark'; got {self.on_failure!r}")
        from ..validate import check_positive

        check_positive(self.voxel_size_m, "voxel_size_m (--voxel-size)", allow_none=True)
        check_positive(self.max_range_m, "max_range_m (--max-range)", allow_none=True)
        check_positive(self.min_range_m, "min_range_m (--min-range)", allow_zero=True)
        for name in ("max_speed_mps", "max_yaw_rate_rad_s", "scan_voxel_size_m"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be positive; got {getattr(self, name)}")
        if self.max_range_m is not None and not self.max_range_m > self.min_range_m:
            raise ValueError(f"max_range_m ({self.max_range_m}) must exceed min_range_m ({self.min_range_m})")
        if self.max_elevation_deg is not None and not -90 < self.max_elevation_deg < 90:
            raise ValueError(f"max_elevation_deg must lie in (-90, 90) degrees; got {self.max_elevation_deg}")
        if self.scan_matcher not in ("point-to-line", "kiss-icp"):
            raise ValueError(f"scan_matcher must be 'point-to-line' or 'kiss-icp'; got {self.scan_matcher!r}")
        if self.scan_map_scans < 1 or self.scan_min_points < 3:
            raise ValueError("scan_map_scans must be at least 1 and scan_min_points at least 3")
        if self.scan_map_max_scans < self.scan_map_scans or not self.scan_map_seconds >= 0:
            raise ValueError("scan_map_max_scans must be at least scan_map_scans, and scan_map_seconds at least 0")
        if not 0 < self.scan_velocity_alpha <= 1:
            raise ValueError(f"scan_velocity_alpha must lie in (0, 1]; got {self.scan_velocity_alpha}")
        if self.scan_motion_sigma is not None and (len(self.scan_motion_sigma) != 4 or not all(v >= 0 for v in self.scan_motion_sigma)
                                                   or not (self.scan_motion_sigma[0] > 0 and self.scan_motion_sigma[2] > 0)):
            raise ValueError(f"scan_motion_sigma must be None or 4 sigmas (xy m > 0, xy m/s, yaw rad > 0, yaw rad/s); got {self.scan_motion_sigma}")
        if not 0 <= self.min_inlier_fraction <= 1:
            raise ValueError(f"min_inlier_fraction must lie in [0, 1]; got {self.min_inlier_fraction}")

    def to_dict(self) -> dict:
        return asdict(self)


def azimuth_times(points: np.ndarray) -> np.ndarray:
    """Per-point capture times in [0, 1] of a spinning lidar from each point's azimuth.

    KITTI's HDL-64E turns clockwise seen from above and its sweep starts and ends behind the car,
    so time grows as the azimuth -atan2(y, x) goes from -pi to pi (the convention kiss-icp uses).
    """
    return 0.5 * (-np.arctan2(points[:, 1], points[:, 0]) / np.pi + 1.0)


def orthonormalised(T: np.ndarray) -> np.ndarray:
    """T with its rotation block projected back onto SO(3) (SVD) and an exact [0 0 0 1] last row.

    KISS-ICP's C++ side (Sophus) aborts the whole process on a rotation that has drifted from
    orthogonality, so every matrix handed to it is cleaned first.
    """
    out = np.eye(4)
    U, _, Vt = np.linalg.svd(T[:3, :3])
    R = U @ Vt
    if np.linalg.det(R) < 0:
        U[:, -1] *= -1
        R = U @ Vt
    out[:3, :3] = R
    out[:3, 3] = T[:3, 3]
    return out


@dataclass
class FrameOdometry:
    """Outcome of one frame: its pose T_w_sensor (4x4; world = first sensor frame) and whether it is trusted."""

    index: int
    time_s: float
    pose: np.ndarray
    valid: bool
    reason: str = ""
    source_points: int = 0
    inlier_fraction: float = float("nan")
    seconds: float = 0.0


class KissOdometry:
    """KISS-ICP on a stream of frames, one :meth:`register` call per frame, with failure checks."""

    def __init__(self, config: OdometryConfig | None = None, kind: str = "cloud", scan_max_range_m: float | None = None):
        from kiss_icp.config import KISSConfig
        from kiss_icp.config.config import AdaptiveThresholdConfig, DataConfig, MappingConfig, RegistrationConfig
        from kiss_icp.kiss_icp import KissICP

        self.config = c = config or OdometryConfig()
        if kind not in ("cloud", "scan"):
            raise ValueError(f"kind must be 'cloud' or 'scan'; got {kind!r}")
        self.kind = kind
        max_range = c.max_range_m or (scan_max_range_m if kind == "scan" and scan_max_range_m else 100.0)
        if kind == "scan":
            voxel = c.voxel_size_m or c.scan_voxel_size_m
        else:
            voxel = c.voxel_size_m or max_range / 100.0
        self.voxel_size_m = float(voxel)
        self.max_range_m = float(max_range)
        self.min_source_points = c.min_source_points if c.min_source_points is not None else (100 if kind == "cloud" else 20)
        self.inlier_radius_m = c.inlier_radius_m or 2.0 * self.voxel_size_m
        kcfg = KISSConfig(
            data=DataConfig(max_range=max_range, min_range=c.min_range_m, deskew=c.deskew and kind == "cloud"),
            mapping=MappingConfig(voxel_size=voxel),
            registration=RegistrationConfig(max_num_threads=c.max_threads),
            adaptive_threshold=AdaptiveThresholdConfig(
                fixed_threshold=c.fixed_threshold_m or (c.scan_fixed_threshold_m if kind == "scan" else None)
            ),
        )
        self.kiss_config = kcfg
        self.kiss = KissICP(kcfg)
        self._last_time: float | None = None
        self._last_source_world: np.ndarray | None = None
        self._tree = None
        self.frames = 0

    def register(self, frame: Frame, prior: np.ndarray | None = None) -> FrameOdometry:
        """Register one frame; returns its pose, or raises :class:`OdometryFailure` (on_failure="stop").

        prior: the wheels' increment T_{prev,cur} (4x4, sensor frame), or None.  Given, it replaces the
        constant-velocity guess and, where registration fails, is used instead (marked; never stops).
        """

        t0 = time.perf_counter()
        k, c = self.kiss, self.config
        i = frame.index
        dt = None if self._last_time is None else frame.time_s - self._last_time
        if dt is not None and not dt > 0:
            raise SourceError(f"frame {i}: time {frame.time_s} s is not after the previous frame's {self._last_time} s")
        points = frame.returns()
        point_times = frame.point_times_s
        if self.kind == "cloud" and (c.min_z_m is not None or c.max_elevation_deg is not None):
            keep = np.ones(len(points), bool)
            if c.min_z_m is not None:
                keep &= points[:, 2] >= c.min_z_m
            if c.max_elevation_deg is not None:
                keep &= points[:, 2] <= np.tan(np.radians(c.max_elevation_deg)) * np.hypot(points[:, 0], points[:, 1])
            points = points[keep]
            point_times = None if point_times is None else point_times[keep]
        times = np.array([])
        if k.config.data.deskew:
            times = point_times if point_times is not None else azimuth_times(points)
        # KISS-ICP's own steps (see kiss_icp.KissICP.register_frame), with checks in between so a bad
        # frame never reaches the map.
        pre = k.preprocessor.preprocess(points, np.asarray(times, np.float64), k.last_delta)
        source, frame_downsample = k.voxelize(pre) if len(pre) else (pre, pre)
        prediction = orthonormalised(k.last_pose @ (k.last_delta if prior is None else np.asarray(prior, float)))
        fail = None
        inliers = float("nan")
        new_pose = prediction
        if len(source) < self.min_source_points:
            fail = (f"only {len(source)} points left after voxelisation at {self.voxel_size_m:g} m "
                    f"(of {len(points)} returns within {self.max_range_m:g} m); at least {self.min_source_points} are needed")
        else:
            sigma = k.adaptive_threshold.get_threshold()
            new_pose, inliers = self._align(source, prediction, sigma)
            if self._tree is not None and inliers < c.retry_below_fraction:
                # KISS-ICP's constant-velocity guess is wrong when the motion changes abruptly (a robot
                # stopping a turn, keyframe logs): retry from other guesses and keep the best fit.
                for guess in self._other_guesses(prediction):
                    pose_b, inl_b = self._align(source, guess, sigma)
                    if inl_b > inliers:
                        new_pose, inliers = pose_b, inl_b
            if not np.all(np.isfinite(new_pose)):
                fail = "registration returned a non-finite pose"
            elif dt is not None:
                delta = np.linalg.inv(k.last_pose) @ new_pose
                dist = float(np.linalg.norm(delta[:3, 3]))
                angle = float(np.arccos(np.clip((np.trace(delta[:3, :3]) - 1) / 2, -1, 1)))
                if dist > c.max_speed_mps * dt:
                    fail = (f"implausible jump of {dist:.2f} m in {dt:.3f} s ({dist / dt:.1f} m/s > max speed {c.max_speed_mps:g} m/s)")
                elif angle > c.max_yaw_rate_rad_s * dt:
                    fail = (f"implausible rotation of {np.degrees(angle):.1f} deg in {dt:.3f} s "
                            f"({angle / dt:.2f} rad/s > max {c.max_yaw_rate_rad_s:g} rad/s)")
                elif inliers < c.min_inlier_fraction:
                    fail = (f"registration did not converge onto the map: only {100 * inliers:.0f}% of the "
                            f"points lie within {self.inlier_radius_m:g} m of the previous frame "
                            f"(need {100 * c.min_inlier_fraction:.0f}%)")
        if fail is not None:
            if c.on_failure == "stop" and prior is None:
                raise OdometryFailure(i, fail)
            if prior is not None:
                fail = f"{fail}: the wheel odometry prior is used"
            # Never feed the failed registration to the map.  Restart KISS-ICP's map from this frame at
            # the constant-velocity prediction (its own pose stays unknown, marked invalid), so that the
            # motion between the frames that follow is measured again instead of every later frame
            # failing against an ever more distant map.
            k.local_map.clear()
            if len(frame_downsample):
                k.local_map.update(frame_downsample, prediction)
                self._remember(source, prediction)
            k.last_delta = orthonormalised(np.linalg.inv(k.last_pose) @ prediction) if prior is not None else np.eye(4)
            k.last_pose = prediction
            self._last_time = frame.time_s
            self.frames += 1
            return FrameOdometry(i, frame.time_s, prediction.copy(), False, fail, len(source), inliers, time.perf_counter() - t0)
        # Accept: KISS-ICP's update step.
        k.adaptive_threshold.update_model_deviation(orthonormalised(np.linalg.inv(prediction) @ new_pose))
        k.local_map.update(frame_downsample, new_pose)
        k.last_delta = orthonormalised(np.linalg.inv(k.last_pose) @ new_pose)
        k.last_pose = new_pose
        self._remember(source, new_pose)
        self._last_time = frame.time_s
        self.frames += 1
        return FrameOdometry(i, frame.time_s, new_pose.copy(), True, "", len(source), inliers, time.perf_counter() - t0)

    def _align(self, source: np.ndarray, guess: np.ndarray, sigma: float) -> tuple[np.ndarray, float]:
        k = self.kiss
        pose = k.registration.align_points_to_map(
            points=source, voxel_map=k.local_map, initial_guess=guess,
            max_correspondance_distance=3 * sigma, kernel=sigma,
        )
        pose = np.asarray(pose)
        if not np.all(np.isfinite(pose)):
            return pose, 0.0
        pose = orthonormalised(pose)
        return pose, self._overlap(source, pose)

    def _other_guesses(self, prediction: np.ndarray):
        """No motion since the last frame, then (2D scans) yaw offsets around the prediction."""
        yield orthonormalised(self.kiss.last_pose)
        if self.kind == "scan":
            for deg in self.config.scan_yaw_search_deg:
                a = np.radians(deg)
                Rz = np.eye(4)
                Rz[:2, :2] = [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]
                yield orthonormalised(prediction @ Rz)
            for dx in self.config.scan_forward_search_m:
                Tx = np.eye(4)
                Tx[0, 3] = dx
                yield orthonormalised(prediction @ Tx)

    def _remember(self, source: np.ndarray, pose: np.ndarray) -> None:
        from scipy.spatial import cKDTree

        world = source @ pose[:3, :3].T + pose[:3, 3]
        self._tree = cKDTree(world)

    def _overlap(self, source: np.ndarray, pose: np.ndarray) -> float:
        """Fraction of the registered frame's points with a point of the previous frame within the inlier radius."""
        if self._tree is None:
            return 1.0
        world = source @ pose[:3, :3].T + pose[:3, 3]
        d, _ = self._tree.query(world, k=1, distance_upper_bound=self.inlier_radius_m)
        return float(np.mean(np.isfinite(d)))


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
        from .. import se2

        return se2.from_matrix(self.poses)

    def egomotion(self) -> np.ndarray:
        """(N, 3) egomotion T_{t,t-1} for the trackers (identity for frame 0)."""
        from .. import se2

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
    from .egomotion import Egomotion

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

        bar = tqdm(total=total, unit="frame", desc=ego.method, dynamic_ncols=True)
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
    )
