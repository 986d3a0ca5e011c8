"""Any recording -> a trackcmp sequence: ray-traced grids plus the sensor's egomotion, in one streaming pass.

For every frame of a reader (:func:`trackcmp.readers.open_source`): a 2D scan is ray-traced as it
is (:func:`trackcmp.raytrace.scan_to_grid`); a 3D cloud is first cut to a height band and reduced to
a 360 degree scan (:func:`trackcmp.raytrace.cloud_to_grid`).  The sensor pose of each frame comes from

any method of :mod:`trackcmp.odometry.egomotion` (``auto``, ``kiss-icp``, ``kiss-icp+odometry``,
``odometry``, ``recording``, ``none`` or a KITTI/TUM pose file, TUM matched by timestamp).

Optional seeded noise perturbs the egomotion handed to the trackers (the stored poses stay clean).
A source or odometry fault ends the pass: the frames before it are written as a complete
sequence, whose provenance records where and why it stopped.
"""

from __future__ import annotations

import dataclasses

import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from . import se2
from .geometry import GridGeometry
from .raytrace import cloud_to_grid, scan_to_grid
from .errors import BadField, OutputRefused, WriteFailed
from .readers.base import Frame, Reader, SourceError

from .odometry.egomotion import METHODS as EGOMOTION_METHODS, matcher_name  # noqa: E402


@dataclass
class GridConfig:
    """How frames become grids.

    extent_m, resolution_m: the square grid around the sensor, metres; by default the paper's
        grids: 20.2 m (101 x 101 cells of 0.2 m) for a static sensor (``egomotion="none"``, the
        grid the simulator's ``intersection`` models are trained on), else 18.2 m (91 x 91).
    sensor_height_m: height of the lidar above the ground, metres (KITTI: 1.73).
    band_m: heights above the ground (metres) of the points that count as obstacles.
    n_bins: azimuth bins of the 2D scan made from a cloud.
    cloud_max_range_m: beyond this a cloud's bin is no return, metres.
    min_range_m: returns nearer than this (the vehicle itself) are dropped, metres.
    egomotion: one of :data:`EGOMOTION_METHODS` or a path to a pose file.
    noise_xy_m, noise_yaw_rad, noise_seed: Gaussian noise added to each frame's egomotion.
    store_raw: keep the raw scans (2D) or clouds (3D) in the sequence.
    """

    extent_m: float | None = None
    resolution_m: float = 0.2
    sensor_height_m: float = 1.73
    band_m: tuple[float, float] = (0.6, 1.5)
    n_bins: int = 1440
    cloud_max_range_m: float = 50.0
    min_range_m: float = 0.0
    egomotion: str = "auto"
    noise_xy_m: float = 0.0
    noise_yaw_rad: float = 0.0
    noise_seed: int = 0
    store_raw: bool = False

    def __post_init__(self):
        if self.egomotion not in EGOMOTION_METHODS and not Path(self.egomotion).is_file():
            raise BadField("egomotion", f"must be one of {EGOMOTION_METHODS} or an existing pose file; got {self.egomotion!r}")
        lo, hi = self.band_m
        if not lo < hi:
            raise BadField("band_m", f"must be (low, high) with low < high; got {self.band_m}")
        for name in ("noise_xy_m", "noise_yaw_rad"):
            if not getattr(self, name) >= 0:
                raise BadField(name, f"must be a non-negative sigma; got {getattr(self, name)}")
        from .validate import check_grid_budget, check_positive

        check_positive(self.extent_m, "extent_m", allow_none=True)
        check_positive(self.resolution_m, "resolution_m")
        check_positive(self.cloud_max_range_m, "cloud_max_range_m")
        check_positive(self.min_range_m, "min_range_m", allow_zero=True)
        check_positive(self.n_bins, "n_bins")
        check_grid_budget(self.geometry)  # before any frame is read or any grid allocated

    @property
    def geometry(self) -> GridGeometry:
        if self.extent_m is None:
            default = GridGeometry.static_default() if self.egomotion == "none" else GridGeometry.moving_default()
            return GridGeometry.centred((default.rows - 1) * default.resolution_m, self.resolution_m)
        return GridGeometry.centred(self.extent_m, self.resolution_m)

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class GridReport:
    """What a gridding pass did: frames written, where it stopped and why, and time spent per stage (s)."""

    path: Path | None
    frames: int
    error: str | None = None
    read_s: float = 0.0
    register_s: float = 0.0
    grid_s: float = 0.0
    wall_s: float = 0.0
    invalid_frames: list = field(default_factory=list)
    dropped_points: int = 0
    source_damaged: bool = False  # stopped on a truncated or corrupt source

    @property
    def rate_hz(self) -> float:
        return self.frames / self.wall_s if self.wall_s > 0 else float("nan")


def frame_grid(frame: Frame, config: GridConfig, geometry: GridGeometry) -> np.ndarray:
    """The (2, rows, cols) uint8 visibility/occupancy grid of one frame."""
    if frame.kind == "scan":
        return scan_to_grid(frame.angles_rad, frame.ranges_m, frame.max_range_m, geometry, min_range_m=config.min_range_m)
    return cloud_to_grid(frame.points, config.sensor_height_m, geometry, band_m=tuple(config.band_m), n_bins=config.n_bins,
                         max_range_m=config.cloud_max_range_m, min_range_m=config.min_range_m)


def _frame_rate(reader: Reader) -> float:
    rate = getattr(reader, "frame_rate_hz", None)
    return float(rate) if rate and rate > 0 else 10.0


def _provenance(reader: Reader, config: GridConfig, odometry_config, method: str, noisy: bool, extra: dict | None) -> dict:
    """What a gridded sequence records of how it was made: the source, the egomotion (method, noise,
    registration settings) and the gridding options."""
    return {
        "made_by": "trackcmp grids",
        "source": reader.describe(),
        "egomotion": {"method": method, "file": config.egomotion if method == "file" else None,
                      "noise": {"xy_m": config.noise_xy_m, "yaw_rad": config.noise_yaw_rad, "seed": config.noise_seed} if noisy else None,
                      "requested": config.egomotion,
                      # the registration's settings (the key kept from before 2D scans had their own matcher), and which one it was
                      "kiss_icp": odometry_config.to_dict() if method.startswith("kiss-icp") else None,
                      "matcher": matcher_name(odometry_config, reader.kind) if method.startswith("kiss-icp") else None},
        "options": config.to_dict(),
        **(extra or {}),
    }


def _progress_bar(reader: Reader):
    from tqdm import tqdm

    try:
        total = len(reader)
    except (TypeError, SourceError):
        total = None
    return tqdm(total=total, unit="frame", desc="grids", dynamic_ncols=True)


def standing_still(reader: Reader, config: GridConfig, odometry_config=None) -> str | None:
    """Whether the sensor of ``reader`` stood still under ``config.egomotion`` (a registration), decided
    before gridding: the frames are registered, without ray tracing, until a pose leaves the first by
    more than the grid's :meth:`~trackcmp.geometry.GridGeometry.still_tolerance` (then None at once,
    usually within seconds of a moving recording).  A sentence on how little the poses moved where none
    did; None too for a method that is not a registration, fewer than two frames, or a frame that fails
    (the gridding pass reports that)."""
    from .odometry.base import OdometryConfig
    from .odometry.egomotion import Egomotion

    ego = Egomotion(config.egomotion, reader, odometry_config or OdometryConfig())
    if not ego.method.startswith("kiss-icp"):
        return None
    tol_m, tol_rad = config.geometry.still_tolerance()
    poses = []
    try:
        for frame in reader:
            poses.append(se2.from_matrix(ego.step(frame).pose))
            metres, radians = se2.excursion(np.array(poses))
            if metres > tol_m or radians > tol_rad:
                return None
    except (SourceError, OSError, EOFError, RuntimeError, ValueError):
        return None
    if len(poses) < 2:
        return None
    return f"registered poses within {metres:.3f} m and {np.degrees(radians):.2f} deg of the first, under half a cell"


def grid_source(reader: Reader, out, config: GridConfig | None = None, *, odometry_config=None, progress: bool = False,
                overwrite: bool = False, extra_provenance: dict | None = None, keep_partial: bool = False) -> GridReport:
    """Stream ``reader`` into a sequence at ``out``; returns a :class:`GridReport` (never raises for a bad frame).

    A truncated or corrupt source stops the pass; the frames before the damage are written only
    with ``keep_partial`` (otherwise nothing is written and an old output at ``out`` is kept).  An
    odometry failure (``on_failure="stop"``) keeps the frames before it, as documented there.
    """
    from .odometry.egomotion import Egomotion
    from .odometry.base import OdometryConfig
    from .sequence import SequenceWriter

    config = config or GridConfig()
    geometry = config.geometry
    odometry_config = odometry_config or OdometryConfig()
    # Whether the sensor stood still is judged by the static grid it would then get (half a cell of it).
    static_grid = dataclasses.replace(config, egomotion="none").geometry if config.egomotion != "none" else geometry
    egomotion = Egomotion(config.egomotion, reader, odometry_config, still_tolerance=static_grid.still_tolerance())
    method = egomotion.method
    rng = np.random.default_rng(config.noise_seed)
    noisy = config.noise_xy_m > 0 or config.noise_yaw_rad > 0
    provenance = _provenance(reader, config, odometry_config, method, noisy, extra_provenance)
    sensor = {"kind": reader.kind, "sensor_height_m": config.sensor_height_m if reader.kind == "cloud" else None,
              "band_m": list(config.band_m) if reader.kind == "cloud" else None}
    writer = None
    report = GridReport(path=None, frames=0)
    bar = _progress_bar(reader) if progress else None
    t_start = time.perf_counter()
    it = iter(reader)
    try:
        while True:
            t0 = time.perf_counter()
            try:
                frame = next(it)
            except StopIteration:
                break
            t1 = time.perf_counter()
            report.read_s += t1 - t0
            report.dropped_points += frame.dropped_points
            # Pose of this frame (trackcmp.odometry.egomotion).
            r = egomotion.step(frame)
            pose = se2.from_matrix(r.pose)
            if not r.valid:
                report.invalid_frames.append((frame.index, r.reason))
            t2 = time.perf_counter()
            report.register_s += t2 - t1
            grid = frame_grid(frame, config, geometry)
            report.grid_s += time.perf_counter() - t2
            if writer is None:
                writer = SequenceWriter(
                    out, geometry, frame_rate_hz=_frame_rate(reader),
                    scan_angles=frame.angles_rad if (config.store_raw and frame.kind == "scan") else None,
                    store_clouds=config.store_raw and frame.kind == "cloud",
                    sensor={**sensor, "max_range_m": frame.max_range_m if frame.kind == "scan" else config.cloud_max_range_m},
                    provenance=provenance, overwrite=overwrite,
                )
                last_pose = pose
            ego = se2.compose(se2.inverse(pose), last_pose) if writer.frames else se2.IDENTITY.copy()
            if noisy and writer.frames:
                ego = ego + np.array([*rng.normal(0, config.noise_xy_m, 2), rng.normal(0, config.noise_yaw_rad)])
                ego[2] = se2.wrap_angle(ego[2])
            raw = {}
            if config.store_raw:
                raw = {"scan": np.where(np.isfinite(frame.ranges_m), frame.ranges_m, np.inf)} if frame.kind == "scan" else {"cloud": frame.points}
            writer.append(grid, frame.time_s, pose=pose, egomotion=ego, **raw)
            last_pose = pose
            report.frames += 1
            if bar is not None:
                bar.update(1)
                bar.set_postfix(hz=f"{report.frames / (time.perf_counter() - t_start):.1f}")
        egomotion.finish()
    except (SourceError, OSError, EOFError, RuntimeError, ValueError) as e:
        # RuntimeError covers OdometryFailure; ValueError a frame the writer refused.
        # The output policy refused, or the disk is full (the writer removed its partial): not a fault of the source.
        if isinstance(e, (FileExistsError, OutputRefused, WriteFailed)):
            raise
        report.error = str(e)
        report.source_damaged = not isinstance(e, RuntimeError)  # RuntimeError: an odometry failure
        if writer is not None:
            writer.provenance["stopped_early"] = {"after_frames": report.frames, "reason": str(e)}
    finally:
        if bar is not None:
            bar.close()
    still = egomotion.still()
    if writer is not None and still is not None:
        writer.provenance["still_check"] = still.to_dict()
    if writer is not None and report.invalid_frames:
        writer.provenance["invalid_odometry_frames"] = [[i, why] for i, why in report.invalid_frames]
    if writer is not None and report.frames and not (report.source_damaged and not keep_partial):
        report.path = writer.close()
    elif writer is not None:
        writer.abort()
    report.wall_s = time.perf_counter() - t_start
    return report
