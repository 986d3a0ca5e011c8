"""Seeded, deterministic urban scene simulator with ground truth (``trackcmp simulate``).

Two scenarios:

* ``intersection`` (:mod:`.intersection`): a static Hokuyo UTM-30LX-like 2D laser (270 deg, 0.25 deg
  steps, 30 m, 8 Hz) at the corner of a busy signalised crossing; grid
  :meth:`GridGeometry.static_default` (101 x 101 at 0.2 m, sensor at the centre).
* ``driving`` (:mod:`.driving`): an ego vehicle with a 32-ring lidar (HDL-32E-like) driving a grid of
  city streets at about 20 mph, 10 Hz; grid :meth:`GridGeometry.moving_default` (91 x 91 at 0.2 m).
  The grid comes from the cloud's 0.6-1.5 m height band through
  :func:`trackcmp.raytrace.cloud_to_scan`, the same data path as real lidar data.

Beside them, :mod:`.worlds` draws varied static and driving worlds for training and unseen test worlds,
and :mod:`.discs` is the original DeepTracking's toy world (moving discs, any grid) for tests, smoke runs
and coarse-cell checks.  :mod:`.bounds` runs generated worlds again with fresh sensor noise to estimate
what a tracker that knew the world (or its map, or its traffic's present) could score.

Every frame carries the sensor's true world pose, the ray-traced grid of the (noisy) scan, the
unoccluded ground truth ``truth`` (every footprint and building rasterised in the sensor frame: a cell
is occupied when its square meets a footprint, so in a noise-free run every observed occupied cell is
occupied in the truth) and the objects within 5 m of the grid (OBJECT_DTYPE, world frame; parked cars
as class ``static`` with ids from 1,000,000,000; the ego itself is the sensor and is not an object).

Clouds (``--raw``, driving only) are float32 (P, 4) x y z intensity in the *sensor frame*: x forward,
y left, z up, origin at the lidar's optical centre (``sensor_height_m`` above the ground, so the ground
is at z = -1.73 m for a level sensor), intensity = the surface's reflectivity in [0, 1].  Nothing else
is stored per point.  This is what :mod:`kiss_icp` expects for odometry.  All points of a sweep are
taken at one instant (no motion skew: do not deskew).  The lidar rolls and pitches with the car body
by a fraction of a degree (``DrivingConfig.body_tilt_sd_deg``, 0 = level); the recorded pose is the
planar (x, y, yaw) pose of the vehicle, and the grid is cut from the levelled cloud.  The lidar's
(roll, pitch) per frame is stored beside the clouds (``lidar_tilt.npy``, radians; see
:func:`trackcmp.simulate.sensor.tilt_rotation`), so that the sequence reader gives the lidar's true
6-DoF pose, the frame the clouds are in, as the reference for odometry.  With 32 rings KISS-ICP
drifts in pitch and height on these streets (its point-to-point objective is biased nose-up by the
ring-sampled facades, even on a map built at the true poses) while its planar pose stays within
about 1%; 64 rings remove most of that, and so does leaving the 8 up-looking rings out of the
registration (``OdometryConfig(max_elevation_deg=1.0)``; benchmarks/RESULTS.md).  Raw 2D scans are ranges in
metres at ``scan_angles`` (inf = no return).

Determinism: all randomness comes from ``numpy.random.SeedSequence(seed)``, split into independent
streams for the world, the traffic, the ego and the sensor noise, so one seed gives a byte-identical
sequence, and a noise-free run shows the same traffic as a noisy one with the same seed.

API::

    from trackcmp.simulate import DrivingConfig, IntersectionConfig, iter_frames, simulate
    for frame in iter_frames(IntersectionConfig(frames=10, seed=1)):  # in memory, nothing written
        frame.grid, frame.truth, frame.objects
    simulate(DrivingConfig(frames=600), "drive.tcseq", raw=True)
"""

from __future__ import annotations

from pathlib import Path
from typing import Iterator

import numpy as np

from .config import DrivingConfig, IntersectionConfig, NoiseConfig, ScenarioConfig
from .driving import DrivingSimulator
from .intersection import IntersectionSimulator
from .scene import SimFrame

__all__ = [
    "DrivingConfig", "IntersectionConfig", "NoiseConfig", "SimFrame", "DrivingSimulator", "IntersectionSimulator",
    "make_simulator", "iter_frames", "simulate", "simulate_intersection", "simulate_driving",
]


LIDAR_TILT_FILE = "lidar_tilt.npy"  # (frames, 2) roll, pitch in radians of the lidar, driving --raw sequences


def make_simulator(config: ScenarioConfig):
    """The simulator object for a scenario config (has ``geometry``, ``frame_rate_hz``, ``scan_angles``,
    ``sensor_info()`` and ``frames()``)."""
    if isinstance(config, IntersectionConfig):
        return IntersectionSimulator(config)
    if isinstance(config, DrivingConfig):
        return DrivingSimulator(config)
    from .worlds import World, WorldSimulator  # varied worlds (trackcmp.simulate.worlds)

    if isinstance(config, World):
        return WorldSimulator(config)
    raise TypeError(f"config must be an IntersectionConfig or a DrivingConfig; got {type(config).__name__}")


def iter_frames(config: ScenarioConfig) -> Iterator[SimFrame]:
    """Simulate in memory: yields :class:`SimFrame` objects one by one, writing nothing."""
    return make_simulator(config).frames()


def simulate(config: ScenarioConfig, out_path, *, raw: bool = False, overwrite: bool = False,
             progress: bool = True) -> Path:
    """Simulate ``config.frames`` frames into a sequence at ``out_path`` (written atomically); returns the path.

    raw: also store the 2D scans (``scan_angles`` + ``scans``) and, for ``driving``, the 3D clouds.
    progress: show a tqdm progress bar on stderr.
    """
    from tqdm import tqdm

    from .. import __version__
    from ..sequence import SequenceWriter

    sim = make_simulator(config)
    provenance = {
        "source": "trackcmp.simulate",
        "scenario": config.scenario,
        "seed": config.seed,
        "config": config.model_dump(mode="json"),
        "trackcmp_version": __version__,
    }
    is_3d = isinstance(config, DrivingConfig)
    writer = SequenceWriter(
        out_path, sim.geometry, frame_rate_hz=sim.frame_rate_hz, has_truth=True, has_objects=True,
        has_surface=True, has_static=True,
        scan_angles=sim.scan_angles if raw else None, store_clouds=raw and is_3d,
        sensor=sim.sensor_info(), provenance=provenance, overwrite=overwrite,
    )
    tilts = []
    with writer, tqdm(total=config.frames, desc=f"simulate {config.scenario}", unit="frame",
                      disable=not progress, leave=False) as bar:
        for f in sim.frames():
            writer.append(
                f.grid, f.time_s, pose=f.pose, truth=f.truth, objects=f.objects,
                scan=f.scan if raw else None, cloud=f.cloud if (raw and is_3d) else None,
                surface=f.surface, static=f.static,
            )
            if raw and is_3d:
                tilts.append(f.tilt)
            bar.update(1)
        if tilts:
            # The clouds are in the tilted lidar frame; the lidar's true 6-DoF pose is the planar pose
            # composed with this (roll, pitch), so odometry is scored against the frame its clouds are in.
            # Saved into the writer's partial directory so that it moves into place with the rest.
            np.save(writer.tmp / LIDAR_TILT_FILE, np.asarray(tilts, dtype=np.float64).reshape(-1, 2))
    return Path(out_path)


def simulate_intersection(config: IntersectionConfig | None = None, out_path="intersection.tcseq", **kwargs) -> Path:
    """:func:`simulate` the ``intersection`` scenario (default config: 2400 frames, 5 min at 8 Hz)."""
    return simulate(config or IntersectionConfig(), out_path, **kwargs)


def simulate_driving(config: DrivingConfig | None = None, out_path="driving.tcseq", **kwargs) -> Path:
    """:func:`simulate` the ``driving`` scenario (default config: 3000 frames, 5 min at 10 Hz)."""
    return simulate(config or DrivingConfig(), out_path, **kwargs)
