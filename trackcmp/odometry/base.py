"""What every scan registration of :mod:`trackcmp.odometry` shares: its settings
(:class:`OdometryConfig`), the outcome of one frame (:class:`FrameOdometry`) and its failure
(:class:`OdometryFailure`).  The registrations (:mod:`.kiss`, :mod:`.scan2d`), the egomotion
methods over them (:mod:`.egomotion`) and the run over a recording (:mod:`.run`) build on these.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from ..errors import BadField
from ..validate import check_positive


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
    scan_change_test: the point-to-line matcher ignores what moves: a return where a map scan looked through
        (both beams beside its bearing returned from farther than ``scan_change_margin_m`` +
        ``scan_change_margin_frac`` x its range) is left out of the fit and the map, and the map points the
        new scan looks through are dropped (see :mod:`trackcmp.odometry.scan2d`).
    scan_persist_s: with the change test, a map point weighs in the fit by how long it has stood it:
        (age / scan_persist_s) clipped to [0.05, 1] (a walker's returns of a moment ago are not yet looked through).
    scan_keyframe_m, scan_keyframe_deg: the matcher's map also keeps a keyframe beyond its sliding window,
        replaced once the sensor has moved this far from it (a still sensor registers against its first scan).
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
    scan_change_test: bool = True
    scan_change_margin_m: float = 0.2
    scan_change_margin_frac: float = 0.05
    scan_change_beams: int = 1
    scan_persist_s: float = 2.0
    scan_keyframe_m: float = 0.5
    scan_keyframe_deg: float = 15.0
    scan_keyframe_share: float = 0.5

    def __post_init__(self):
        if self.on_failure not in ("stop", "mark"):
            raise BadField("on_failure", f"must be 'stop' or 'mark'; got {self.on_failure!r}")
        check_positive(self.voxel_size_m, "voxel_size_m", allow_none=True)
        check_positive(self.max_range_m, "max_range_m", allow_none=True)
        check_positive(self.min_range_m, "min_range_m", allow_zero=True)
        for name in ("max_speed_mps", "max_yaw_rate_rad_s", "scan_voxel_size_m"):
            if not getattr(self, name) > 0:
                raise BadField(name, f"must be positive; got {getattr(self, name)}")
        if self.max_range_m is not None and not self.max_range_m > self.min_range_m:
            raise BadField(("max_range_m", "min_range_m"), f"must be in order, the maximum above the minimum; got {self.max_range_m} / {self.min_range_m}")
        if self.max_elevation_deg is not None and not -90 < self.max_elevation_deg < 90:
            raise BadField("max_elevation_deg", f"must lie in (-90, 90) degrees; got {self.max_elevation_deg}")
        if self.scan_matcher not in ("point-to-line", "kiss-icp"):
            raise BadField("scan_matcher", f"must be 'point-to-line' or 'kiss-icp'; got {self.scan_matcher!r}")
        if self.scan_map_scans < 1 or self.scan_min_points < 3:
            raise ValueError("scan_map_scans must be at least 1 and scan_min_points at least 3")
        if self.scan_map_max_scans < self.scan_map_scans or not self.scan_map_seconds >= 0:
            raise ValueError("scan_map_max_scans must be at least scan_map_scans, and scan_map_seconds at least 0")
        if not 0 < self.scan_velocity_alpha <= 1:
            raise BadField("scan_velocity_alpha", f"must lie in (0, 1]; got {self.scan_velocity_alpha}")
        if self.scan_motion_sigma is not None and (len(self.scan_motion_sigma) != 4 or not all(v >= 0 for v in self.scan_motion_sigma)
                                                   or not (self.scan_motion_sigma[0] > 0 and self.scan_motion_sigma[2] > 0)):
            raise BadField("scan_motion_sigma", f"must be None or 4 sigmas (xy m > 0, xy m/s, yaw rad > 0, yaw rad/s); got {self.scan_motion_sigma}")
        if not 0 <= self.min_inlier_fraction <= 1:
            raise BadField("min_inlier_fraction", f"must lie in [0, 1]; got {self.min_inlier_fraction}")

    def to_dict(self) -> dict:
        return asdict(self)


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
