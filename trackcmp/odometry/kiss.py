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

import numpy as np

from ..readers.base import Frame, SourceError
from .base import FrameOdometry, OdometryConfig, OdometryFailure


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
